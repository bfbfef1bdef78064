"""Hand a trained policy to the SB3 world: a stock SB3 ``.zip`` that ``MaskablePPO.load`` or
``DQN.load`` opens (rl-zoo's ``enjoy``, the Hugging Face hub).

    python -m sb3_diffrew.export RUN [--model best|final] --format sb3 --out model.zip

- ``ippo`` runs become sb3-contrib ``MaskablePPO`` with SB3's own ``MaskableActorCriticPolicy``
  (the same networks; ours only computes them faster), acting exactly as ours on the same
  observations and masks;
- ``madqn`` runs become SB3 ``DQN`` on the observation without the mask our MADQN carries in
  it: the same Q-network, so the same greedy action wherever every action is legal (stock DQN
  has no masks; pass them yourself where some are not);
- ``mappo`` (its central critic reads the global state through our own policy class) and
  ``qmix`` (a mixer, not an SB3 policy) have no stock equivalent and are refused.

The ``.zip`` is SB3's format, written by SB3; this toolkit never loads a ``.zip``: a file of
that format from elsewhere would run its pickled code on loading.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import torch as th
from gymnasium import spaces

from .algos import RMSPROP, default_hyperparams
from .evaluation import CheckpointError, open_model
from .run import check_no_symlinks, load_config, named_model, validate_loaded

EXPORTABLE = ("ippo", "madqn")


def stock_model(run: Path, model_name: str = "best"):
    """(our model, the stock SB3 model with its weights) of ``run``'s ``best`` or ``final``."""
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import DQN

    cfg = load_config(run)
    validate_loaded(cfg, run)
    if cfg.algo not in EXPORTABLE:
        raise ValueError(f"{run} is a {cfg.algo} run: only {EXPORTABLE} have a stock SB3 equivalent "
                         "(MAPPO's central critic and QMIX's mixer are this toolkit's own)")
    path = named_model(run, model_name)
    if path is None:
        raise CheckpointError(f"{run} has no {model_name}.safetensors")
    hp = {**default_hyperparams(cfg.algo), **cfg.hyperparams}
    venv, ours = open_model(cfg, path)
    venv.close()
    kwargs = {"net_arch": list(hp["net_arch"]), **RMSPROP}
    if cfg.algo == "ippo":
        stock = MaskablePPO("MlpPolicy", _Spaces(ours.observation_space, ours.action_space),
                            gamma=hp["gamma"], policy_kwargs=kwargs, device="cpu")
        stock.policy.load_state_dict(ours.policy.state_dict())
    else:
        n_actions = int(ours.action_space.n)
        obs_dim = ours.observation_space.shape[0] - n_actions  # without the mask MADQN carries
        obs_space = spaces.Box(-float("inf"), float("inf"), (obs_dim,), dtype=ours.observation_space.dtype)
        stock = DQN("MlpPolicy", _Spaces(obs_space, ours.action_space), gamma=hp["gamma"],
                    policy_kwargs=kwargs, device="cpu")
        for name in ("q_net", "q_net_target"):
            source = getattr(ours.policy, name).q_net  # the MLP on the observation part
            getattr(stock.policy, name).q_net.load_state_dict(source.state_dict())
    stock.num_timesteps = ours.num_timesteps
    return ours, stock


class _Spaces(gym.Env):
    """Just the spaces SB3 needs to build a model: never reset or stepped."""

    def __init__(self, observation_space, action_space) -> None:
        self.observation_space, self.action_space = observation_space, action_space


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sb3_diffrew.export", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a run folder")
    p.add_argument("--model", choices=("best", "final"), default="best")
    p.add_argument("--format", choices=("sb3",), default="sb3", help="the output format: SB3's .zip")
    p.add_argument("--out", type=Path, required=True, help="the .zip to write")
    args = p.parse_args(argv)
    if args.out.suffix != ".zip":
        p.error(f"--out {args.out}: the file name must end in .zip")
    if not args.out.resolve().parent.is_dir():
        p.error(f"--out {args.out}: folder {args.out.parent} does not exist")
    th.set_num_threads(1)
    try:
        check_no_symlinks(args.run)
        _, stock = stock_model(args.run, args.model)
    except (ValueError, FileNotFoundError) as err:
        p.error(str(err))
    stock.save(args.out)
    print(f"wrote {args.out} ({type(stock).__name__}); load it with {type(stock).__name__}.load")
    return 0


if __name__ == "__main__":
    sys.exit(main())
