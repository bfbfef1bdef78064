"""SUMO network and routes of the merging zone, generated from a :class:`MergeConfig`.

The network is one edge ``road`` (the controlled zone) of ``n_lanes`` lanes whose lane 0,
the acceleration lane, has no continuation: lanes 1 .. n_lanes - 1 go on into ``mainline``,
so a vehicle still in lane 0 at the road's end (the merge point) cannot go on. Human drivers
(LC2013, routed onto the mainline) merge by themselves, waiting at the merge point when no
gap opens; a CAV there has missed its merge (``MergeEnv``). Ramp vehicles enter lane 0,
mainline vehicles lanes 1 .. n_lanes - 1 evenly, each a Poisson flow per (type, lane).
Vehicle ids are ``<type>_<objective>_<lane>.<n>`` (objective ``right`` from the ramp,
``straight`` on the mainline).
"""

from __future__ import annotations

from pathlib import Path

from envs.highway.config import OBJECTIVES
from envs.highway.scenario import (
    EXIT_LENGTH,
    ROAD,
    VEHICLE_TYPES,
    network_from_sources,
    routes_from_text,
    vtype_lines,
)

from .config import MAINLINE, RAMP, MergeConfig

MAINLINE_EDGE = "mainline"


def network_sources(cfg: MergeConfig) -> dict[str, str]:
    length, n = cfg.road_length, cfg.n_lanes
    speed = cfg.road_speed or cfg.speed_limit
    nodes = f"""<nodes>
  <node id="start" x="0" y="0"/>
  <node id="merge" x="{length}" y="0" type="priority"/>
  <node id="out" x="{length + EXIT_LENGTH}" y="0"/>
</nodes>
"""
    edges = f"""<edges>
  <edge id="{ROAD}" from="start" to="merge" numLanes="{n}" speed="{speed}"/>
  <edge id="{MAINLINE_EDGE}" from="merge" to="out" numLanes="{n - 1}" speed="{speed}"/>
</edges>
"""
    conns = [f'  <connection from="{ROAD}" to="{MAINLINE_EDGE}" fromLane="{lane}" toLane="{lane - 1}"/>'
             for lane in range(1, n)]
    return {"nod": nodes, "edg": edges, "con": "<connections>\n" + "\n".join(conns) + "\n</connections>\n"}


def routes_text(cfg: MergeConfig) -> str:
    share = {"cav": cfg.penetration, "hdv": 1.0 - cfg.penetration}
    lines = ["<routes>", *vtype_lines(cfg)]
    for objective in OBJECTIVES:  # one route for all: every vehicle heads for the mainline
        lines.append(f'  <route id="r_{objective}" edges="{ROAD} {MAINLINE_EDGE}"/>')
    depart_speed = "max" if cfg.depart_speed is None else f"{cfg.depart_speed:g}"
    per_lane = [(RAMP, 0, cfg.ramp_flow / 3600.0)]
    per_lane += [(MAINLINE, lane, cfg.flow_per_lane / 3600.0) for lane in range(1, cfg.n_lanes)]
    for vtype in VEHICLE_TYPES:
        for objective, lane, total in per_lane:
            rate = total * share[vtype]
            if rate <= 0:
                continue
            period = f"exp({rate:.10g})" if cfg.inflow == "poisson" else f"{1.0 / rate:.10g}"
            lines.append(
                f'  <flow id="{vtype}_{objective}_{lane}" type="{vtype}" route="r_{objective}" '
                f'begin="0" end="1e9" period="{period}" departLane="{lane}" departSpeed="{depart_speed}"/>')
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def build_network(cfg: MergeConfig) -> Path:
    return network_from_sources(network_sources(cfg))


def build_routes(cfg: MergeConfig) -> Path:
    return routes_from_text(routes_text(cfg))
