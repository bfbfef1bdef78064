"""SUMO network and route files generated from a :class:`HighwayConfig`, cached by content.

The network is one straight edge ``road`` (the controlled zone) that ends in a junction with
three exits: ``exit_left`` fed by the leftmost lane, ``exit_straight`` by the middle lanes and
``exit_right`` by the rightmost lane. Traffic is six Poisson flows, one per (vehicle type,
objective), each with rate ``inflow * share(type) * 1/3`` so that type and objective are
independent and the total is Poisson with the configured rate. Vehicle ids are
``<type>_<objective>.<n>``, so type and objective are read from the id without asking SUMO.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import sumo

from .config import OBJECTIVES, HighwayConfig

ROAD = "road"
EXIT_EDGES = {"left": "exit_left", "straight": "exit_straight", "right": "exit_right"}
EXIT_LENGTH = 50.0
VEHICLE_TYPES = ("cav", "hdv")


def sumo_binary(name: str) -> str:
    """Path of a binary shipped by the eclipse-sumo wheel (no system SUMO needed)."""
    path = Path(sumo.SUMO_HOME) / "bin" / name
    if not path.exists():
        raise FileNotFoundError(f"SUMO binary {name!r} not found at {path}; reinstall eclipse-sumo")
    return str(path)


def cache_dir() -> Path:
    root = os.environ.get("SB3_DIFFREW_CACHE") or Path.home() / ".cache" / "sb3_diffrew"
    path = Path(root) / "scenarios"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _write_atomic(path: Path, text: str) -> None:
    # Several worker processes may generate the same file at once: write then rename.
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


# IDM with Flow's SumoCarFollowingParams defaults, as the authors' vehicles drove.
IDM_FLOW = 'carFollowModel="IDM" accel="2.6" decel="4.5" tau="1" minGap="2.5" maxSpeed="30" speedDev="0.1"'


def _network_sources(cfg: HighwayConfig) -> dict[str, str]:
    length, n = cfg.road_length, cfg.n_lanes
    nodes = f"""<nodes>
  <node id="start" x="0" y="0"/>
  <node id="end" x="{length}" y="0" type="priority"/>
  <node id="to_left" x="{length + EXIT_LENGTH}" y="{EXIT_LENGTH / 2}"/>
  <node id="to_straight" x="{length + EXIT_LENGTH}" y="0"/>
  <node id="to_right" x="{length + EXIT_LENGTH}" y="{-EXIT_LENGTH / 2}"/>
</nodes>
"""
    middle = cfg.target_lanes["straight"]
    speed = cfg.road_speed or cfg.speed_limit
    edges = f"""<edges>
  <edge id="{ROAD}" from="start" to="end" numLanes="{n}" speed="{speed}"/>
  <edge id="exit_left" from="end" to="to_left" numLanes="1" speed="{speed}"/>
  <edge id="exit_straight" from="end" to="to_straight" numLanes="{len(middle)}" speed="{speed}"/>
  <edge id="exit_right" from="end" to="to_right" numLanes="1" speed="{speed}"/>
</edges>
"""
    if cfg.exits == "all_lanes":  # the authors' network: every lane reaches every exit
        exit_lanes = {"exit_right": 1, "exit_straight": len(middle), "exit_left": 1}
        conns = [f'  <connection from="{ROAD}" to="{edge}" fromLane="{lane}" toLane="{min(lane, m - 1)}"/>'
                 for edge, m in exit_lanes.items() for lane in range(n)]
    else:
        conns = [f'  <connection from="{ROAD}" to="exit_right" fromLane="0" toLane="0"/>']
        conns += [
            f'  <connection from="{ROAD}" to="exit_straight" fromLane="{lane}" toLane="{i}"/>'
            for i, lane in enumerate(middle)
        ]
        conns.append(f'  <connection from="{ROAD}" to="exit_left" fromLane="{n - 1}" toLane="0"/>')
    connections = "<connections>\n" + "\n".join(conns) + "\n</connections>\n"
    return {"nod": nodes, "edg": edges, "con": connections}


def _routes_text(cfg: HighwayConfig) -> str:
    share = {"cav": cfg.penetration, "hdv": 1.0 - cfg.penetration}
    lines = ["<routes>", *vtype_lines(cfg)]
    for objective in OBJECTIVES:
        lines.append(f'  <route id="r_{objective}" edges="{ROAD} {EXIT_EDGES[objective]}"/>')
    depart_speed = "max" if cfg.depart_speed is None else f"{cfg.depart_speed:g}"
    for vtype in VEHICLE_TYPES:
        for objective, prob in zip(OBJECTIVES, cfg.objective_probs):
            rate = cfg.inflow_per_s * share[vtype] * prob
            if rate <= 0:
                continue
            period = f"exp({rate:.10g})" if cfg.inflow == "poisson" else f"{1.0 / rate:.10g}"
            lines.append(
                f'  <flow id="{vtype}_{objective}" type="{vtype}" route="r_{objective}" begin="0" '
                f'end="1e9" period="{period}" departLane="random" departSpeed="{depart_speed}"/>'
            )
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def vtype_lines(cfg: HighwayConfig) -> list[str]:
    """The ``cav`` and ``hdv`` vehicle types of ``cfg``."""
    lines = []
    # HDVs: the car-following model below and LC2013 lane changing head for their exit lanes.
    krauss = f'carFollowModel="Krauss" maxSpeed="{cfg.speed_limit}"'
    model = IDM_FLOW if cfg.car_following == "idm" else krauss
    for vtype in VEHICLE_TYPES:
        color = "0,120,255" if vtype == "cav" else "200,200,200"
        attrs = model
        if vtype == "cav" and cfg.cav_control == "sumo" and cfg.sumo_task == "same":
            # SUMO's driver within the action space's acceleration bounds (Eq. 5), emergencies too
            a = f"{cfg.acc_step:g}"
            attrs = " ".join(part for part in model.split() if not part.startswith(("accel=", "decel=")))
            attrs += f' accel="{a}" decel="{a}" emergencyDecel="{a}" apparentDecel="{a}"'
        if vtype == "hdv":  # human drivers' imperfection and aggressiveness, where set
            attrs += "".join(f' {key}="{value:g}"' for key, value in
                             (("sigma", cfg.hdv_sigma), ("tau", cfg.hdv_tau),
                              ("lcAssertive", cfg.hdv_lc_assertive)) if value is not None)
        lines.append(f'  <vType id="{vtype}" length="{cfg.cav_length}" {attrs} color="{color}" '
                     'laneChangeModel="LC2013"/>')
    return lines


def _digest(*parts: str) -> str:
    return hashlib.sha1("\n".join(parts).encode()).hexdigest()[:16]


def build_network(cfg: HighwayConfig) -> Path:
    """Return the path of the network file for ``cfg``, running netconvert if not cached."""
    return network_from_sources(_network_sources(cfg))


def network_from_sources(sources: dict[str, str]) -> Path:
    """The network of plain-XML ``sources`` (``nod``, ``edg``, ``con``), cached by content."""
    key = _digest(*sources.values(), sumo.__version__ if hasattr(sumo, "__version__") else "")
    net = cache_dir() / f"net_{key}.net.xml"
    if net.exists():
        return net
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        paths = {}
        for ext, text in sources.items():
            paths[ext] = Path(tmp) / f"highway.{ext}.xml"
            paths[ext].write_text(text)
        out = Path(tmp) / "highway.net.xml"
        cmd = [
            sumo_binary("netconvert"), "-n", str(paths["nod"]), "-e", str(paths["edg"]),
            "-x", str(paths["con"]), "--no-internal-links", "--no-turnarounds",
            "--no-warnings", "-o", str(out),
        ]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"netconvert failed ({' '.join(cmd)}):\n{result.stderr}")
        os.replace(out, net)
    return net


def build_routes(cfg: HighwayConfig) -> Path:
    """Return the path of the route file (vehicle types, routes, Poisson flows) for ``cfg``."""
    return routes_from_text(_routes_text(cfg))


def routes_from_text(text: str) -> Path:
    """The route file of ``text``, cached by content."""
    path = cache_dir() / f"routes_{_digest(text)}.rou.xml"
    if not path.exists():
        _write_atomic(path, text)
    return path
