"""One env copy as M learner *seats*: the rows the learner computes on follow the vehicles.

The PettingZoo env has K fixed slots (``n_slots``, 25) because PettingZoo forbids reviving an
agent within an episode; at the paper's densities most of those slot-steps are empty. The vector layer is
not bound by that rule: here a copy exposes M seats (``n_seats``, default 8), and a seat is
reused within an episode. The rules, which keep MAPPO, MADQN and QMIX correct without any
extra signal:

- a CAV on the road holds one seat until it leaves (or the episode is truncated);
- the step its vehicle leaves, the seat is *done* (terminated at an exit, truncated when a
  SUMO restart lost it) and its SB3 ``terminal_observation`` is the vehicle's last one;
- a freed seat stays empty for one decision, so a seat's occupant changes only through an
  empty decision: no value is bootstrapped and no GRU memory is carried from one vehicle to
  the next (QMIX resets a seat's memory after an empty decision);
- a CAV that finds no free seat is driven by the scenario's ``keep_action`` (the highway's
  ``keep speed, hold lane``, action 4) until a seat frees, then it is seated; such decisions
  are counted (``unseated_steps`` in the episode summary, ``charts/unseated_share`` in
  TensorBoard), never hidden;
- at the 180th step every seat is truncated; the traffic goes on and vehicles keep their seats.

What a seat's return runs to when its vehicle leaves (``horizon``):

- ``team`` (the paper's team problem; every profile's): every CAV is paid the team reward, so
  a CAV that leaves still has the team's later rewards ahead of it. Its last transition is a
  truncation whose ``terminal_observation`` is a teammate's (the lowest occupied seat after the
  step): the value of that observation estimates the same discounted team return, so the
  learner bootstraps the exit from it (``bootstrap_seat`` says whose). With no CAV seated
  after the step, the team has no decision left to value and the exit is terminal.
- ``vehicle``: the exit is terminal, so each CAV maximises the team reward only while it is on
  the road: under positive rewards that pays a CAV for its time on the road, under negative
  ones for leaving early.

An empty seat has an all-zero observation, reward 0 and one legal action (``keep_action``), so
it never contributes a policy gradient or a replay transition.

The seat layer knows its env only through the env seam (``envs.registry``): the scenario of
the config it is given makes the env and says its sizes, its keep action, the action a
decision repeats in its later simulation steps and the global state (``team_state``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.registry import scenario_of

from ..common.layout import DEFAULT_SEATS
from ..rewards import RewardConfig, make_reward_env
from .episodes import EpisodeAccount


@dataclass
class SeatStep:
    """What one copy sends to the learner after a reset or a step (arrays over seats)."""

    obs: np.ndarray  # (M, obs_dim) float32; the next decision's observations
    rewards: np.ndarray  # (M,) float32
    terminated: np.ndarray  # (M,) bool: the seat's vehicle left the road
    truncated: np.ndarray  # (M,) bool: the episode's time limit, or a vehicle lost in a restart
    masks: np.ndarray  # (M, n_actions) bool, for the next decision
    state: np.ndarray | None  # global state for the next decision (with_state only)
    terminal_obs: dict[int, np.ndarray]  # seat -> last observation, for done seats
    exits: dict[int, str]  # seat -> exit outcome, for terminated seats
    summary: dict[str, Any] | None  # the finished episode's summary, at the episode's end
    team_reward: float = float("nan")  # this step's team reward; NaN when no seated CAV acted
    acted: np.ndarray | None = None  # (M,) bool: the seats whose CAV acted (and got the reward)
    bootstrap_seat: dict[int, int] | None = None  # done seat -> seat whose observation ends it

    # A worker pickles one of these per step. The per-seat arrays travel as ONE float32
    # buffer, cheaper to pickle and unpickle than the fields one by one (benchmarks/step_costs.py).
    def __getstate__(self) -> tuple:
        m = len(self.rewards)
        acted = np.zeros(m, dtype=bool) if self.acted is None else self.acted
        parts = [self.obs.ravel(), self.rewards, self.terminated, self.truncated,
                 self.masks.ravel(), acted]
        if self.state is not None:
            parts.append(self.state)
        packed = np.concatenate(parts, dtype=np.float32)
        return (m, self.obs.shape[1], self.masks.shape[1], self.state is not None, packed,
                self.terminal_obs, self.exits, self.summary, self.team_reward, self.bootstrap_seat)

    def __setstate__(self, data: tuple) -> None:
        (m, d, n_act, has_state, packed, self.terminal_obs, self.exits, self.summary,
         self.team_reward, self.bootstrap_seat) = data
        self.obs = packed[: m * d].reshape(m, d)
        rest = packed[m * d:]
        self.rewards = rest[:m]
        self.terminated, self.truncated = rest[m:2 * m] > 0.5, rest[2 * m:3 * m] > 0.5
        self.masks = rest[3 * m:(3 + n_act) * m].reshape(m, n_act) > 0.5
        self.acted = rest[(3 + n_act) * m:(4 + n_act) * m] > 0.5
        self.state = rest[(4 + n_act) * m:] if has_state else None


def check_n_seats(n_seats: int, env_config: Any) -> None:
    """Seats must be a positive integer no larger than the env's slots."""
    if isinstance(n_seats, bool) or not isinstance(n_seats, int) \
            or not 1 <= n_seats <= env_config.n_slots:
        raise ValueError(f"n_seats={n_seats!r} is out of range: allowed is 1..n_slots "
                         f"({env_config.n_slots})")


SEAT_ORDERS = ("stable", "position")


def check_seat_order(order: str) -> None:
    """How seats follow the CAVs: ``stable``, a CAV keeps its seat while on the road;
    ``position``, seats re-sorted by position every step as the authors' slots were (looks
    like a bug: a recurrent agent's memory and a seat's transitions then mix vehicles)."""
    if order not in SEAT_ORDERS:
        raise ValueError(f"seat_order={order!r} is unknown: allowed are {SEAT_ORDERS}")


HORIZONS = ("team", "vehicle")


def check_horizon(horizon: str) -> None:
    """What a leaving CAV's return runs to (module docstring): ``team`` or ``vehicle``."""
    if horizon not in HORIZONS:
        raise ValueError(f"horizon={horizon!r} is unknown: allowed are {HORIZONS} (team: a leaving CAV's "
                         "return runs with the team's reward to the team's episode end; vehicle: it ends "
                         "when the vehicle leaves)")


def check_decision_interval(k: int, env_config: Any) -> None:
    """Simulation steps per decision: a positive integer dividing the episode's steps."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 1 or env_config.episode_steps % k:
        raise ValueError(f"decision_interval={k!r} is not allowed: give a positive integer that divides "
                         f"episode_steps ({env_config.episode_steps}); 1 is the paper's decision every step")


@dataclass(frozen=True)
class SeatConfig:
    """The seat layer's settings, checked when made; :meth:`for_env` checks them against a
    scenario's config too. The one place their defaults live (``RunConfig``, the VecEnvs and
    the stack take theirs from here)."""

    n_seats: int = DEFAULT_SEATS
    """Learner rows per env copy: 1 to the env's slots."""
    decision_interval: int = 1
    """Simulation steps per decision (1: the paper's decision every 0.1 s); divides the episode."""
    seat_order: str = "stable"
    """How seats follow the CAVs (``SEAT_ORDERS``)."""
    horizon: str = "team"
    """What a leaving CAV's return runs to (``HORIZONS``, module docstring)."""

    def __post_init__(self) -> None:
        if isinstance(self.n_seats, bool) or not isinstance(self.n_seats, int) or self.n_seats < 1:
            raise ValueError(f"n_seats={self.n_seats!r} is out of range: allowed is 1..n_slots")
        if isinstance(self.decision_interval, bool) or not isinstance(self.decision_interval, int) \
                or self.decision_interval < 1:
            raise ValueError(f"decision_interval={self.decision_interval!r} is not allowed: give a positive "
                             "integer that divides episode_steps; 1 is the paper's decision every step")
        check_seat_order(self.seat_order)
        check_horizon(self.horizon)

    def for_env(self, env_config: Any) -> SeatConfig:
        """Itself, once its seats and decision interval fit ``env_config``; ValueError if not."""
        check_n_seats(self.n_seats, env_config)
        check_decision_interval(self.decision_interval, env_config)
        return self


def default_n_seats(env_config: Any) -> int:
    """Seats when none are asked for. Measured with 25 slots, CAVs entering at 5 m/s and every
    CAV keeping speed and lane (the worst case, `benchmarks/seat_capacity.py`): 8 seats leave
    2.5 / 10.3 / 27.4 / 42.4 % of decisions unseated at 25 / 50 / 75 / 100 % penetration, 20
    seats 0 / 0 / 0.004 / 0.2 %; a learning MAPPO run at 50 % with 8 seats left 0.003 %. So 8
    up to 50 %, 20 above (at most the env's slots)."""
    return min(8 if env_config.penetration <= 0.5 else 20, env_config.n_slots)


def seat_state_dim(env_config: Any, n_seats: int) -> int:
    """The global state's size with ``n_seats`` seats (the scenario's ``state_dim``)."""
    return scenario_of(env_config).state_dim(env_config, n_seats)


class SeatedEnv:
    """A scenario's env with a reward wrapper, seen through ``n_seats`` seats (module docstring)."""

    def __init__(self, env_config: Any, reward: Any = "dr",
                 reward_config: RewardConfig | None = None, n_seats: int = SeatConfig.n_seats,
                 with_state: bool = False, decision_interval: int = SeatConfig.decision_interval,
                 seat_order: str = SeatConfig.seat_order, horizon: str = SeatConfig.horizon) -> None:
        self.seats = SeatConfig(n_seats, decision_interval, seat_order, horizon).for_env(env_config)
        self.scenario = scenario_of(env_config)
        self.base = self.scenario.make_env(env_config)
        self.env = make_reward_env(self.base, reward, reward_config or RewardConfig())
        self.with_state = with_state
        self.obs_dim, self.state_dim = self.base.obs_dim, seat_state_dim(env_config, n_seats)
        self._episode_steps = env_config.episode_steps
        self._seat_of: dict[int, int] = {}  # env slot (agent cav_k) -> seat
        self._occupant: list[int | None] = [None] * n_seats
        self._cooling: set[int] = set()  # seats freed by the last step: empty for one decision
        self._empty_masks = np.tile(self.scenario.keep_mask(), (n_seats, 1))
        self._account = EpisodeAccount(self.base, n_seats)

    # the seat settings live once, in ``self.seats``
    @property
    def n_seats(self) -> int:
        return self.seats.n_seats

    @property
    def decision_interval(self) -> int:
        return self.seats.decision_interval

    @property
    def seat_order(self) -> str:
        return self.seats.seat_order

    @property
    def horizon(self) -> str:
        return self.seats.horizon

    def _new_episode(self) -> None:
        self._account.new_episode()

    # --- the two calls ------------------------------------------------------------------
    # Seats are keyed by the env's slot k (agent ``cav_k``): the copy steps the env by slot
    # (``SlotEnv.step_slots``) and reads the rewards from the reward wrapper directly, the
    # same step, record and rewards as the PettingZoo API without its per-agent dicts.
    def reset(self, seed: int | None = None, options: dict | None = None) -> SeatStep:
        if seed is not None:  # a new simulation: nobody holds a seat
            self._seat_of, self._occupant = {}, [None] * self.n_seats
        self.env.reset(seed=seed, options=options)
        self._new_episode()
        self._cooling = set()
        self._seat_new(self.base.live_slots())
        return self._output({}, {}, {}, {}, None)

    def step(self, actions: np.ndarray) -> SeatStep:
        """``actions``: one per seat; empty seats' actions are ignored. One decision: with
        ``decision_interval`` k > 1, k simulation steps, the seat's lane change (if any) in the
        first and its longitudinal action in all of them; rewards summed over them."""
        base = self.base
        rew: dict[int, float] = {}  # seat -> this decision's reward
        acted = np.zeros(self.n_seats, dtype=bool)
        terminal_obs, exits, done_seats, freed = {}, {}, {}, set()
        team, entered = float("nan"), []
        repeat = self.scenario.repeat_action
        for sub in range(self.decision_interval):
            if sub == 0:
                acts = {k: int(actions[seat]) for k, seat in self._seat_of.items()}
            else:  # the scenario's repeat (the highway: the same speed action, hold lane)
                acts = {k: repeat(int(actions[seat])) for k, seat in self._seat_of.items()}
            out = base.step_slots(acts)
            record = base.step_record
            per_cav, components = self.env.rewards_of(record) if out.acting else ([], {})
            reward_of = dict(zip(out.acting, per_cav))
            self._account.add_step(record, per_cav, components,
                                   sum(1 for k in out.acting if k in self._seat_of))
            end = base.episode_step >= self._episode_steps
            first = True
            for k, seat in self._seat_of.items():
                r = reward_of.get(k, 0.0)
                rew[seat] = rew.get(seat, 0.0) + r
                if first:  # the first seated CAV's reward: the team reward (CR's centering)
                    team = r if sub == 0 else team + r
                    first = False
            if sub == 0:
                acted[list(rew)] = True
            for k, seat in list(self._seat_of.items()):
                outcome = out.exits.get(k)  # None: still driving; "": lost in a SUMO restart
                if outcome is None and not out.truncate_all:
                    continue
                terminal_obs[seat] = out.obs_of(k)
                done_seats[seat] = bool(outcome)
                if outcome:
                    exits[seat] = outcome
                if not end or outcome:  # at the time limit vehicles keep their seats
                    del self._seat_of[k]
                    self._occupant[seat] = None
                    freed.add(seat)
            entered += out.entered
            if end:
                break
        summary = None
        if end:
            summary = self._account.summary()
            self.env.reset()  # the traffic goes on; vehicles keep their seats
            self._new_episode()
            live = set(base.live_slots())
            for k in [k for k in self._seat_of if k not in live]:  # gone in a SUMO restart
                seat = self._seat_of.pop(k)
                self._occupant[seat] = None
                freed.add(seat)
            candidates = base.live_slots()
        else:  # PettingZoo's order: the acting CAVs still on the road, then those that entered
            candidates = [k for k in out.acting if k in out.row_of] + \
                [k for k in dict.fromkeys(entered) if k in out.row_of and k not in out.acting]
        self._cooling = freed
        self._seat_new(candidates)
        result = self._output(rew, done_seats, terminal_obs, exits, summary, end)
        result.team_reward = team if rew else float("nan")
        result.acted = acted
        return result

    # --- seats ----------------------------------------------------------------------------
    def _seat_new(self, candidates: list[int]) -> None:
        """Give every live, unseated CAV (slots ``candidates``, in order) the lowest free seat
        (not one freed this step)."""
        if self.seat_order == "position":
            self._seat_by_position(candidates)
            return
        waiting = [k for k in candidates if k not in self._seat_of]
        if not waiting:
            return
        free = [s for s in range(self.n_seats) if self._occupant[s] is None and s not in self._cooling]
        for k, seat in zip(waiting, free):
            self._seat_of[k], self._occupant[seat] = seat, k

    def _seat_by_position(self, candidates: list[int]) -> None:
        """The authors' order: the live CAVs in seats 0, 1, ... by position, every step."""
        live = sorted(candidates, key=self.base.slot_position)[: self.n_seats]
        self._seat_of = {k: seat for seat, k in enumerate(live)}
        self._occupant = [*live, *[None] * (self.n_seats - len(live))]

    def _output(self, rew, done_seats, terminal_obs, exits, summary, end: bool = False) -> SeatStep:
        m, base = self.n_seats, self.base
        out_obs = np.zeros((m, self.obs_dim), dtype=np.float32)
        masks = self._empty_masks.copy()
        for k, seat in self._seat_of.items():  # seated CAVs are live: their rows are current
            out_obs[seat] = base.slot_observation(k)
            masks[seat] = base.slot_mask(k)
        rewards = np.zeros(m, dtype=np.float32)
        for seat, r in rew.items():
            rewards[seat] = r
        terminated = np.zeros(m, dtype=bool)
        truncated = np.full(m, end)
        for seat, term in done_seats.items():
            terminated[seat], truncated[seat] = term, not term
        if end:  # empty seats end too; their last observation is the empty one
            for seat in range(m):
                terminal_obs.setdefault(seat, np.zeros(self.obs_dim, dtype=np.float32))
        bootstrap = self._team_bootstrap(terminated, truncated, terminal_obs, out_obs)
        state = self._state(out_obs) if self.with_state else None
        return SeatStep(out_obs, rewards, terminated, truncated, masks, state, terminal_obs,
                        exits, summary, bootstrap_seat=bootstrap)

    def _team_bootstrap(self, terminated, truncated, terminal_obs, out_obs) -> dict[int, int]:
        """``horizon="team"``: each exit becomes a truncation ending on a teammate's next
        observation (the lowest occupied seat), in place (module docstring)."""
        if self.horizon != "team" or not terminated.any() or not self._seat_of:
            return {}
        mate = min(self._seat_of.values())
        bootstrap = {}
        for seat in np.flatnonzero(terminated).tolist():
            terminal_obs[seat] = out_obs[mate].copy()
            terminated[seat], truncated[seat] = False, True
            bootstrap[seat] = mate
        return bootstrap

    def _state(self, seat_obs: np.ndarray) -> np.ndarray:
        occupied = np.zeros(self.n_seats, dtype=np.float32)
        occupied[list(self._seat_of.values())] = 1.0
        return self.base.team_state(seat_obs, occupied)

    def close(self) -> None:
        self.env.close()

    def render(self):
        return self.base.render()


__all__ = ["HORIZONS", "SEAT_ORDERS", "SeatConfig", "SeatStep", "SeatedEnv", "check_decision_interval",
           "check_horizon", "check_n_seats", "check_seat_order", "seat_state_dim"]
