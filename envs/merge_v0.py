"""merge_v0: an on-ramp's CAVs and the mainline's CAVs merging among human drivers (beyond
the paper, which names merging zones as future work).

Usage::

    from envs import merge_v0
    env = merge_v0.parallel_env(penetration=0.5)         # PettingZoo ParallelEnv
    python train.py --env merge-v0 --algo mappo --reward dr --episodes 1000

Scenario
    One edge of ``n_lanes`` = 5 lanes, 250 m, 25 m/s: lane 0 is the acceleration lane, which
    the ramp's vehicles enter (``ramp_flow`` = 400 veh/h) and which ends at the merge point,
    the road's end; lanes 1-4 are the mainline (``flow_per_lane`` = 250 veh/h/lane, as on the
    highway), which goes on. Every vehicle's target is the mainline (lanes 1-4): a ramp vehicle (objective
    ``right``, it came in on the right) must change left before the merge point, a mainline
    vehicle (``straight``) must not be caught in the acceleration lane. Human drivers merge by
    themselves (LC2013; one waits at the merge point when no gap opens). Everything else
    (Poisson flows, 5 m/s departures, the penetration, Eq. 5 and Eq. 7 actions, masks, real
    collisions, 18 s episodes, 25 slots) is the highway's: ``envs/highway_v0.py``.

Outcomes
    ``success``: left the road onto the mainline; ``wrong_lane``: reached the merge point in
    the acceleration lane (missed the merge; SUMO would hold it there, so it is taken off the
    road); ``collision`` and ``stalled`` as on the highway.

Observation, actions, state, step record
    The highway's (``Box(50,)``, ``Discrete(9)``, ``env.step_record``) on 5 lanes: a CAV sees
    its lane (0: the acceleration lane) and its origin in the goal one-hot (``right``: from the
    ramp), and each neighbour row says whether that vehicle shares it (ramp or mainline).

Rewards
    GR, CR and DR apply unchanged, each reading the mainline as every CAV's target lanes: GR's
    intention term pays a CAV in the mainline; DR's potential (Eq. 21) peaks at the merge point
    on the mainline, the way point of every CAV (the paper's suggestion of way points in place
    of the target lane, with one way point: the road ends at the merge).

References
    SUMO's driver (``evaluate.py --policy sumo``) merges every ramp vehicle at the default
    flows; ``keep`` (every CAV keeps speed and lane) merges almost none.

Version history
    v0: first release (SUMO 1.28).
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers

from . import highway_v0, registry
from .merge.config import MergeConfig
from .merge.env import MergeEnv

__all__ = ["ENV_ID", "MergeConfig", "MergeEnv", "SCENARIO", "env", "parallel_env", "raw_env"]

ENV_ID = "merge-v0"
PROFILES: dict[str, dict[str, Any]] = {"paper": {}}  # the highway paper's settings on this road


def parallel_env(config: MergeConfig | None = None, **kwargs: Any) -> MergeEnv:
    """The merging zone as a PettingZoo ParallelEnv; keywords are MergeConfig fields."""
    return MergeEnv(config, **kwargs)


def raw_env(**kwargs: Any):
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any):
    """AEC version of :func:`parallel_env`."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))


HIGHWAY = highway_v0.SCENARIO
SCENARIO = registry.register(registry.Scenario(
    id=ENV_ID, config_type=MergeConfig, make_env=MergeEnv, parallel_env=MergeEnv, profiles=PROFILES,
    n_actions=HIGHWAY.n_actions, keep_action=HIGHWAY.keep_action, repeat_action=HIGHWAY.repeat_action,
    obs_dim=HIGHWAY.obs_dim, state_dim=HIGHWAY.state_dim, fixed_agents=HIGHWAY.fixed_agents))
