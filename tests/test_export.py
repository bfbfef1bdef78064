"""Export to SB3: the .zip opens in stock SB3 and acts as ours on the same observations."""

from __future__ import annotations

import numpy as np
import pytest
from test_training import run_train

from envs.highway.config import HighwayConfig
from sb3_diffrew import export
from sb3_diffrew.algos import default_hyperparams, make_algo_env


def observations(algo: str, steps: int = 60, n_seats: int = 8):
    """Real observations and masks of the highway, as the algorithm's VecEnv gives them."""
    venv = make_algo_env(algo, default_hyperparams(algo), HighwayConfig(penetration=1.0), "dr", None,
                         n_envs=1, n_seats=n_seats, env_in_learner=True, training=False)
    rng = np.random.default_rng(0)
    venv.seed(0)
    obs, out = venv.reset(), []
    try:
        for _ in range(steps):
            masks = venv.action_masks()
            out.append((obs.copy(), masks.copy()))
            obs, *_ = venv.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
    finally:
        venv.close()
    return out


def run_alone(script: str, folder, never=("sb3_diffrew", "envs")) -> None:
    """Run ``script`` in a fresh Python in ``folder``; it fails if it imported any of ``never``."""
    import subprocess
    import sys

    check = (f"\nimport sys\nmine = [k for k in sys.modules if k.split('.')[0] in {tuple(never)!r}]\n"
             "assert not mine, mine\n")
    done = subprocess.run([sys.executable, "-c", script + check], cwd=folder, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_an_exported_ippo_model_loads_in_maskable_ppo_and_acts_as_ours(tmp_path):
    from sb3_contrib import MaskablePPO

    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    assert export.main([str(run), "--model", "final", "--out", str(tmp_path / "m.zip")]) == 0
    stock = MaskablePPO.load(tmp_path / "m.zip", device="cpu")
    ours, _ = export.stock_model(run, "final")
    for obs, masks in observations("ippo"):
        a, _ = ours.predict(obs, deterministic=True, action_masks=masks)
        b, _ = stock.predict(obs, deterministic=True, action_masks=masks)
        assert np.array_equal(a, b)


def test_an_exported_mappo_actor_loads_in_maskable_ppo_and_acts_as_ours_on_the_own_observation(tmp_path):
    """MAPPO's actor reads the CAV's own observation: the stock model, given that part alone,
    takes our greedy actions; its value head is zero (the central critic is not exported)."""
    import torch as th
    from sb3_contrib import MaskablePPO

    run = run_train(tmp_path, "mappo", "dr", episodes=2)
    assert export.main([str(run), "--model", "final", "--out", str(tmp_path / "m.zip")]) == 0
    stock = MaskablePPO.load(tmp_path / "m.zip", device="cpu")
    ours, _ = export.stock_model(run, "final")
    actor_dim = ours.policy.actor_dim
    assert stock.observation_space.shape == (actor_dim,)
    seen = set()
    from sb3_diffrew.run import load_config

    for obs, masks in observations("mappo", n_seats=load_config(run).n_seats):
        a, _ = ours.predict(obs, deterministic=True, action_masks=masks)
        b, _ = stock.predict(obs[:, :actor_dim], deterministic=True, action_masks=masks)
        assert np.array_equal(a, b)
        seen |= set(a.tolist())
    assert len(seen) > 1  # the policy's choices, not one action everywhere
    with th.no_grad():
        values = stock.policy.predict_values(th.as_tensor(obs[:, :actor_dim]))
    assert th.count_nonzero(values) == 0
    assert "critic is not exported" in (tmp_path / "m.md").read_text()


def test_an_exported_madqn_model_loads_in_dqn_and_acts_as_ours_where_every_action_is_legal(tmp_path):
    from stable_baselines3 import DQN

    run = run_train(tmp_path, "madqn", "dr", episodes=2)
    assert export.main([str(run), "--model", "final", "--out", str(tmp_path / "q.zip")]) == 0
    stock = DQN.load(tmp_path / "q.zip", device="cpu")
    ours, _ = export.stock_model(run, "final")
    compared = 0
    for obs, masks in observations("madqn"):
        legal = masks.all(axis=1)
        a, _ = ours.predict(obs, deterministic=True)
        b, _ = stock.predict(obs[:, :-9], deterministic=True)  # stock DQN: no mask in the input
        assert np.array_equal(a[legal], b[legal])
        compared += int(legal.sum())
    assert compared > 0


def test_runs_without_a_stock_equivalent_are_refused(tmp_path, capsys):
    run = run_train(tmp_path, "qmix", "dr", episodes=2)
    with pytest.raises(SystemExit) as err:
        export.main([str(run), "--out", str(tmp_path / "x.zip")])
    assert err.value.code == 2 and "have a stock SB3 equivalent" in capsys.readouterr().err


def test_an_export_carries_the_runs_settings_a_config_and_a_model_card(tmp_path):
    """The .zip's hyperparameters are the run's (gamma per decision with --decision-interval),
    and beside it are the run's config.yaml and a model card naming its setting and command."""
    from sb3_contrib import MaskablePPO

    run = run_train(tmp_path, "ippo", "dr", episodes=2, extra=["--decision-interval", "5"])
    assert export.main([str(run), "--model", "final", "--out", str(tmp_path / "m.zip")]) == 0
    stock = MaskablePPO.load(tmp_path / "m.zip", device="cpu")
    assert stock.gamma == pytest.approx(0.98**5)
    assert (tmp_path / "m.config.yaml").read_text() == (run / "config.yaml").read_text()
    card = (tmp_path / "m.md").read_text()
    assert "library_name: stable-baselines3" in card and "decision_interval=5" in card
    assert "sb3_diffrew.cli.train" in card and "action_masks" in card


def test_an_export_loads_and_acts_in_a_process_that_never_imports_this_toolkit(tmp_path):
    """The .zip needs SB3 and sb3-contrib only: a fresh process outside the clone loads it,
    acts on saved observations, and never imports ``sb3_diffrew`` or ``envs``; its actions are
    ours."""

    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    assert export.main([str(run), "--model", "final", "--out", str(tmp_path / "m.zip")]) == 0
    pairs = observations("ippo", steps=20)
    obs = np.concatenate([o for o, _ in pairs])
    masks = np.concatenate([m for _, m in pairs])
    np.save(tmp_path / "obs.npy", obs)
    np.save(tmp_path / "masks.npy", masks)
    script = (
        "import sys, numpy as np\n"
        "from sb3_contrib import MaskablePPO\n"
        "m = MaskablePPO.load('m.zip', device='cpu')\n"
        "a, _ = m.predict(np.load('obs.npy'), deterministic=True, action_masks=np.load('masks.npy'))\n"
        "np.save('actions.npy', a)\n")
    run_alone(script, tmp_path)
    ours, _ = export.stock_model(run, "final")
    expected, _ = ours.predict(obs, deterministic=True, action_masks=masks)
    assert np.array_equal(np.load(tmp_path / "actions.npy"), expected)


@pytest.mark.parametrize("algo", ["qmix", "vdn"])
def test_a_qmix_agent_export_acts_as_ours_with_numpy_and_safetensors_alone(tmp_path, algo):
    """``--format qmix-agent``: the agent network (of QMIX, or of VDN, which shares it) as
    safetensors; ``examples/qmix_agent.py``, in a process that never imports the toolkit or
    torch, takes our greedy actions decision after decision (its GRU memory and last actions
    kept as ours are)."""
    from pathlib import Path

    from sb3_diffrew.evaluation import open_model
    from sb3_diffrew.run import load_config

    run = run_train(tmp_path, algo, "dr", episodes=3)
    out = tmp_path / "agent.safetensors"
    assert export.main([str(run), "--model", "final", "--format", "qmix-agent", "--out", str(out)]) == 0
    assert "examples/qmix_agent.py" in (tmp_path / "agent.md").read_text()
    venv, ours = open_model(load_config(run), run / "final.safetensors")
    venv.close()
    pairs = observations(algo, steps=60, n_seats=load_config(run).n_seats)
    state, expected = None, []
    for obs, masks in pairs:
        actions, state = ours.predict(obs, state=state, deterministic=True, action_masks=masks)
        expected.append(actions)
    np.save(tmp_path / "obs.npy", np.stack([o for o, _ in pairs]))
    np.save(tmp_path / "masks.npy", np.stack([m for _, m in pairs]))
    examples = Path(__file__).resolve().parents[1] / "examples"
    script = (
        f"import sys; sys.path.insert(0, {str(examples)!r})\n"
        "import numpy as np\n"
        "from qmix_agent import QmixAgent\n"
        "agent = QmixAgent('agent.safetensors')\n"
        "acts = [agent.act(o, m) for o, m in zip(np.load('obs.npy'), np.load('masks.npy'))]\n"
        "np.save('actions.npy', np.stack(acts))\n")
    run_alone(script, tmp_path, never=("sb3_diffrew", "envs", "torch"))
    theirs = np.load(tmp_path / "actions.npy")
    assert np.array_equal(theirs, np.stack(expected))
    assert len(np.unique(theirs)) > 1  # decisions, not one action everywhere
