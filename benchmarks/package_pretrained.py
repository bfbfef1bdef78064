"""Put a kept run's ``best`` model into the package as a pretrained driver, with its model card.

    python benchmarks/package_pretrained.py benchmarks/results/driver_team_runs/ippo_dr_team_s0 \
        --kept benchmarks/results/driver_team/ippo_dr_team_s0 --name driver

Copies ``config.yaml``, ``best.safetensors`` and ``best.json`` into
``sb3_diffrew/pretrained/<name>/`` and writes its ``README.md`` (the card) from the run's
files: its setting, training budget and the greedy 3 x 50 evaluation kept in ``--kept``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import pandas as pd  # noqa: E402

from sb3_diffrew.run import load_config, load_sidecar  # noqa: E402
from sb3_diffrew.settings import setting_label  # noqa: E402


def card(run: Path, kept: Path) -> str:
    cfg = load_config(run)
    side = load_sidecar(run / "best.safetensors")
    rows = pd.read_csv(kept / "driver.csv")
    best = rows[rows["model"] == "best"].iloc[0]
    title = f"{cfg.algo.upper()} + {cfg.reward.upper()} at {100 * cfg.scenario.penetration:g} % penetration"
    return f"""# Pretrained driver: {title}

The main job's `best` model: `python train.py --config configs/driver.yaml` (seed {cfg.seed}),
picked at episode {side["episodes"]} of {cfg.episodes} by the training-time greedy evaluations.

- Setting: `{setting_label(cfg)}`
- Greedy, 3 trials x 50 episodes (trial seeds 1000-1002): success {best.success_rate_mean:.1f} %,
  {best.lc_freq_mean:.1f} lane changes per CAV-minute, {best.collisions_per_cav_mean:.3f} collisions per CAV,
  {best.avg_speed_mean:.2f} m/s (kept in `benchmarks/results/driver_team/`, with the other seeds).
- Use: `python evaluate.py --pretrained driver`, or `python -m sb3_diffrew.stress
  runs/pretrained_driver` after one evaluation has copied it there.
- Limits: one seed; trained on this road at this penetration and density; the stress matrix
  says how it drives elsewhere. The file is safetensors (no pickle): it loads with this
  toolkit; `python -m sb3_diffrew.export runs/pretrained_driver --out driver.zip` makes a stock
  SB3 `.zip` of it.
"""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--kept", type=Path, required=True, help="the run's kept folder (its driver.csv)")
    p.add_argument("--name", default="driver")
    args = p.parse_args()
    target = ROOT / "sb3_diffrew" / "pretrained" / args.name
    target.mkdir(parents=True, exist_ok=True)
    for file in ("config.yaml", "best.safetensors", "best.json"):
        shutil.copyfile(args.run / file, target / file)
    (target / "README.md").write_text(card(args.run, args.kept))
    print(f"packaged {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
