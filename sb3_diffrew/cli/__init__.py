"""The command line: ``sb3-diffrew train|evaluate|sweep|report|export ...`` once installed.

Each subcommand is also its own installed command (``sb3-diffrew-train`` ...) and, in a clone,
a top-level script (``python train.py``); all take the same arguments (``--help``).
"""

from __future__ import annotations

import importlib
import os
import sys

COMMANDS = {
    "train": ("sb3_diffrew.cli.train", "train agents, then evaluate the run folder"),
    "evaluate": ("sb3_diffrew.cli.evaluate", "evaluate run folders and reference policies"),
    "sweep": ("sb3_diffrew.cli.sweep", "run a grid of train + evaluate cells on Ray Tune"),
    "report": ("sb3_diffrew.report.__main__", "the paper's tables and figures from a sweep"),
    "export": ("sb3_diffrew.export", "a run's model as a stock SB3 .zip"),
    "stress": ("sb3_diffrew.stress", "learned drivers under conditions they were not trained on"),
}


def _usage() -> str:
    lines = ["usage: sb3-diffrew COMMAND [ARGS] (COMMAND --help for its arguments), or --version", "",
             "commands:"]
    lines += [f"  {name:<9} {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        from sb3_diffrew import __version__

        print(f"sb3-diffrew {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"sb3-diffrew: unknown command {name!r}: allowed are {', '.join(COMMANDS)}\n\n{_usage()}",
              file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    sys.argv = [f"sb3-diffrew {name}", *rest]  # argparse's prog and usage lines
    # `--reward my_module:fn` from the folder the user works in, as `python train.py` finds it
    # (an installed command's sys.path starts at its script's folder); a path read from a run
    # or sweep folder is still refused there (rewards.check_reward_origin)
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    code = module.main(rest)
    return int(code or 0)


# One installed command per subcommand ([project.scripts] in pyproject.toml).
def run_train() -> int:
    return main(["train", *sys.argv[1:]])


def run_evaluate() -> int:
    return main(["evaluate", *sys.argv[1:]])


def run_sweep() -> int:
    return main(["sweep", *sys.argv[1:]])


def run_report() -> int:
    return main(["report", *sys.argv[1:]])


def run_export() -> int:
    return main(["export", *sys.argv[1:]])
