"""Hand a trained policy to the SB3 world: a stock SB3 ``.zip`` that ``MaskablePPO.load`` or
``DQN.load`` opens (rl-zoo's ``enjoy``, the Hugging Face hub).

    python -m sb3_diffrew.export RUN [--model best|final] --format sb3 --out model.zip

- ``ippo`` runs become sb3-contrib ``MaskablePPO`` with SB3's own ``MaskableActorCriticPolicy``
  (the same networks; ours only computes them faster), acting exactly as ours on the same
  observations and masks;
- ``mappo`` runs become the same ``MaskablePPO`` on the CAV's own observation (without the
  global state our vector layer appends): its actor, acting exactly as ours; its critic is
  dropped (it read the global state, which a stock policy's input does not hold), so the
  exported value head is zero, not a trained critic: fine-tuning it starts the critic anew;
- ``madqn`` runs become SB3 ``DQN`` on the observation without the mask our MADQN carries in
  it: the same Q-network, so the same greedy action wherever every action is legal (stock DQN
  has no masks; pass them yourself where some are not);
- ``qmix`` and ``vdn`` (a recurrent agent network and a mixer, not an SB3 policy) have no stock
  equivalent: ``--format qmix-agent --out agent.safetensors`` writes its agent network (the
  mixer only learning needs) as safetensors with its sizes in the metadata, and
  ``examples/qmix_agent.py`` acts with it on NumPy and safetensors alone (tested to take our
  greedy actions).

The ``.zip`` holds the run's own hyperparameters (gamma per decision, the rollout and update
intervals of its schedule); beside it go the run's ``config.yaml`` (``<name>.config.yaml``:
the env settings the policy expects) and a model card (``<name>.md``, Hugging Face style: the
training command, setting, seed, evaluation table and limits).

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

from .algos import RMSPROP, default_hyperparams, entry, per_decision, resolved_schedule
from .evaluation import CheckpointError, open_model
from .run import check_no_symlinks, load_config, named_model, validate_loaded

# the stock SB3 models a registry entry's ``stock_export`` may name
STOCK = ("maskable_ppo", "maskable_ppo_actor", "dqn")


def stock_model(run: Path, model_name: str = "best"):
    """(our model, the stock SB3 model with its weights) of ``run``'s ``best`` or ``final``."""
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import DQN

    cfg = load_config(run)
    validate_loaded(cfg, run)
    stock_kind = entry(cfg.algo).stock_export
    if stock_kind is None:
        raise ValueError(f"{run} is a {cfg.algo} run: only {exportable()} have a stock SB3 equivalent "
                         f"({cfg.algo}'s networks are this toolkit's own"
                         + ("; --format qmix-agent exports its agent network)" if entry(cfg.algo).agent_export
                            else ")"))
    path = named_model(run, model_name)
    if path is None:
        raise CheckpointError(f"{run} has no {model_name}.safetensors")
    # what the algorithm ran with: gamma per decision (decision_interval), the run's schedule
    hp = per_decision({**default_hyperparams(cfg.algo), **cfg.hyperparams}, cfg.decision_interval)
    schedule = resolved_schedule(cfg.algo, hp, cfg.decisions_per_episode, cfg.n_envs, cfg.decision_interval)
    venv, ours = open_model(cfg, path)
    venv.close()
    kwargs = {"net_arch": list(hp["net_arch"]), **RMSPROP}
    if stock_kind in ("maskable_ppo", "maskable_ppo_actor"):
        obs_space = ours.observation_space
        if stock_kind == "maskable_ppo_actor":  # the actor's part: the CAV's own observation
            actor_dim = ours.policy.actor_dim
            obs_space = spaces.Box(-float("inf"), float("inf"), (actor_dim,), dtype=obs_space.dtype)
        stock = MaskablePPO("MlpPolicy", _Spaces(obs_space, ours.action_space),
                            gamma=hp["gamma"], learning_rate=hp["learning_rate"],
                            n_steps=schedule["rollout_steps_per_copy"], batch_size=hp["batch_size"],
                            n_epochs=hp["n_epochs"], gae_lambda=hp["gae_lambda"], clip_range=hp["clip_range"],
                            ent_coef=hp["ent_coef"], vf_coef=hp["vf_coef"], max_grad_norm=hp["max_grad_norm"],
                            policy_kwargs=kwargs, device="cpu")
        if stock_kind == "maskable_ppo":
            stock.policy.load_state_dict(ours.policy.state_dict())
        else:  # the actor's layers; the value head zeroed (the central critic is not exported)
            stock.policy.mlp_extractor.policy_net.load_state_dict(
                ours.policy.mlp_extractor.policy_net.state_dict())
            stock.policy.action_net.load_state_dict(ours.policy.action_net.state_dict())
            with th.no_grad():
                stock.policy.value_net.weight.zero_()
                stock.policy.value_net.bias.zero_()
    else:
        n_actions = int(ours.action_space.n)
        obs_dim = ours.observation_space.shape[0] - n_actions  # without the mask MADQN carries
        obs_space = spaces.Box(-float("inf"), float("inf"), (obs_dim,), dtype=ours.observation_space.dtype)
        stock = DQN("MlpPolicy", _Spaces(obs_space, ours.action_space), gamma=hp["gamma"],  # type: ignore[assignment]
                    learning_rate=hp["learning_rate"], buffer_size=hp["buffer_size"],
                    batch_size=hp["batch_size"], train_freq=schedule["train_freq_vector_steps"],
                    gradient_steps=hp["gradient_steps"], exploration_final_eps=hp["exploration_final_eps"],
                    max_grad_norm=hp["max_grad_norm"], policy_kwargs=kwargs, device="cpu")
        for name in ("q_net", "q_net_target"):
            source = getattr(ours.policy, name).q_net  # the MLP on the observation part
            getattr(stock.policy, name).q_net.load_state_dict(source.state_dict())
    stock.num_timesteps = ours.num_timesteps
    return ours, stock


def exportable(agent: bool = False) -> tuple[str, ...]:
    """The algorithms with a stock SB3 equivalent (``agent``: with an agent network to export)."""
    from .algos import algo_names

    return tuple(n for n in algo_names()
                 if (entry(n).agent_export if agent else entry(n).stock_export is not None))


class _Spaces(gym.Env):
    """Just the spaces SB3 needs to build a model: never reset or stepped."""

    def __init__(self, observation_space, action_space) -> None:
        self.observation_space, self.action_space = observation_space, action_space


def qmix_agent_tensors(run: Path, model_name: str = "best") -> tuple[dict, dict[str, str]]:
    """(the agent network's float32 arrays, their metadata) of a QMIX run's ``best`` or ``final``."""
    cfg = load_config(run)
    validate_loaded(cfg, run)
    if not entry(cfg.algo).agent_export:
        raise ValueError(f"{run} is a {cfg.algo} run: --format qmix-agent exports the recurrent agent "
                         f"network of {exportable(agent=True)} runs (use --format sb3)")
    path = named_model(run, model_name)
    if path is None:
        raise CheckpointError(f"{run} has no {model_name}.safetensors")
    venv, ours = open_model(cfg, path)
    venv.close()
    policy = ours.policy
    arrays = {k: v.detach().cpu().numpy().astype("float32") for k, v in policy.agent.state_dict().items()}
    meta = {"format": "sb3-diffrew qmix agent 1", "obs_dim": str(policy.obs_dim),
            "n_actions": str(policy.n_actions), "seats": str(policy.n_agents),
            "hidden_dim": str(policy.hidden_dim), "seat_id": "true" if policy.seat_id else "false",
            "run": run.name, "model": model_name}
    return arrays, meta


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sb3_diffrew.export", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a run folder")
    p.add_argument("--model", choices=("best", "final"), default="best")
    p.add_argument("--format", choices=("sb3", "qmix-agent"), default="sb3",
                   help="sb3: SB3's .zip; qmix-agent: a QMIX run's agent network as .safetensors")
    p.add_argument("--out", type=Path, required=True, help="the file to write")
    args = p.parse_args(argv)
    suffix = ".safetensors" if args.format == "qmix-agent" else ".zip"
    if args.out.suffix != suffix:
        p.error(f"--out {args.out}: the file name must end in {suffix} for --format {args.format}")
    if not args.out.resolve().parent.is_dir():
        p.error(f"--out {args.out}: folder {args.out.parent} does not exist")
    th.set_num_threads(1)
    if args.format == "qmix-agent":
        from safetensors.numpy import save_file

        try:
            check_no_symlinks(args.run)
            arrays, meta = qmix_agent_tensors(args.run, args.model)
        except (ValueError, FileNotFoundError) as err:
            p.error(str(err))
        save_file(arrays, str(args.out), metadata=meta)
        config, card = write_card(args.run, args.model, args.out, "QmixAgent")
        print(f"wrote {args.out} (QMIX's agent network; act with examples/qmix_agent.py), "
              f"{config} and {card}")
        return 0
    try:
        check_no_symlinks(args.run)
        _, stock = stock_model(args.run, args.model)
    except (ValueError, FileNotFoundError) as err:
        p.error(str(err))
    stock.save(args.out)
    config, card = write_card(args.run, args.model, args.out, type(stock).__name__)
    print(f"wrote {args.out} ({type(stock).__name__}; load it with {type(stock).__name__}.load), "
          f"{config} (the run's configuration) and {card} (its model card)")
    return 0


def write_card(run: Path, model_name: str, out: Path, stock_class: str) -> tuple[Path, Path]:
    """Beside the ``.zip``: the run's ``config.yaml`` (``<name>.config.yaml``) and a model card
    (``<name>.md``, Hugging Face style): what it is, how it was trained, the env settings it
    expects, its evaluation, its limits."""
    from .run import CONFIG_FILE, load_sidecar, own_eval_dir
    from .settings import setting_label

    cfg = load_config(run)
    config = out.with_name(f"{out.stem}.config.yaml")
    config.write_text((run / CONFIG_FILE).read_text())
    log = run / "command.txt"
    command = log.read_text().strip().splitlines()[0] if log.exists() else "-"
    episodes = load_sidecar(run / f"{model_name}.safetensors").get("episodes", "?")
    gamma = per_decision({**default_hyperparams(cfg.algo), **cfg.hyperparams}, cfg.decision_interval)["gamma"]
    table = own_eval_dir(run, cfg) / "metrics.md"
    evaluation = table.read_text() if table.exists() else \
        f"Not evaluated yet: `sb3-diffrew evaluate {run}`.\n"
    masks = ("Give `action_masks` (9 booleans per CAV: the env's `infos[agent]['action_mask']`) to "
             "`predict`: the policy was trained on masked actions." if stock_class == "MaskablePPO" else
             "Act with `examples/qmix_agent.py` (NumPy and safetensors only): `QmixAgent(path).act(obs, "
             "masks)` per decision for the VecEnv's seats, with the masks (an empty seat has one legal "
             "action); it keeps each seat's GRU memory." if stock_class == "QmixAgent" else
             "Stock DQN has no masks: where a lane change is illegal (off the road, or a vehicle within "
             "the gap), mask it yourself (take the arg-max over legal actions of `q_net`).")
    if entry(cfg.algo).stock_export == "maskable_ppo_actor":
        masks += (" The critic is not exported: MAPPO's centralised critic read the global state, "
                  "which this policy's input does not hold, so its value head is zero (an actor for "
                  "acting; fine-tuning trains a critic from scratch).")
    file_note = ("the `.safetensors` file holds arrays and sizes only (no code runs on loading)."
                 if stock_class == "QmixAgent" else
                 "the `.zip` is SB3's own format (pickled code runs on loading: load only files you trust).")
    card = out.with_name(f"{out.stem}.md")
    card.write_text(f"""---
library_name: {"sb3-diffrew" if stock_class == "QmixAgent" else "stable-baselines3"}
tags: [reinforcement-learning, multi-agent, sumo, cooperative-driving, {cfg.algo}, {cfg.reward}]
---

# {cfg.algo.upper()} + {cfg.reward.upper()} on the sb3-diffrew highway ({stock_class})

One policy shared by every CAV (connected automated vehicle) of the sb3-diffrew highway
(4 lanes, 250 m, three exits, SUMO), trained with the {cfg.reward.upper()} team reward at
{100 * cfg.scenario.penetration:g} % CAV penetration; model `{model_name}` (episode {episodes}).

- Setting: `{setting_label(cfg)}`; seed {cfg.seed}; {cfg.episodes} episodes; a decision every
  {cfg.decision_interval * cfg.scenario.step_length:g} s (gamma per decision {gamma:.6g}).
- Trained with: `{command}`
- The env settings it expects are `{config.name}` (its `env` section: speed mode, decision
  interval, guards); build the env with them, e.g. `highway_v0.parallel_env(**cfg["env"])`.
- Observation: 50 floats per CAV (10 own features, 8 neighbours x 5), documented in
  `envs/highway/observation.py`; action: `Discrete(9)`, 3 x lateral (right, hold, left) + longitudinal.
- {masks}

## Evaluation (greedy, the run's own setting)

{evaluation}
## Limits

Trained on one road, one density and the penetration above; see the toolkit's docs/learning.md
for how such policies drive elsewhere. Exported by `python -m sb3_diffrew.export`; {file_note}
""")
    return config, card


if __name__ == "__main__":
    sys.exit(main())
