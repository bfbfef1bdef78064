"""Why a greedy PPO policy fails where the sampled one succeeds: the probability it puts on a
lane change toward the target, per decision, where one is needed.

    python benchmarks/greedy_gap.py RUN [RUN ...] [--episodes 20] [--seed 2000] [--model best]

Drives each run's model greedily (3 decimals of every number below come from these
decisions) and, at every decision of a CAV that is not in a target lane, reads the policy's
probabilities: ``p_toward`` (the mass on the three lateral moves toward the target),
``p_hold`` (the three lane-holding actions) and whether the arg-max is a move toward the
target. A 10 Hz policy can spread a lane change over many decisions, each with a small
probability: sampling then changes lanes within a few seconds, the arg-max never. Prints per
run ``run=<name> decisions=<n> p_toward_mean=<p> p_toward_p90=<p> argmax_toward=<share>
sampled_change_within_2s=<p>`` and the same by quarter of the road.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sb3_diffrew.algos import default_hyperparams, make_algo_env  # noqa: E402
from sb3_diffrew.evaluation import load_checked_model  # noqa: E402
from sb3_diffrew.run import load_config, load_sidecar  # noqa: E402

TARGET = {0: (3, 3), 1: (1, 2), 2: (0, 0)}  # goal one-hot index (left, straight, right) -> lanes


def toward_actions(direction: int) -> list[int]:
    lat = 2 if direction > 0 else 0  # a = 3 * lat + lon; lat 2 = left (+1 lane)
    return [3 * lat + lon for lon in range(3)]


def measure(run: Path, episodes: int, seed: int, model_name: str) -> dict[str, np.ndarray]:
    cfg = load_config(run)
    path = run / f"{model_name}.safetensors"
    hp = {**default_hyperparams(cfg.algo), **cfg.hyperparams}
    venv = make_algo_env(cfg.algo, hp, cfg.scenario, cfg.reward, cfg.reward_settings, 1, cfg.n_seats,
                         decision_interval=cfg.decision_interval, seat_order=cfg.seat_order,
                         env_in_learner=True, reward_state=load_sidecar(path).get("reward_state"),
                         training=False)
    model = load_checked_model(cfg, path, venv)
    n_lanes = cfg.scenario.n_lanes
    rows: dict[str, list] = {"p_toward": [], "p_hold": [], "argmax_toward": [], "x": []}
    venv.seed(seed)
    obs = venv.reset()
    done_episodes = 0
    try:
        while done_episodes < episodes:
            masks = venv.action_masks()
            with th.no_grad():
                dist = model.policy.get_distribution(th.as_tensor(obs), action_masks=masks)
                probs = dist.distribution.probs.numpy()
            for i in np.flatnonzero(masks.sum(axis=1) > 1):  # occupied seats
                lane = int(round(obs[i, 1] * (n_lanes - 1)))
                lo, hi = TARGET[int(np.argmax(obs[i, 4:7]))]
                if lo <= lane <= hi:
                    continue
                toward = toward_actions(1 if lane < lo else -1)
                rows["p_toward"].append(float(probs[i, toward].sum()))
                rows["p_hold"].append(float(probs[i, 3:6].sum()))
                rows["argmax_toward"].append(int(np.argmax(probs[i])) in toward)
                rows["x"].append(float(obs[i, 0]))
            actions = probs.argmax(axis=1)
            obs, _, _, infos = venv.step(actions)
            done_episodes += sum("episode_metrics" in info for info in infos)
    finally:
        venv.close()
    return {k: np.asarray(v, dtype=float) for k, v in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--model", default="best", choices=("best", "final"))
    args = parser.parse_args()
    th.set_num_threads(1)
    for run in args.runs:
        m = measure(run, args.episodes, args.seed, args.model)
        p = m["p_toward"]
        if not len(p):
            print(f"run={run.name} decisions=0")
            continue
        # the chance that sampling changes toward the target within 2 s (20 decisions) at the
        # median decision's probability, against the arg-max's share of such decisions
        within = 1.0 - (1.0 - np.median(p)) ** 20
        print(f"run={run.name} model={args.model} decisions={len(p)} p_toward_mean={p.mean():.3f} "
              f"p_toward_median={np.median(p):.3f} p_toward_p90={np.quantile(p, 0.9):.3f} "
              f"p_hold_mean={m['p_hold'].mean():.3f} argmax_toward={m['argmax_toward'].mean():.3f} "
              f"sampled_change_within_2s={within:.3f}")
        for q in range(4):
            sel = (m["x"] >= q / 4) & (m["x"] < (q + 1) / 4 if q < 3 else m["x"] <= 1.0)
            if sel.any():
                print(f"  road quarter {q + 1}: decisions={int(sel.sum())} p_toward_mean={p[sel].mean():.3f} "
                      f"argmax_toward={m['argmax_toward'][sel].mean():.3f}")


if __name__ == "__main__":
    main()
