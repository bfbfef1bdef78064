"""highway_v0: CAVs among human drivers on a 4-lane, 250 m SUMO road with three exits.

The scenario of Han et al., "A differentiated reward method for reinforcement learning based
multi-vehicle cooperative decision-making algorithms" (Table 1), driven by real SUMO.

Usage::

    from envs import highway_v0
    env = highway_v0.parallel_env(penetration=0.5)      # PettingZoo ParallelEnv
    aec = highway_v0.env(penetration=0.5)               # AEC version
    env = highway_v0.parallel_env(profile="authors")    # the scenario the authors' code ran

Scenario
    One direction of an 8-lane road: ``n_lanes`` = 4 lanes (SUMO index 0 = rightmost), 250 m,
    25 m/s limit. At the end three exits: left (fed by the leftmost lane), straight (the middle
    lanes), right (the rightmost lane). Poisson inflow ``flow_per_lane`` veh/h/lane, random
    departure lane at 5 m/s (``depart_speed``; paper silent, from the authors' code),
    objective left/straight/right with probability 1/3 each, a share ``penetration`` of CAVs.
    Human drivers (HDVs) use SUMO's Krauss and LC2013 models and head for their exit lanes.
    CAVs are driven only by their actions: speedMode 32 (no SUMO speed check, so Eq. 5 is
    applied exactly) and laneChangeMode 0 (no lane change of SUMO's own; commanded changes
    are executed regardless of others). ``sumo_safety=True`` sets speedMode 31 and
    laneChangeMode 512 (SUMO keeps safe speeds and gaps) instead.
    Collisions are real: SUMO removes both vehicles (``--collision.action remove``,
    ``--collision.mingap-factor 0``, no teleports) and they are reported.

Profiles
    ``profile="paper"`` (default) is the above. ``profile="authors"`` is the scenario of the
    authors' released code: 23 m/s lanes, periodic inflow at 340 veh/h/lane, objectives
    24/51/24 %, IDM for every vehicle, every lane feeding every exit, HDVs with strategic lane
    changes only, CAVs with speedMode 25 / laneChangeMode 1, collisions teleported, a start
    once 2 CAVs are on the road, SUMO restarted every 2000 episodes, slow vehicles removed when
    more than 15 CAVs are on the road, 25 slots. Each is a HighwayConfig field
    (``envs/highway/profiles.py``); keywords override the profile.

Agents
    ``possible_agents`` = ``cav_0`` ... ``cav_{K-1}`` (K = ``n_slots``, default 25), fixed
    slots. A CAV entering the road takes the lowest free slot not yet used in the current
    episode and keeps it while it is on the road, across episode boundaries too. ``agents``
    holds the slots with a CAV on the road now. A CAV without a free slot is driven by SUMO
    and counted in ``env.stats["cav_uncontrolled"]``. The step its vehicle leaves, a slot
    returns ``terminated=True`` and ``infos[slot]["exit"]``:

    - ``success``: left the 250 m road in one of its target lanes (Eq. 29);
    - ``wrong_lane``: left the road in another lane (a CAV is routed to the exit of the lane it
      is in, so it never sticks at the end of the road);
    - ``collision``: involved in a collision;
    - ``stalled``: stood still longer than ``stall_time`` (30 s) and was removed.

    At the ``episode_steps``-th step (180 = 18 s) every live slot is truncated; the traffic
    goes on. At low penetration ``agents`` is often empty for a while: that is not the end of
    the episode (only the truncation is), and ``step({})`` is valid then. New agents appear in
    the returned observations the step their vehicle enters.

Episodes
    ``reset()`` without a seed continues the running simulation (vehicles stay, slots keep
    their vehicles). ``reset(seed=s)`` (re)starts SUMO with ``--seed s`` and simulates
    ``warmup_steps`` (20 s) to fill the road. SUMO starts lazily in ``reset()``, so the env
    pickles. A SUMO failure mid-run is caught: the env warns once, restarts SUMO, truncates the
    live slots and goes on (``env.stats["sumo_restarts"]``).

Observation space
    ``Box(50,)`` float32 per agent: 10 own features (Eq. 1) then ``max_neighbours`` = 8 rows of
    5 neighbour features (Eq. 2), nearest first; the order and scaling are documented in
    :mod:`envs.highway.observation`. ``state()`` / ``state_space`` (Box(K*11 + n_lanes + 1)):
    per slot [occupied, its 10 own features] (zeros when empty), then vehicles per lane / 10
    and the mean speed / v_max of all vehicles on the road.

Action space
    ``Discrete(9)``: index a = 3 * lat + lon with lon = a % 3 in (decelerate, keep,
    accelerate) and lat = a // 3 in (right, hold, left); 4 = keep speed, hold lane. Speed:
    v' = clip(v + (lon - 1) * acc_step * dt, 0, v_max) (Eq. 5). A lane change off the road
    becomes "hold" (Eq. 7). ``infos[slot]["action_mask"]`` (9 int8 0/1, PettingZoo's
    convention) masks lane changes off the road and, with ``mask_unsafe_lane_changes``,
    into a lane with a vehicle within
    ``lane_change_min_gap`` (1 m, the authors' 6 m front to front) bumper to bumper; the gap
    mask is advice, not enforced. ``lane_change_entry_guard`` (beyond the paper, 0: off) also
    masks them while a CAV's rear is within that many metres of the road's start, where SUMO
    inserts vehicles during the step, unseen by a mask computed before it.
    ``lane_change_yield`` (beyond the paper, False: off): of two CAVs changing into the same
    lane from both sides in one step, side by side, the rear one holds (a mask cannot see the
    other's move).

Rewards
    The env returns 0 for every agent; reward wrappers (``sb3_diffrew.rewards``: GR, CR, DR)
    compute the team reward from ``env.step_record``, the documented record of the last step:
    per acting slot (arrays in ``slots`` order) ``goal``, ``action``, ``x_prev``/``x``,
    ``lane_prev``/``lane``, ``v_prev``/``v``, ``lane_change_cmd`` (commanded, after Eq. 7 and the yield),
    ``lane_change`` (done), ``in_target``, ``gap`` (to the leader, d_max if none, NaN if it
    left), ``exit`` ('' or the outcome); and ``n_collided`` (vehicles in collisions this step),
    ``road_v`` / ``road_cav`` (speed and type of every vehicle on the road), ``n_road``.
    Rewards and metrics never query SUMO.

Stepping by slot (beyond PettingZoo)
    ``env.step_slots({slot: action})`` is ``step`` without the per-agent dicts (agent
    ``cav_k`` is slot ``k``): it returns a ``SlotStep`` (acting and live slots, their
    observation and mask rows, exits, the rows of the slots that left) and sets the same
    ``step_record``. The vector layer (``sb3_diffrew.vec.seats``) steps the env this way;
    ``step`` is built on it, and a test checks that both give the same run.

Every slot an agent, every step (SuperSuit)
    ``fixed_agents(env)`` presents all ``n_slots`` agents at every step (an empty slot: zero
    observation, reward 0, only keep-hold legal) and ends the episode only at the truncation,
    for every slot at once: what SuperSuit's ``pettingzoo_env_to_vec_env_v1`` needs::

        import supersuit as ss
        from sb3_diffrew.rewards import make_reward_env
        env = highway_v0.fixed_agents(make_reward_env(highway_v0.parallel_env(), "dr"))
        venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=2,
                                     base_class="stable_baselines3")

    See :mod:`envs.highway.fixed_agents` and ``docs/supersuit.md``.

Arguments
    Every field of :class:`envs.highway.config.HighwayConfig` is a keyword with the paper's
    default; bad values raise ``ValueError`` naming the parameter and the allowed range.

Rendering
    ``render_mode="rgb_array"``: a top-down image drawn from vehicle states (headless);
    ``render_mode="human"``: sumo-gui through TraCI (needs a display; says so at once).

Backends and SUMO-driven CAVs
    ``backend="auto"`` (default) runs libsumo while this process runs no other highway env and
    TraCI, with a one-line notice, for a second one (two envs side by side just work).
    ``cav_control="sumo"`` (beyond the paper) lets SUMO's Krauss and LC2013 drive the CAVs as
    they drive HDVs; actions are ignored and ``lane_change_cmd`` records SUMO's lane changes.
    A SUMO that fails or stops answering (TraCI, 60 s) is replaced (``stats["sumo_restarts"]``).

Version history
    v0: first release (SUMO 1.28). Masks became int8; ``backend="auto"``; ``cav_control``;
    ``fixed_agents``.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers

from . import registry
from .highway import observation as ob
from .highway.config import HighwayConfig
from .highway.fixed_agents import FixedAgents, fixed_agents
from .highway.highway import KEEP_HOLD, N_ACTIONS, HighwayEnv, repeat_action
from .highway.profiles import ENV_PROFILES, profile_env

__all__ = ["ENV_ID", "FixedAgents", "HighwayConfig", "HighwayEnv", "SCENARIO", "env", "fixed_agents",
           "parallel_env", "raw_env"]

ENV_ID = "highway-v0"


def parallel_env(profile: str = "paper", config: HighwayConfig | None = None, **kwargs: Any) -> HighwayEnv:
    """The highway scenario as a PettingZoo ParallelEnv; ``profile`` picks the scenario
    (``paper`` or ``authors``, see ``envs.highway.profiles``), keywords are HighwayConfig
    fields on top of it. A whole ``config`` may be given instead of the profile."""
    if config is not None:
        return HighwayEnv(config, **kwargs)
    return HighwayEnv(profile_env(profile, **kwargs))


def raw_env(**kwargs: Any):
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any):
    """AEC version of :func:`parallel_env`."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))


def _state_dim(config: HighwayConfig, n_seats: int) -> int:
    """Per seat [occupied, 10 own features], then vehicles per lane / 10 and mean speed."""
    return n_seats * (1 + ob.N_OWN) + config.n_lanes + 1


# The seam's entry: what the learning side knows of this scenario (``envs.registry``).
SCENARIO = registry.register(registry.Scenario(
    id=ENV_ID, config_type=HighwayConfig, make_env=HighwayEnv, parallel_env=HighwayEnv,
    profiles=ENV_PROFILES, n_actions=N_ACTIONS, keep_action=KEEP_HOLD, repeat_action=repeat_action,
    obs_dim=lambda config: ob.obs_dim(config.max_neighbours), state_dim=_state_dim,
    fixed_agents=fixed_agents))
