"""The SB3 VecEnv of the highway: ``n_envs`` env copies x ``n_seats`` seats.

SB3 sees ``n_envs * n_seats`` sub-environments: copy c's seat s is index ``c * n_seats + s``
(see :mod:`sb3_diffrew.vec.seats` for what a seat is). Each copy runs in its own worker process
(libsumo allows one simulation per process) and sends, each step, one message of a few small
arrays over a pipe; the learner builds SB3's per-sub-env ``infos`` only where something
happened (a done seat, an episode's end). ``env_in_learner=True`` runs copy 0 in this process
(training: it steps while the workers step theirs; evaluation and notebooks: the only copy).

Beyond SB3's VecEnv API: ``action_masks()`` (for MaskablePPO and MADQN), ``global_states()``
(one row per copy, for QMIX's mixer and MAPPO's central critic) and ``team_rewards()`` (for
CR's learner-side centering, :mod:`sb3_diffrew.vec.centering`). A done seat whose transition ends
on a teammate's observation (``horizon="team"``, :mod:`sb3_diffrew.vec.seats`) has that teammate's
row in its info's ``bootstrap_row``, so wrappers that append to observations append the
teammate's values to the terminal one.

Stepping part of the copies (MAPPO's pipelined rollouts): ``copy_groups()`` splits the copies
in two; ``send_copies(group, actions)`` steps a group, ``receive_copies(group)`` waits for it
and returns its seats' next observations and masks, so the learner can act for one group while
the other steps. ``step_wait()`` then returns the whole step, as if ``step_async`` had sent
it: wrappers above see whole steps only. ``step_async``/``step_wait`` are the same calls for
all copies at once.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
import os
import pickle
import traceback
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from envs.registry import scenario_of

from ..common.layout import SeatLayout
from ..rewards import RewardConfig
from ..rewards.wrappers import RewardError
from .seats import SeatConfig, SeatedEnv, SeatStep, seat_state_dim


def _worker(conn, parent_conn, env_args: dict[str, Any]) -> None:
    parent_conn.close()
    # Linux's SCHED_BATCH: a worker woken by the learner's message no longer preempts the
    # learner on its core (a normal-priority policy otherwise): faster training with 4 copies
    # on 2 cores (benchmarks/train_speed.py). Elsewhere the default policy stays.
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except OSError:
            pass
    env = SeatedEnv(**env_args)
    try:
        while True:
            message = conn.recv_bytes()
            if message.startswith(STEP):  # the hot path: raw int64 actions, no pickle
                _reply(conn, env.step(np.frombuffer(message, dtype=np.int64, offset=len(STEP))))
                continue
            cmd, data = pickle.loads(message)
            if cmd == "reset":
                _reply(conn, env.reset(*data))
            elif cmd == "render":
                _reply(conn, env.render())
            elif cmd == "close":
                break
    except (KeyboardInterrupt, EOFError):
        pass
    except RewardError as err:  # the user's reward: the learner raises the same error
        _reply(conn, ("reward_error", str(err)))
    except Exception:  # noqa: BLE001 - the learner raises it with this traceback
        _reply(conn, ("error", traceback.format_exc()))
    finally:
        env.close()
        conn.close()


# Messages on a worker's pipe: a step is this prefix and the seats' actions as raw int64 (no
# pickle on the hot path); the rest, and every reply, are plain pickles (multiprocessing's own
# send/recv pickle through a slower ForkingPickler).
STEP = b"step\0\0\0\0"


def _reply(conn, obj) -> None:
    conn.send_bytes(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


class _LocalCopy:
    """One copy in this process, with the worker's send/recv shape."""

    def __init__(self, env_args: dict[str, Any]) -> None:
        self.env = SeatedEnv(**env_args)
        self._result: SeatStep | None = None

    def send(self, message) -> None:
        cmd, data = message
        if cmd == "step":
            self._result = self.env.step(data)
        elif cmd == "reset":
            self._result = self.env.reset(*data)
        elif cmd == "render":
            self._result = self.env.render()
        elif cmd == "close":
            self.env.close()

    def recv(self) -> SeatStep:
        result, self._result = self._result, None
        assert result is not None, "recv() without a send()"
        return result


class _RemoteCopy:
    def __init__(self, ctx, env_args: dict[str, Any]) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker, args=(child, self.conn, env_args), daemon=True)
        self.process.start()
        child.close()

    def send(self, message) -> None:
        cmd, data = message
        try:
            if cmd == "step":
                self.conn.send_bytes(STEP + np.asarray(data, dtype=np.int64).tobytes())
            else:
                _reply(self.conn, message)
        except (BrokenPipeError, ConnectionResetError):
            raise self._died() from None

    def recv(self) -> SeatStep:
        try:
            out = pickle.loads(self.conn.recv_bytes())
        except (EOFError, ConnectionResetError):
            raise self._died() from None
        if isinstance(out, tuple):
            if out[0] == "reward_error":
                raise RewardError(out[1])
            raise RuntimeError(f"env worker {self.process.pid} failed:\n{out[1]}")
        return out

    def _died(self) -> RuntimeError:
        self.process.join(timeout=1)
        return RuntimeError(f"env worker {self.process.pid} died (exit code {self.process.exitcode})")

    def close(self) -> None:
        try:
            self.send(("close", None))
        except (BrokenPipeError, OSError, RuntimeError):
            pass
        self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.terminate()
        self.conn.close()


class SeatVecEnv(VecEnv):
    """``n_envs`` copies of a scenario's env with ``n_seats`` seats each, as one SB3 VecEnv."""

    def __init__(self, env_config: Any, reward: Any = "dr",
                 reward_config: RewardConfig | None = None, n_envs: int = 1,
                 n_seats: int = SeatConfig.n_seats, with_state: bool = False,
                 env_in_learner: bool = False, decision_interval: int = SeatConfig.decision_interval,
                 seat_order: str = SeatConfig.seat_order, horizon: str = SeatConfig.horizon) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs={n_envs!r} must be >= 1")
        # here, before any worker starts
        self.seats = SeatConfig(n_seats, decision_interval, seat_order, horizon).for_env(env_config)
        args = {"env_config": env_config, "reward": reward, "reward_config": reward_config,
                "n_seats": n_seats, "with_state": with_state, "decision_interval": decision_interval,
                "seat_order": seat_order, "horizon": horizon}
        self.n_copies, self.n_seats, self.with_state = n_envs, n_seats, with_state
        self.layout = SeatLayout(n_envs, n_seats)
        self.decision_interval = decision_interval
        # A VecEnv step is one decision: episode_steps counts decisions (the learner's steps)
        self.episode_steps = env_config.episode_steps // decision_interval
        self.step_length = env_config.step_length
        self.state_dim = seat_state_dim(env_config, n_seats)
        entry = scenario_of(env_config)
        obs_space = spaces.Box(-np.inf, np.inf, (entry.obs_dim(env_config),), np.float32)
        self._render_mode = env_config.render_mode
        super().__init__(n_envs * n_seats, obs_space, spaces.Discrete(entry.n_actions))
        self.copies: list[Any] = []
        if n_envs > int(env_in_learner):
            # fork: the learner holds no SUMO yet, and a forked worker starts in milliseconds.
            # gc.freeze(): the workers' garbage collector then leaves the inherited objects
            # alone, so their pages stay shared with the learner (copy-on-write) instead of
            # being copied into every worker (Python's documented use of freeze before fork).
            gc.freeze()
            ctx = mp.get_context("fork")
            self.copies = [_RemoteCopy(ctx, args) for _ in range(n_envs - int(env_in_learner))]
        if env_in_learner:  # copy 0 here (its SUMO starts at the first reset, after the forks)
            self.copies.insert(0, _LocalCopy(args))
        # The workers get their messages first, so they step while this process steps its copy.
        self._send_order = sorted(range(n_envs), key=lambda c: isinstance(self.copies[c], _LocalCopy))
        n = self.num_envs
        self._obs = np.zeros((n, obs_space.shape[0]), dtype=np.float32)
        self._masks = np.ones((n, entry.n_actions), dtype=bool)
        self._states = np.zeros((n_envs, self.state_dim), dtype=np.float32)
        self._team = np.full(n_envs, np.nan)
        self._acted = np.zeros(n, dtype=bool)
        self._episode_ends = np.zeros(n_envs, dtype=bool)
        self._pending_seed: int | None = None
        self._rows_of: dict[tuple[int, ...], np.ndarray] = {}  # seat_rows' answers
        self._in_flight: list[int] = []  # copies sent a step, not yet received
        self._received: list[SeatStep | None] = [None] * n_envs  # received, not yet returned
        self.closed = False

    # --- SB3 VecEnv API -----------------------------------------------------------------
    def reset(self) -> np.ndarray:
        seed, self._pending_seed = self._pending_seed, None
        for c in self._in_flight:  # a step still in flight (an interrupted rollout): dropped,
            self.copies[c].recv()  # received or not the one before (that one is dropped too)
        self._in_flight, self._received = [], [None] * self.n_copies
        for c in self._send_order:
            self.copies[c].send(("reset", (None if seed is None else seed + c,)))
        for c, copy in enumerate(self.copies):
            self._take(c, copy.recv())
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions).reshape(self.n_copies, self.n_seats)
        self.send_copies(self._send_order, actions[self._send_order])

    def step_wait(self):
        # The copies whose step is not in yet (all of them, unless the step was pipelined; a
        # pipelined copy already received may be in flight again with the next step).
        self._receive([c for c in self._in_flight if self._received[c] is None])
        unsent = [c for c, out in enumerate(self._received) if out is None]
        if unsent:
            raise RuntimeError(f"step_wait() with copies {unsent} not sent this step: send every "
                               "copy its actions (send_copies or step_async) first")
        layout = self.layout
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for c, out in enumerate(self._received):
            rows, first = layout.rows(c), layout.first_row(c)
            self._team[c] = out.team_reward
            self._acted[rows] = out.acted
            rewards[rows] = out.rewards
            done = out.terminated | out.truncated
            dones[rows] = done
            for seat in np.flatnonzero(done):
                info = infos[first + seat]
                info["terminal_observation"] = out.terminal_obs[seat]
                info["TimeLimit.truncated"] = bool(out.truncated[seat])
                if seat in out.exits:
                    info["exit"] = out.exits[seat]
                if out.bootstrap_seat and seat in out.bootstrap_seat:  # a teammate's row ends it
                    info["bootstrap_row"] = first + out.bootstrap_seat[seat]
            self._episode_ends[c] = out.summary is not None
            if out.summary is not None:  # for loggers; control reads episode_ends()
                infos[first]["episode_metrics"] = out.summary
        self._received = [None] * self.n_copies
        return self._obs.copy(), rewards, dones, infos

    # --- stepping part of the copies (MAPPO's pipelined rollouts) ----------------------------
    def copy_groups(self) -> list[list[int]]:
        """The copies in two groups for pipelined stepping (the learner acts for one group
        while the other steps): halves of the send order (the workers first, then the copy in
        this process; workers-then-local-copy measured no faster). One group for one copy."""
        order = self._send_order
        half = (len(order) + 1) // 2
        return [order[:half], order[half:]] if len(order) > 1 else [order]

    def seat_rows(self, copies: Sequence[int]) -> np.ndarray:
        """The sub-env indices (rows of observations, masks, actions) of ``copies``."""
        key = tuple(copies)
        rows = self._rows_of.get(key)
        if rows is None:  # a few groups, asked for every step: computed once each
            rows = self.layout.rows_of(key)
            rows.flags.writeable = False
            self._rows_of[key] = rows
        return rows

    def send_copies(self, copies: Sequence[int], actions: np.ndarray) -> None:
        """Step ``copies`` with ``actions`` (their seats' rows, in the order of ``copies``);
        a copy in this process steps now. ``step_wait`` returns the whole step once every
        copy has been sent its actions."""
        actions = np.asarray(actions).reshape(len(copies), self.n_seats)
        for c, row in zip(copies, actions):
            if c in self._in_flight:
                raise RuntimeError(f"copy {c} was sent a step while stepping the last one")
            self._in_flight.append(c)
            self.copies[c].send(("step", row))

    def receive_copies(self, copies: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Wait for ``copies``' steps; returns their seats' next observations and action masks
        (rows in the order of ``copies``). ``step_wait`` still returns the whole step."""
        self._receive(copies)
        rows = self.seat_rows(copies)
        return self._obs[rows], self._masks[rows]

    def _receive(self, copies: Sequence[int]) -> None:
        for c in copies:
            if self._received[c] is not None:
                raise RuntimeError(f"copy {c}'s next step was received before step_wait() "
                                   "returned its last one")
            if c not in self._in_flight:
                raise RuntimeError(f"copy {c} was not sent a step: send_copies() first")
            self._in_flight.remove(c)
            out = self.copies[c].recv()
            self._take(c, out)
            self._received[c] = out

    def _take(self, c: int, out: SeatStep) -> None:
        rows = self.layout.rows(c)
        self._obs[rows] = out.obs
        self._masks[rows] = out.masks
        if out.state is not None:
            self._states[c] = out.state

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._pending_seed = seed
        return [None if seed is None else seed + c for c in range(self.n_copies)]

    def close(self) -> None:
        if self.closed:
            return
        for copy in self.copies:
            if isinstance(copy, _RemoteCopy):
                copy.close()
            else:
                copy.send(("close", None))
        self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each copy's frame (``render_mode="rgb_array"``; None otherwise), workers' too."""
        if self._render_mode != "rgb_array":
            return [None] * self.n_copies
        for copy in self.copies:
            copy.send(("render", None))
        return [copy.recv() for copy in self.copies]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":  # SB3's VecEnv asks for it when built
            return [self._render_mode] * self.num_envs
        raise AttributeError(f"{attr_name!r}: the highway VecEnv has no per-copy attributes")

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"{attr_name!r}: the highway VecEnv has no per-copy attributes")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> Any:
        if method_name == "action_masks":
            return self._masks.copy()  # np.stack (sb3-contrib's get_action_masks) keeps it as is
        raise AttributeError(f"{method_name!r} is not available through the highway VecEnv")

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks"

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * self.num_envs

    # --- beyond SB3 ------------------------------------------------------------------------
    def action_masks(self) -> np.ndarray:
        """(num_envs, n_actions) legal actions for the next decision."""
        return self._masks.copy()

    def episode_ends(self) -> np.ndarray:
        """(n_copies,) bool: which copies' episodes ended with the last step (the 180th
        decision). The signal to act on; ``infos[copy * n_seats]["episode_metrics"]`` carries
        that episode's summary for logging only."""
        return self._episode_ends.copy()

    def team_rewards(self) -> tuple[np.ndarray, np.ndarray]:
        """The last step's team reward per copy (NaN where no seated CAV acted) and which
        seats acted and got it (for learner-side reward transforms such as CR's centering)."""
        return self._team.copy(), self._acted.copy()

    def global_states(self) -> np.ndarray:
        """(n_envs, state_dim) global state per copy for the next decision (``with_state``)."""
        if not self.with_state:
            raise RuntimeError("global_states() needs the VecEnv built with with_state=True")
        return self._states.copy()


def make_vec_env(env_config: Any, reward: Any = "dr",
                 reward_config: RewardConfig | None = None, n_envs: int = 1,
                 with_state: bool = False, n_seats: int = SeatConfig.n_seats,
                 env_in_learner: bool = False, decision_interval: int = SeatConfig.decision_interval,
                 seat_order: str = SeatConfig.seat_order, horizon: str = SeatConfig.horizon) -> SeatVecEnv:
    """The training VecEnv: ``n_envs`` copies of the env, each in a worker process."""
    return SeatVecEnv(env_config, reward, reward_config, n_envs, n_seats, with_state, env_in_learner,
                         decision_interval, seat_order, horizon)
