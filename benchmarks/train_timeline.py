"""Where a training run's wall time goes, per vector step, for one algorithm.

    python benchmarks/train_timeline.py [--algo mappo] [--episodes 60] [--step-by-step]
        [--copy-extra-us X] [--update-threads N] [-- extra train.py args]

Runs ``train.py`` in this process (evaluation off) with timers around the learner's pieces:
the VecEnv's ``send_copies`` (a group of copies gets its actions; copy 0 steps here when it
is in the group: ``local_copy_step``, resets included) and ``receive_copies`` (waiting for a
group's workers and reading their messages), which MAPPO's pipelined rollouts call group by
group and ``step_async`` / ``step_wait`` for all copies at once (MADQN, QMIX); ``step_wait``;
the algorithm's update; and its acting (MAPPO: ``SeatPolicy.rollout_step``, once per group; MADQN:
``MADQN.predict``; QMIX: ``QMIXPolicy.q_step``). Lines
``<piece>_s=<total> <piece>_us_per_call=<mean> calls=<n>``, then the learner's CPU time
against the wall time of ``learn`` (``learner_busy_share``: the rest it waited).
``--step-by-step``: MAPPO's rollouts without the pipelining (``pipeline_rollouts=False``), to
compare ``learn_wall_s``. ``--copy-extra-us X``: every env copy's step (``step_slots``, in the
learner and in the workers) busy-waits X us more, to measure how much training would gain from
a faster env step (run with 0 and X in one command: the slope of ``learn_wall_s``).
``--update-threads N``: the algorithm's updates (``train``) on N torch threads, the rest on one,
for any of the three (train.py offers it for QMIX only, where it pays: compare ``update_s``
and ``learn_wall_s`` at 1 and 2).
"""

from __future__ import annotations

import argparse
import runpy
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs.highway.config import HighwayConfig  # noqa: E402
from envs.highway.highway import HighwayEnv  # noqa: E402
from sb3_diffrew.algos.madqn import MADQN  # noqa: E402
from sb3_diffrew.algos.mappo import MAPPO, SeatPolicy  # noqa: E402
from sb3_diffrew.algos.qmix import QMIX  # noqa: E402
from sb3_diffrew.algos.qmix.policies import QMIXPolicy  # noqa: E402
from sb3_diffrew.common.threads import torch_threads  # noqa: E402
from sb3_diffrew.vec.vec_env import SeatVecEnv, _LocalCopy  # noqa: E402

PIECES = {
    "mappo": [(SeatPolicy, "rollout_step", "act"), (MAPPO, "train", "update")],
    "madqn": [(MADQN, "predict", "act"), (MADQN, "train", "update")],
    "qmix": [(QMIXPolicy, "q_step", "act"), (QMIX, "train", "update")],
}


def timed(owner, name: str, label: str, seconds: Counter, calls: Counter) -> None:
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            seconds[label] += time.perf_counter() - start
            calls[label] += 1

    setattr(owner, name, wrapper)


def slow_down(owner, name: str, seconds: float) -> None:
    """``owner.name`` busy-waits ``seconds`` after each call (CPU work, as a costlier step
    would be); the workers inherit it (they are forked)."""
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        out = inner(*args, **kwargs)
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass
        return out

    setattr(owner, name, wrapper)


def on_threads(owner, name: str, threads: int) -> None:
    """``owner.name`` runs on ``threads`` torch threads, the rest of the run on train.py's one."""
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        with torch_threads(threads):
            return inner(*args, **kwargs)

    setattr(owner, name, wrapper)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="mappo", choices=sorted(PIECES))
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--step-by-step", action="store_true",
                        help="MAPPO: rollouts step by step, not pipelined")
    parser.add_argument("--copy-extra-us", type=float, default=0.0,
                        help="busy-wait this long more in every env copy's step")
    parser.add_argument("--update-threads", type=int, default=1,
                        help="torch threads during the algorithm's updates")
    args, extra = parser.parse_known_args()
    if args.copy_extra_us:
        slow_down(HighwayEnv, "step_slots", args.copy_extra_us * 1e-6)
    if args.step_by_step:
        MAPPO.pipeline_rollouts = property(lambda self: False, lambda self, value: None)
    seconds, calls = Counter(), Counter()
    for name in ("send_copies", "receive_copies", "step_wait"):
        timed(SeatVecEnv, name, name, seconds, calls)
    timed(_LocalCopy, "send", "local_copy_step", seconds, calls)
    for owner, name, label in PIECES[args.algo]:
        timed(owner, name, label, seconds, calls)
    learn_cpu = {}
    algo_class = {"mappo": MAPPO, "madqn": MADQN, "qmix": QMIX}[args.algo]
    if args.algo == "qmix":  # train.py's own flag
        extra = [*extra, "--update-threads", str(args.update_threads)]
    else:
        on_threads(algo_class, "train", args.update_threads)
    inner_learn = algo_class.learn

    def learn(self, *a, **kw):
        cpu, wall = time.process_time(), time.perf_counter()
        try:
            return inner_learn(self, *a, **kw)
        finally:
            learn_cpu["cpu"], learn_cpu["wall"] = time.process_time() - cpu, time.perf_counter() - wall

    algo_class.learn = learn
    with tempfile.TemporaryDirectory() as tmp:
        sys.argv = ["train.py", "--algo", args.algo, "--episodes", str(args.episodes),
                    "--eval-every", "0", "--no-progress", "--run-dir", tmp, "--run-name", "t",
                    *[a for a in extra if a != "--"]]
        start = time.perf_counter()
        try:
            runpy.run_path(str(ROOT / "train.py"), run_name="__main__")
        except SystemExit as done:  # train.py ends with sys.exit
            if done.code:
                raise
        wall = time.perf_counter() - start
    print(f"wall_s={wall:.2f}")
    for label in ("send_copies", "local_copy_step", "receive_copies", "step_wait", "act", "update"):
        n = max(calls[label], 1)
        print(f"{label}_s={seconds[label]:.2f} {label}_us_per_call={seconds[label] / n * 1e6:.0f} "
              f"calls={calls[label]}")
    print(f"learn_wall_s={learn_cpu['wall']:.2f} learner_cpu_s={learn_cpu['cpu']:.2f} "
          f"learner_busy_share={learn_cpu['cpu'] / learn_cpu['wall']:.2f}")
    print(summary_line(args.algo, extra, seconds, learn_cpu, args.episodes))


def summary_line(algo: str, extra: list[str], seconds: Counter, learn: dict[str, float],
                 episodes: int) -> str:
    """One line: the learner's wall time by piece, as shares of ``learn`` (``benchmarks/breakdown.py``).
    ``own_step``: the copy stepping in the learner; ``wait``: waiting for the workers' copies;
    ``rest``: the learner's own bookkeeping (storing, callbacks, wrappers, messages)."""
    def flag(name: str, default: str) -> str:
        return extra[extra.index(name) + 1] if name in extra else default

    wall = learn["wall"]
    own = seconds["local_copy_step"]
    wait = seconds["step_wait"] + seconds["receive_copies"] + seconds["send_copies"] - own
    pieces = {"own_step": own, "wait": max(wait, 0.0), "act": seconds["act"], "update": seconds["update"]}
    pieces["rest"] = max(wall - sum(pieces.values()), 0.0)
    steps = episodes * HighwayConfig().episode_steps  # every copy's env steps
    shares = " ".join(f"{k}_share={v / wall:.2f}" for k, v in pieces.items())
    return (f"algo={algo} penetration={flag('--penetration', '0.5')} reward={flag('--reward', 'dr')} "
            f"env_steps_per_s={steps / wall:.0f} {shares} learner_busy_share={learn['cpu'] / wall:.2f}")


if __name__ == "__main__":
    main()
