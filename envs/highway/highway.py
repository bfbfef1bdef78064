"""The SUMO highway ParallelEnv; its documentation is ``envs/highway_v0.py``'s docstring."""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import observation as ob
from . import render as rd
from . import sumo_backend
from .config import MAX_SEED, OBJECTIVES, HighwayConfig
from .scenario import EXIT_EDGES
from .traffic import SumoTraffic

N_ACTIONS = 9  # 3 lateral (right, hold, left) x 3 longitudinal (slow, keep, speed up)
KEEP_HOLD = 4  # action index of "keep speed, hold lane"
ONLY_KEEP_HOLD = np.eye(N_ACTIONS, dtype=bool)[KEEP_HOLD]
HOLD_LANE_OFFSET = 3  # action 3 * lat + lon with lat = 1: hold lane


def repeat_action(action: int) -> int:
    """A decision's action in its later simulation steps: the same speed action, hold lane."""
    return HOLD_LANE_OFFSET + int(action) % 3


class SlotStep(NamedTuple):
    """One step by slot (``HighwayEnv.step_slots``); rows of ``obs``/``masks`` follow ``live``."""

    acting: list[int]  # the slots that acted (held a vehicle before the step), ascending
    live: list[int]  # the slots holding a vehicle after it, ascending
    row_of: dict[int, int]  # live slot -> its row in obs / masks
    obs: np.ndarray  # (len(live), obs_dim) their observations
    masks: np.ndarray  # (len(live), 9) their action masks
    exits: dict[int, str]  # slot -> outcome of the vehicles that left ("": lost in a restart)
    truncate_all: bool  # the episode's time limit: every acting slot is truncated
    left_rows: dict[int, np.ndarray]  # acting slots no longer live -> their last observation
    entered: list[int]  # live slots whose CAV entered during the step (none at the limit)

    def obs_of(self, k: int) -> np.ndarray:
        """An acting slot's observation after the step: its new row, or its last if it left."""
        i = self.row_of.get(k)
        return self.obs[i] if i is not None else self.left_rows[k]

    def mask_of(self, k: int) -> np.ndarray:
        """An acting slot's action mask after the step (keep speed and lane if it left)."""
        i = self.row_of.get(k)
        return self.masks[i] if i is not None else ONLY_KEEP_HOLD


def _sumo_errors() -> tuple[type[BaseException], ...]:
    import libsumo
    import traci

    return (libsumo.TraCIException, libsumo.FatalTraCIError, traci.exceptions.TraCIException,
            traci.exceptions.FatalTraCIError)


class HighwayEnv(SumoTraffic, ParallelEnv):
    metadata = {"render_modes": ["human", "rgb_array"], "name": "highway_v0",
                "is_parallelizable": True, "render_fps": 10}

    def __init__(self, config: HighwayConfig | None = None, **kwargs: Any) -> None:
        cfg = config.replace(**kwargs) if config is not None else HighwayConfig(**kwargs)
        self.config = cfg
        self.render_mode = cfg.render_mode
        self._frame_outcomes: dict[str, int] = {}  # for rgb_array frames (_note_for_frames)
        self._frame_events: list[tuple[str, float, int, int]] = []
        self.possible_agents = [f"cav_{k}" for k in range(cfg.n_slots)]
        self.agent_name_mapping = {a: k for k, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.obs_dim = ob.obs_dim(cfg.max_neighbours)
        self.state_dim = cfg.n_slots * (1 + ob.N_OWN) + cfg.n_lanes + 1
        self._obs_space = spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)
        self._act_space = spaces.Discrete(N_ACTIONS)
        self.state_space = spaces.Box(-np.inf, np.inf, (self.state_dim,), np.float32)
        self._in_target = np.array(  # (goal, lane) -> is a target lane of that goal
            [[lane in cfg.target_lanes[o] for lane in range(cfg.n_lanes)] for o in OBJECTIVES])
        self._obs_params = ob.ObsParams(
            cfg.road_length, cfg.n_lanes, cfg.speed_limit, cfg.obs_range, cfg.d_max,
            cfg.cav_length, cfg.max_neighbours,
            cfg.lane_change_min_gap if cfg.mask_unsafe_lane_changes else None,
            cfg.lane_change_entry_guard)
        self._exit_of_lane = [self._exit_for(lane) for lane in range(cfg.n_lanes)]
        self._lane_end = [math.inf] * cfg.n_lanes  # every lane of the highway reaches an exit
        self._zero_obs = np.zeros(self.obs_dim, dtype=np.float32)
        self._sumo: Any = None
        self._sumo_drives = cfg.cav_control == "sumo"
        # near the road's end a CAV is routed to its lane's exit: always for the policy's CAVs
        self._follows_lane_routes = not self._sumo_drives or cfg.sumo_task == "same"
        self._restart_warned = False
        self.stats: dict[str, int] = {}
        self.step_record: dict[str, Any] = {}

    # --- PettingZoo API --------------------------------------------------------------------
    @functools.cache  # noqa: B019 - one space object per agent, as required
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or not 0 <= seed <= MAX_SEED):
            raise ValueError(f"seed={seed!r} is out of range: allowed is an integer in 0..{MAX_SEED}")
        if seed is not None or self._sumo is None:
            if seed is None:
                seed = self.config.sumo_seed
            if seed is None:
                seed = int(np.random.default_rng().integers(2**31 - 1))
            self._start(int(seed))
            self._episodes_since_start = 0
        elif self.config.restart_every and self._episodes_since_start >= self.config.restart_every:
            # The authors' periodic restart: a new simulation, a new seed, an empty road.
            restarts = self.stats["periodic_restarts"] + 1
            self._start((self._seed + 1) % (MAX_SEED + 1), keep_stats=True)
            self.stats["periodic_restarts"] = restarts
            self._episodes_since_start = 0
        self._episodes_since_start += 1
        self.episode_step = 0
        live = self._live_slots()
        self._used = set(live)
        self.agents = [self.possible_agents[k] for k in live]
        obs, masks = self._observe(live)
        self.step_record = self._make_record([], [], [], ([], [], []), {}, 0)
        self._frame_outcomes, self._frame_events = {}, []
        names = self.agents
        return ({a: obs[i] for i, a in enumerate(names)},
                {a: self._slot_info(k, masks[i]) for i, (a, k) in enumerate(zip(names, live, strict=False))})

    def step(self, actions: dict[str, Any]):
        self._require_started("step()")
        if not isinstance(actions, dict):
            raise TypeError(f"step() takes a dict agent -> action (PettingZoo's parallel API), "
                            f"not {type(actions).__name__}")
        acting = self._live_slots()
        out = self._advance(acting, self._acts_of(acting, self._validated_actions(actions)))
        observations, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for k in acting:
            agent, outcome = self.possible_agents[k], out.exits.get(k)
            observations[agent], rewards[agent] = out.obs_of(k), 0.0
            terms[agent] = bool(outcome)  # a restart ends slots by truncation, outcome ""
            truncs[agent] = out.truncate_all or outcome == ""
            infos[agent] = self._slot_info(k, out.mask_of(k))
            if outcome:
                infos[agent]["exit"] = outcome
        for k in out.entered:  # CAVs that entered during this step
            agent = self.possible_agents[k]
            observations[agent], rewards[agent] = out.obs_of(k), 0.0
            terms[agent] = truncs[agent] = False
            infos[agent] = self._slot_info(k, out.mask_of(k))
        return observations, rewards, terms, truncs, infos

    def step_slots(self, actions: dict[int, int]) -> SlotStep:
        """``step`` without PettingZoo's per-agent dicts, for vector layers: ``actions`` maps
        a slot to an action index (slots not given keep speed and lane); the result says per
        slot what ``step``'s dicts say per agent (the same simulation, record and rewards:
        ``step`` is built on it). Agent ``cav_k`` is slot ``k``."""
        self._require_started("step_slots()")
        acting = self._live_slots()
        return self._advance(acting, self._acts_of(acting, actions))

    def _advance(self, acting: list[int], acts: list[int]) -> SlotStep:
        """Apply ``acts`` of the ``acting`` slots, step SUMO, observe, record the step."""
        left_rows = self._last_rows  # a slot whose vehicle leaves keeps its last observation
        prev = ([self._x[k] for k in acting], [self._lane[k] for k in acting],
                [self._v[k] for k in acting])
        goals = [self._goal[k] for k in acting]
        lost = False
        try:
            lane_cmd = [0] * len(acting) if self._sumo_drives else self._apply_actions(acting, acts)
            self._sumo.simulationStep()
            exits, collided = self._collect()
        except _sumo_errors() as err:
            self._recover(err)
            lane_cmd = [0] * len(acting)
            # The lost vehicles' slots end by truncation (outcome ""), not by an exit.
            exits, collided, lost = {k: "" for k in acting}, 0, True
        self.episode_step += 1
        truncate_all = self.episode_step >= self.config.episode_steps
        live = self._live_slots()
        obs, masks = self._observe(live)
        row_of = {k: i for i, k in enumerate(live)}
        left = {k: left_rows.get(k, self._zero_obs) for k in acting if k not in row_of}
        was_acting = set(acting)
        entered = [] if truncate_all else [k for k in live if k not in exits and k not in was_acting]
        self.step_record = self._make_record(acting, acts, lane_cmd, prev, exits, collided,
                                             goals, lost)
        if self.render_mode == "rgb_array":
            self._note_for_frames(self.step_record)
        self.agents = [] if truncate_all else [
            self.possible_agents[k] for k in live if k not in exits
        ]
        return SlotStep(acting, live, row_of, obs, masks, exits, truncate_all, left, entered)

    def _require_started(self, what: str) -> None:
        if self._sumo is None:
            raise RuntimeError(f"{what} called before reset(): call reset() first")

    def state(self) -> np.ndarray:
        self._require_started("state()")
        cfg = self.config
        per_slot = np.zeros((cfg.n_slots, 1 + ob.N_OWN), dtype=np.float32)
        live = self._live_slots()
        per_slot[live, 0] = 1.0
        if live:
            per_slot[live, 1:] = np.stack([self._last_rows[k][: ob.N_OWN] for k in live])
        return np.concatenate([per_slot.ravel(), self.traffic_state()])

    def team_state(self, seat_obs: np.ndarray, occupied: np.ndarray) -> np.ndarray:
        """A vector layer's global state from its seats' observations (rows) and occupancy:
        per seat [occupied, its 10 own features], then ``traffic_state()``."""
        flags = occupied.reshape(-1, 1).astype(np.float32)
        per_seat = np.concatenate([flags, seat_obs[:, : ob.N_OWN]], axis=1)
        return np.concatenate([per_seat.ravel(), self.traffic_state()]).astype(np.float32)

    def traffic_state(self) -> np.ndarray:
        """The traffic part of ``state()``: vehicles per lane / 10, mean speed / v_max."""
        self._require_started("traffic_state()")
        cfg, road = self.config, self._road
        lane_counts = np.bincount(road["lane"], minlength=cfg.n_lanes)[: cfg.n_lanes]
        mean_v = sum(road["v"]) / len(road["v"]) / cfg.speed_limit if road["v"] else 0.0
        return np.concatenate([lane_counts / 10.0, [mean_v]]).astype(np.float32)

    def action_masks(self) -> dict[str, np.ndarray]:
        """Masks of the live agents, as given in the last ``infos[agent]["action_mask"]``."""
        self._require_started("action_masks()")
        return {self.possible_agents[k]: self._last_masks[k] for k in self._live_slots()}

    def add_vehicle(self, cav: bool, objective: str, lane: int, x: float, speed: float) -> str:
        """Insert a vehicle at a given place (scripted scenes, tests); it enters at the next
        ``step``, a CAV then taking a slot. Returns its SUMO id."""
        if self._sumo is None:
            raise RuntimeError("add_vehicle() needs a running simulation: call reset() first")
        if objective not in OBJECTIVES:
            raise ValueError(f"objective={objective!r} is unknown: allowed are {OBJECTIVES}")
        if not 0 <= lane < self.config.n_lanes:
            raise ValueError(f"lane={lane!r} is out of range: allowed is 0..{self.config.n_lanes - 1}")
        kind = "cav" if cav else "hdv"
        self._added += 1
        vid = f"{kind}_{objective}.added{self._added}"
        # A CAV's SUMO route is the exit of its lane (SUMO refuses to insert a vehicle that
        # cannot reach its route); its objective is ours, read from the id. HDVs route to
        # their objective and must be placed where SUMO can still change lanes for it.
        route = OBJECTIVES[self._in_target[:, lane].argmax()] if cav else objective
        self._sumo.vehicle.add(vid, f"r_{route}", typeID=kind, departLane=str(lane),
                               departPos=str(x), departSpeed=str(speed))
        return vid

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        r, cfg = self._road, self.config
        events = [(kind, x, lane, self.episode_step - at) for kind, x, lane, at in self._frame_events
                  if 0 <= self.episode_step - at < rd.EVENT_FRAMES]
        return rd.draw_scene(rd.Scene(
            cfg.road_length, cfg.n_lanes, cfg.target_lanes, r["x"], r["lane"], r["cav"], r["goal"],
            cfg.cav_length, time_s=self.episode_step * cfg.step_length, step=self.episode_step,
            episode_steps=cfg.episode_steps, outcomes=dict(self._frame_outcomes),
            events=events, **self._render_labels()))

    def _render_labels(self) -> dict[str, Any]:
        """What a frame calls the exits and the CAVs (a variant of the road overrides it)."""
        return {}

    def _note_for_frames(self, record: dict[str, Any]) -> None:
        """This episode's outcomes and the last second's collisions and wrong-lane exits, for
        ``render`` (only with ``render_mode="rgb_array"``)."""
        self._frame_events = [e for e in self._frame_events if self.episode_step - e[3] < rd.EVENT_FRAMES]
        outcomes = self._frame_outcomes
        for outcome, x, lane in zip(record["exit"], record["x_prev"], record["lane_prev"], strict=True):
            if not outcome:
                continue
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            if outcome in ("collision", "wrong_lane"):
                self._frame_events.append((outcome, float(x), int(lane), self.episode_step))

    def close(self) -> None:
        if self._sumo is not None:
            sumo_backend.close(self._sumo)
            self._sumo = None

    def __getstate__(self) -> dict:
        # SuperSuit cloudpickles the env: never ship a live simulation handle.
        state = self.__dict__.copy()
        state["_sumo"] = None
        return state

    def _validated_actions(self, actions: dict[str, Any]) -> dict[int, int]:
        """PettingZoo's agent -> action dict as slot -> action, every entry checked."""
        by_slot = {}
        for agent, a in actions.items():
            if agent not in self.agent_name_mapping:
                raise ValueError(f"unknown agent {agent!r}: allowed are {self.possible_agents}")
            try:
                a_int = int(a)
            except (TypeError, ValueError, OverflowError):  # inf, nan, strings, None
                a_int = -1
            if a_int != a or not 0 <= a_int < 9:
                raise ValueError(f"action {a!r} for {agent} is outside Discrete(9): allowed is 0..8")
            by_slot[self.agent_name_mapping[agent]] = a_int
        return by_slot

    @staticmethod
    def _acts_of(acting: list[int], actions: dict[int, int]) -> list[int]:
        """Each acting slot's action (keep speed and lane where none is given); actions for
        empty slots are ignored."""
        index = {k: i for i, k in enumerate(acting)}
        acts = [KEEP_HOLD] * len(acting)
        for k, a in actions.items():
            if not 0 <= a < 9:
                raise ValueError(f"action {a!r} for slot {k} is outside Discrete(9): allowed is 0..8")
            i = index.get(k)
            if i is not None:
                acts[i] = a
        return acts

    def _apply_actions(self, acting: list[int], acts: list[int]) -> list[int]:
        """Eq. 5 speed and Eq. 7 lane commands; returns the lane change done (-1, 0, +1)."""
        cfg, veh = self.config, self._sumo.vehicle
        dv, vmax, top = cfg.acc_step * cfg.step_length, cfg.speed_limit, cfg.n_lanes - 1
        lane_cmd = []
        for k, a in zip(acting, acts):
            lane = self._lane[k]
            target = lane + a // 3 - 1
            impossible = target == lane or target < 0 or target > top  # Eq. 7: -> hold
            lane_cmd.append(0 if impossible else target - lane)
        if cfg.lane_change_yield:
            lane_cmd = self._yield_lane_changes(acting, lane_cmd)
        for k, a, cmd in zip(acting, acts, lane_cmd):
            vid = self._slot_vid[k]
            veh.setSpeed(vid, min(max(self._v[k] + (a % 3 - 1) * dv, 0.0), vmax))
            if cmd:
                veh.changeLane(vid, self._lane[k] + cmd, cfg.step_length)
        return lane_cmd

    def _yield_lane_changes(self, acting: list[int], lane_cmd: list[int]) -> list[int]:
        """Beyond the paper: of two CAVs changing into the same lane from both sides at once,
        side by side within the gap mask's distance, the rear one holds (ties: the later slot).
        The gap mask, computed on positions before the step, cannot see the other's move."""
        reach = self.config.cav_length + self.config.lane_change_min_gap
        moves = [(self._lane[k] + cmd, cmd, self._x[k], -k) for k, cmd in zip(acting, lane_cmd)]

        def yields(target: int, cmd: int, x: float, order: int) -> bool:
            return any(t == target and c == -cmd and abs(xo - x) < reach and (x, order) < (xo, o)
                       for t, c, xo, o in moves)

        return [cmd if not cmd or not yields(*move) else 0 for cmd, move in zip(lane_cmd, moves)]

    def _observe(self, live: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Observations (M, obs_dim) and action masks (M, 9) of the CAVs in slots ``live``."""
        road = self._road
        position = {vid: i for i, vid in enumerate(road["ids"])}
        egos = [position[self._slot_vid[k]] for k in live]
        obs, masks, fronts = ob.observe(egos, [self._goal[k] for k in live], road["x"],
                                        road["lane"], road["v"], road["cav"], road["goal"],
                                        self._obs_params)
        cfg = self.config
        if cfg.obs_noise_position > 0 or cfg.obs_noise_speed > 0:  # the policy's sensors only
            obs = ob.add_sensor_noise(obs, self._obs_params, self._noise_rng, cfg.obs_noise_position,
                                      cfg.obs_noise_speed)
        if live:
            self._last_rows = dict(zip(live, obs))
            self._last_masks = dict(zip(live, masks))
            for k, front in zip(live, fronts, strict=False):
                self._gap[k] = front
        return obs, masks

    def _slot_info(self, k: int, mask: np.ndarray) -> dict[str, Any]:
        # int8, PettingZoo's and Gymnasium's mask dtype (gymnasium 1.4's sample(mask=) checks it).
        return {"action_mask": mask.view(np.int8), "vehicle": self._slot_vid[k] or self._last_vid.get(k)}

    def _make_record(self, acting, acts, lane_cmd, prev, exits, n_collided, goals=None,
                     lost: bool = False) -> dict[str, Any]:
        """The documented record of the last step (see the module docstring of highway_v0).

        ``lost``: SUMO was restarted during the step and the acting vehicles are gone; their
        last known state stands in for the new one (no motion, no gap), so rewards see neither
        a jump to x = 0 nor a false penalty."""
        road, m = self._road, len(acting)
        goals = [self._goal[k] for k in acting] if goals is None else goals
        if lost:
            now = (prev[0], prev[2], [math.nan] * m, prev[1])
        else:
            now = ([self._x[k] for k in acting], [self._v[k] for k in acting],
                   [self._gap[k] for k in acting], [self._lane[k] for k in acting])
        # One array for all per-slot columns: a numpy call per column costs more than the data.
        cols = np.array([
            prev[0], prev[2], now[0], now[1], now[2], prev[1], goals, now[3], acts, lane_cmd,
            acting,
        ], dtype=np.float64).reshape(11, m)
        x_prev, v_prev, x, v, gap = cols[:5]
        lane_prev, goal, lane, action, lane_change_cmd, slots = cols[5:].astype(np.int64)
        if self._sumo_drives:  # nothing was commanded: SUMO's own lane changes count
            lane_change_cmd = lane - lane_prev
        exit_codes = np.array([exits.get(k, "") for k in acting], dtype=object)
        if exits:
            gap[exit_codes != ""] = np.nan
        return {
            "episode_step": self.episode_step, "slots": slots, "goal": goal, "action": action,
            "x_prev": x_prev, "lane_prev": lane_prev, "v_prev": v_prev, "x": x, "lane": lane,
            "v": v, "lane_change_cmd": lane_change_cmd, "lane_change": lane - lane_prev,
            "in_target": self._in_target[goal, lane], "gap": gap, "exit": exit_codes,
            "n_collided": n_collided, "road_v": np.array(road["v"], dtype=np.float64),
            "road_cav": np.array(road["cav"], dtype=bool), "n_road": len(road["v"]),
        }

    def _exit_for(self, lane: int) -> str:
        for objective, lanes in self.config.target_lanes.items():
            if lane in lanes:
                return EXIT_EDGES[objective]
        raise AssertionError(lane)

    def _live_slots(self) -> list[int]:
        return list(self._live)

    # --- what a vector layer reads between steps (the seats: sb3_diffrew.vec.seats) ------------
    def live_slots(self) -> list[int]:
        """The slots with a CAV on the road now, in slot order."""
        return list(self._live)

    def slot_observation(self, k: int) -> np.ndarray:
        """Slot ``k``'s current observation row (live slots only)."""
        return self._last_rows[k]

    def slot_mask(self, k: int) -> np.ndarray:
        """Slot ``k``'s current action mask, bool (live slots only)."""
        return self._last_masks[k]

    def slot_position(self, k: int) -> float:
        """Slot ``k``'s CAV's front-bumper position on the road, m (live slots only)."""
        return self._x[k]
