"""Team reward wrappers (GR, CR, DR) over the highway env's step record.

Each wrapper computes ONE team reward per step from ``env.unwrapped.step_record`` and gives
it to every agent that acted in the step (each slot holding a CAV). Its components, which
add up to it, go into ``infos[agent]["reward_components"]``. Agents whose vehicle entered
during the step did not act and get 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from .config import RewardConfig
from .potential import lateral_distance, position_reward_one

Components = dict[str, float]


class TeamRewardWrapper(BaseParallelWrapper):
    """Base class: subclasses implement :meth:`team_reward` (record -> components)."""

    name = "base"
    learner_side: tuple[str, str] | None = None
    """Under a learner (the VecEnv stack): (the reward the env copies compute instead, the
    learner-side transform that makes this one from it, ``sb3_diffrew.vec.stack``); None: the
    env copies compute this reward themselves."""

    def __init__(self, env, config: RewardConfig | None = None) -> None:
        super().__init__(env)
        self.reward_config = config or RewardConfig()
        cfg = env.unwrapped.config
        targets = [cfg.target_lanes[o] for o in ("left", "straight", "right")]
        self._target_lo = np.array([min(t) for t in targets], dtype=np.float64)
        self._target_hi = np.array([max(t) for t in targets], dtype=np.float64)
        self._speed_limit = cfg.speed_limit
        self._road_length = cfg.road_length

    def team_reward(self, record: dict[str, Any]) -> Components:
        raise NotImplementedError

    def costed_changes(self, record: dict[str, Any]) -> np.ndarray:
        """Per acting CAV: whether this step's lane change is one ``lane_change_cost`` charges."""
        changed = record["lane_change"] != 0
        if self.reward_config.lane_change_cost_on == "all":
            return changed
        lo, hi = self._target_lo[record["goal"]], self._target_hi[record["goal"]]
        before = record["lane_prev"]
        return changed & (lateral_distance(before + record["lane_change"], lo, hi)
                          >= lateral_distance(before, lo, hi))

    def add_lane_change_cost(self, record: dict[str, Any], components: Components,
                             per_cav: int | None = None) -> np.ndarray | None:
        """``lane_change_cost`` as component ``lane_change_cost`` (absent at 0, so the paper's
        rewards log what they always did): the charged changes over ``per_cav`` (default: the
        acting CAVs). Returns which CAVs were charged, or None at 0."""
        cost = self.reward_config.lane_change_cost
        if not cost or not len(record["slots"]):
            return None
        changed = self.costed_changes(record)
        components["lane_change_cost"] = -cost * float(changed.sum()) / (per_cav or len(changed))
        return changed

    def agent_rewards(self, record: dict[str, Any], components: Components) -> np.ndarray | None:
        """Per acting CAV rewards (in ``record["slots"]`` order), or None: every CAV gets the
        team reward (the paper)."""
        return None

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        record = self.env.unwrapped.step_record
        if len(record["slots"]) == 0:
            return obs, rewards, terms, truncs, infos
        per_cav, components = self.rewards_of(record)
        names = self.env.unwrapped.possible_agents
        for k, reward in zip(record["slots"].tolist(), per_cav):  # ints, not numpy scalars
            agent = names[k]
            rewards[agent] = reward
            infos[agent]["reward_components"] = components
        return obs, rewards, terms, truncs, infos

    def rewards_of(self, record: dict[str, Any]) -> tuple[list[float], Components]:
        """The reward of each acting CAV (``record["slots"]`` order) and the step's components;
        what ``step`` hands out, for vector layers that step the env by slot."""
        components = self.team_reward(record)
        own = self.agent_rewards(record, components)
        if own is None:
            return [float(sum(components.values()))] * len(record["slots"]), components
        return [float(r) for r in own], components

    # Saved with checkpoints (CR's estimate); stateless rewards have nothing to save.
    def get_reward_state(self) -> dict[str, float]:
        return {}

    def set_reward_state(self, state: dict[str, float]) -> None:
        pass


class GeneralReward(TeamRewardWrapper):
    """GR, Eq. 18: (w1 sum v_i/v_max + w2 N_sat + w3 N_col + w4 N_LC) / N.

    N is the number of vehicles on the road after the step (at least 1); the speed sum runs
    over all of them (HDVs included); N_sat counts CAVs that left in a target lane this step,
    N_col vehicles involved in a collision, N_LC CAVs that changed lanes this step and had
    already changed within ``gr_lane_change_window`` steps.
    """

    name = "gr"

    def __init__(self, env, config: RewardConfig | None = None) -> None:
        super().__init__(env, config)
        self._last_change: dict[int, int] = {}  # slot -> global step of its last lane change
        self._t = 0

    def team_reward(self, record: dict[str, Any]) -> Components:
        c = self.reward_config
        self._t += 1
        n = max(1, record["n_road"])
        frequent = 0
        for k, change, outcome in zip(record["slots"], record["lane_change_cmd"], record["exit"]):
            k = int(k)
            if change:
                last = self._last_change.get(k)
                if last is not None and self._t - last <= c.gr_lane_change_window:
                    frequent += 1
                self._last_change[k] = self._t
            if outcome:  # the slot's next vehicle starts with a clean history
                self._last_change.pop(k, None)
        n_sat = int(np.sum(record["exit"] == "success"))
        components = {
            "speed": c.gr_w_speed * float(np.sum(record["road_v"])) / self._speed_limit / n,
            "intention": c.gr_w_intention * n_sat / n,
            "collision": c.gr_w_collision * record["n_collided"] / n,
            "lane_change": c.gr_w_lane_change * frequent / n,
        }
        self.add_lane_change_cost(record, components)
        return components


class RewardCentering:
    """Subtracts an estimate of the average reward r(pi) (Naik et al., "Reward Centering").

    ``oracle``: R - r_bar, where r_bar is the mean reward per step over the last ``window``
    finished episodes (held fixed within an episode; ``end_episode`` moves it);
    ``simple``: r_bar <- r_bar + beta (R - r_bar) after each reward, output R - r_bar (the
    estimate before the update); ``fixed``: output R - offset. ``stream`` tells apart the
    episodes of several env copies fed in turn.
    """

    def __init__(self, mode: str = "oracle", beta: float = 1e-3, offset: float = 0.0,
                 initial: float = 0.0, window: int = 10) -> None:
        self.mode, self.beta, self.offset, self.window = mode, beta, offset, window
        self.r_bar = offset if mode == "fixed" else initial
        self.updates = 0
        self._running: dict[int, list[float]] = {}  # stream -> [reward sum, steps] this episode
        self._finished: list[tuple[float, int]] = []  # (reward sum, steps) of the last episodes

    def __call__(self, reward: float, stream: int = 0) -> float:
        centered = reward - self.r_bar
        if self.mode == "simple":
            self.r_bar += self.beta * (reward - self.r_bar)
            self.updates += 1
        elif self.mode == "oracle":
            running = self._running.setdefault(stream, [0.0, 0])
            running[0] += reward
            running[1] += 1
        return centered

    def end_episode(self, stream: int = 0) -> None:
        """``oracle``: the episode of ``stream`` joins the window, r_bar becomes its average."""
        total, steps = self._running.pop(stream, (0.0, 0))
        if self.mode != "oracle" or steps == 0:
            return
        self._finished = [*self._finished, (total, int(steps))][-self.window:]
        self.r_bar = sum(t for t, _ in self._finished) / sum(n for _, n in self._finished)
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        return {"r_bar": float(self.r_bar), "updates": int(self.updates),
                "window_sums": [float(t) for t, _ in self._finished],
                "window_steps": [int(n) for _, n in self._finished]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.r_bar, self.updates = float(state["r_bar"]), int(state.get("updates", 0))
        self._finished = list(zip((float(t) for t in state.get("window_sums", [])),
                                  (int(n) for n in state.get("window_steps", []))))
        self._running = {}


class CenteredReward(GeneralReward):
    """CR: GR minus the centering estimate; component ``centering`` = -r_bar."""

    name = "cr"
    # Under a learner the copies compute GR and one estimate of r_bar over all copies centers it
    # (the same RewardCentering as here, whose estimate is per env).
    learner_side = ("gr", "centering")

    def __init__(self, env, config: RewardConfig | None = None) -> None:
        super().__init__(env, config)
        c = self.reward_config
        self.centering = RewardCentering(c.cr_mode, c.cr_beta, c.cr_offset, c.cr_initial, c.cr_window)

    def team_reward(self, record: dict[str, Any]) -> Components:
        components = super().team_reward(record)
        general = sum(components.values())
        components["centering"] = self.centering(general) - general
        base = self.env.unwrapped
        if base.episode_step >= base.config.episode_steps:  # the episode's last step
            self.centering.end_episode()
        return components

    def get_reward_state(self) -> dict[str, float]:
        return self.centering.state_dict()

    def set_reward_state(self, state: dict[str, float]) -> None:
        self.centering.load_state_dict(state)


class DifferentiatedReward(TeamRewardWrapper):
    """DR, Eq. 19: mean_i(w1 r_a + w2 r_p) + w3 r_flow + w4 r_safe, plus the arrival reward.

    r_a (Eq. 20) is 1 when the CAV accelerates, or keeps a speed above ``dr_keep_speed``;
    r_p (Eq. 22) = v . grad f_p at the position where the CAV took its action, with v_x the
    speed it drove during the step and v_y the lane change it made; r_flow (Eq. 24) the mean
    v / v_max of all vehicles on the road; r_safe (Eq. 25) the number of vehicles involved in
    a collision; ``dr_arrival`` per CAV that left the road in a target lane. Every choice the
    authors' code made differently is an option of ``RewardConfig`` (``dr_norm``, ``dr_flow``,
    ``dr_safety``, ``dr_arrival_mode``).
    """

    name = "dr"

    def __init__(self, env, config: RewardConfig | None = None) -> None:
        super().__init__(env, config)
        self._lo_of, self._hi_of = self._target_lo.tolist(), self._target_hi.tolist()

    def team_reward(self, record: dict[str, Any]) -> Components:
        c = self.reward_config
        w1, w2, w3, w4 = c.dr_omega
        # Per CAV in Python floats: a step has a handful of CAVs, where each NumPy call costs
        # more than its arithmetic (position_reward_one: bitwise position_reward's values).
        speeds = (record["v"] if c.dr_keep_speed_on == "post" else record["v_prev"]).tolist()
        r_a = [lon == 2 or (lon == 1 and speed > c.dr_keep_speed)
               for lon, speed in zip((record["action"] % 3).tolist(), speeds)]
        road_length = c.dr_road_length or self._road_length
        r_p = [position_reward_one(x, lane, v_x, v_y, self._lo_of[g], self._hi_of[g], road_length,
                                   c.dr_sigma, c.dr_zeta)
               for x, lane, v_x, v_y, g in zip(record["x_prev"].tolist(), record["lane_prev"].tolist(),
                                               record["v"].tolist(), record["lane_change"].tolist(),
                                               record["goal"].tolist())]
        road_v = record["road_v"]
        norm = c.dr_flow_norm or self._speed_limit
        flow_sum = float(road_v.sum())  # array methods: np.sum's dispatch costs more here
        r_flow = (flow_sum if c.dr_flow == "sum" else
                  flow_sum / len(road_v) if len(road_v) else 0.0) / norm
        arrived = self._arrivals(record)
        per_cav = len(r_a) + 1 if c.dr_norm == "n+1" else len(r_a)
        components = {
            "action": w1 * float(sum(r_a)) / per_cav,
            "position": w2 * float(np.array(r_p).sum()) / per_cav,  # NumPy's summation order
            "flow": w3 * r_flow,
            "safety": w4 * self._safety(record),
            # the team's: every arrival; per-CAV credit: the mean over CAVs of their own
            "arrival": c.dr_arrival * float(arrived.sum() if c.dr_team else arrived.mean()),
        }
        changed = self.add_lane_change_cost(record, components, per_cav)
        self._terms = (r_a, r_p, arrived, changed)  # each CAV's own terms, for per-CAV credit
        return components

    def _arrivals(self, record: dict[str, Any]) -> np.ndarray:
        """Per CAV: 1 where the arrival reward pays this step."""
        c = self.reward_config
        if c.dr_arrival_mode == "once":
            return (record["exit"] == "success").astype(float)
        if c.dr_arrival_mode == "none":
            return np.zeros(len(record["exit"]))
        in_zone = self._road_length - record["x"] < c.dr_arrival_zone
        if c.dr_arrival_lane == "pre":  # the lane it drove in, and only while still on the road
            lo, hi = self._target_lo[record["goal"]], self._target_hi[record["goal"]]
            in_target = (lo <= record["lane_prev"]) & (record["lane_prev"] <= hi) & (record["exit"] == "")
        else:
            in_target = record["in_target"]
        return (in_zone & in_target & (record["v"] > c.dr_arrival_min_speed)).astype(float)

    def _safety(self, record: dict[str, Any]) -> float:
        mode = self.reward_config.dr_safety
        if mode == "collision":
            return float(record["n_collided"])
        if mode == "none":
            return 0.0
        gap = np.asarray(record["gap"], dtype=float)  # bumper to bumper, NaN once it left
        return float(np.sum(np.nan_to_num(gap, nan=np.inf) < self.reward_config.dr_headway))

    def agent_rewards(self, record: dict[str, Any], components: Components) -> np.ndarray | None:
        c = self.reward_config
        if c.dr_team:
            return None
        r_a, r_p, arrived, changed = self._terms
        w1, w2 = c.dr_omega[:2]
        own = w1 * np.array(r_a, dtype=bool) + w2 * np.array(r_p) + c.dr_arrival * arrived
        if changed is not None:
            own = own - c.lane_change_cost * changed
        return own + components["flow"] + components["safety"]


class RewardError(RuntimeError):
    """A user's reward that raised or returned something that is not a finite number."""


class CallableReward(TeamRewardWrapper):
    """A user's reward: ``fn(record, config) -> float | dict[str, float]`` (components). An
    exception or a non-finite value stops the run with a :class:`RewardError` naming the
    reward and the step (train.py writes a checkpoint first)."""

    name = "callable"

    def __init__(self, env, fn: Callable, config: RewardConfig | None = None,
                 name: str | None = None) -> None:
        super().__init__(env, config)
        self.fn = fn
        self.name = name or getattr(fn, "__name__", "callable")
        self._calls = 0

    def team_reward(self, record: dict[str, Any]) -> Components:
        self._calls += 1
        try:
            out = self.fn(record, self.reward_config)
            components = {str(k): float(v) for k, v in out.items()} if isinstance(out, dict) \
                else {"total": float(out)}
        except Exception as err:  # noqa: BLE001 - the user's code: say where it failed
            raise RewardError(f"{self._where()} raised {type(err).__name__}: {err}") from err
        bad = {k: v for k, v in components.items() if not math.isfinite(v)}
        if bad:
            raise RewardError(f"{self._where()} returned non-finite values {bad}: a reward must be finite")
        self.add_lane_change_cost(record, components)
        return components

    def _where(self) -> str:  # built only for an error: team_reward runs every step
        return (f"reward {self.name} at step {self.env.unwrapped.episode_step} of an episode (its call "
                f"{self._calls} in this env copy)")
