"""A greedy evaluation's speed on 1 and on 2 torch threads, beside other work on the machine.

    python benchmarks/eval_threads.py [--episodes 4] [--rounds 2] [--busy 2 0] [--out FILE]

Evaluates the packaged ``driver`` (``evaluation.evaluate_run``, 1 trial of ``--episodes``
episodes, a copy of it in a temporary folder) with ``num_threads`` 1 and 2 in turn, ``--rounds``
times each (medians), while N processes spin a core each, for each N of ``--busy`` (as
training runs, sweep cells or other evaluations do beside it; 0: an idle machine). One line
per N: ``busy=<N> one_thread_episodes_per_s=<n> two_threads_episodes_per_s=<n> ratio=<one/two>``;
``--out`` also writes them, after the command, for ``benchmarks/tables.py``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sb3_diffrew.evaluation import evaluate_run  # noqa: E402
from sb3_diffrew.pretrained import materialise  # noqa: E402


def spin(stop) -> None:
    while not stop.is_set():
        sum(range(10_000))


def episodes_per_s(run: Path, episodes: int, threads: int) -> float:
    start = time.perf_counter()
    evaluate_run(run, trials=1, episodes=episodes, seed=1000, show_progress=False, num_threads=threads)
    return episodes / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--busy", type=int, nargs="+", default=[2, 0],
                        help="processes spinning beside it, one measurement per value")
    parser.add_argument("--out", type=Path, default=None, help="also write the result lines here")
    args = parser.parse_args()
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        run = materialise("driver", Path(tmp))
        evaluate_run(run, trials=1, episodes=1, seed=1000, show_progress=False)  # imports, SUMO warm-up
        for n in args.busy:
            one, two = measure(run, args.episodes, args.rounds, n)
            lines.append(f"busy={n} one_thread_episodes_per_s={one:.2f} "
                         f"two_threads_episodes_per_s={two:.2f} ratio={one / two:.2f}")
            print(lines[-1], flush=True)
    if args.out is not None:
        args.out.write_text("# command: python benchmarks/eval_threads.py " + " ".join(sys.argv[1:])
                            + "\n" + "\n".join(lines) + "\n")


def measure(run: Path, episodes: int, rounds: int, n_busy: int) -> tuple[float, float]:
    """Median episodes/s on 1 and on 2 threads with ``n_busy`` spinning processes beside."""
    stop = mp.Event()
    busy = [mp.Process(target=spin, args=(stop,), daemon=True) for _ in range(n_busy)]
    for p in busy:
        p.start()
    rates: dict[int, list[float]] = {1: [], 2: []}
    try:
        for _ in range(rounds):
            for threads in (1, 2):
                rates[threads].append(episodes_per_s(run, episodes, threads))
    finally:
        stop.set()
        for p in busy:
            p.join()
    return statistics.median(rates[1]), statistics.median(rates[2])


if __name__ == "__main__":
    main()
