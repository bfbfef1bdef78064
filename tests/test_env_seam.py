"""The env seam (``envs.registry``): a run names its scenario, and the learning side reads the
scenario's sizes, keep action and global state from it, so a second scenario trains and
evaluates with no learner-side change (``examples/my_scenario.py``: the highway with a clock)."""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

from envs.registry import DEFAULT_ENV_ID, Scenario, check_env_id, scenario, scenario_of

ROOT = Path(__file__).resolve().parents[1]
CLOCK = "examples.my_scenario:highway-clock-v0"


def test_the_vector_layer_and_the_algorithms_import_no_road():
    """What a second scenario must not need to touch: the seat layer, the VecEnvs, the algorithms."""
    found = []
    for folder in ("vec", "algos"):
        for path in (ROOT / "sb3_diffrew" / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("envs.highway"):
                    found.append(f"{path.relative_to(ROOT)}: {node.module}")
    assert not found, found


def test_a_config_names_its_scenario_and_the_scenario_its_sizes():
    highway = scenario(DEFAULT_ENV_ID)
    config = highway.config("paper", penetration=0.25)
    assert scenario_of(config) is highway
    assert (highway.n_actions, highway.keep_action) == (9, 4)
    assert highway.obs_dim(config) == 50 and highway.state_dim(config, 8) == 8 * 11 + 4 + 1
    clock = scenario(CLOCK)  # imported by its module path
    assert scenario_of(clock.config("paper")) is clock and clock.obs_dim(config) == 51


def test_an_unknown_or_unregistering_scenario_is_refused_naming_what_is_allowed():
    with pytest.raises(ValueError, match="unknown: allowed are .*highway-v0"):
        check_env_id("highway-v9")
    with pytest.raises(ValueError, match="does not import"):
        check_env_id("no_such_module:x")
    with pytest.raises(ValueError, match="registered no scenario"):
        check_env_id("examples.my_scenario:other-v0")


def test_a_scenario_whose_config_lacks_what_the_vector_layer_reads_is_refused():
    @dataclass(frozen=True)
    class Bare:
        n_slots: int = 4

    with pytest.raises(TypeError, match="lacks"):
        Scenario(id="bare", config_type=Bare, make_env=None, parallel_env=None, profiles={"paper": {}},
                 n_actions=2, keep_action=0, repeat_action=int, obs_dim=len, state_dim=max)


def test_an_unknown_env_on_the_command_line_exits_2(tmp_path, capsys):
    from sb3_diffrew.cli import train

    with pytest.raises(SystemExit) as stop:
        train.main(["--env", "highway-v9", "--run-dir", str(tmp_path), "--no-progress"])
    assert stop.value.code == 2
    assert "env 'highway-v9' is unknown: allowed are" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # refused before any folder was made


def test_a_second_scenario_trains_and_evaluates_through_the_commands(tmp_path):
    """MAPPO (its critic reads the global state) on two env copies of the clock scenario."""
    from safetensors.torch import load_file

    from sb3_diffrew.cli import evaluate, train

    argv = ["--env", CLOCK, "--algo", "mappo", "--episodes", "2", "--n-envs", "2", "--run-dir",
            str(tmp_path), "--run-name", "clock", "--eval-every", "0", "--no-progress",
            "--set", "env.warmup_steps=50"]
    assert train.main(argv) == 0
    run = tmp_path / "clock"
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["env_id"] == CLOCK
    weights = load_file(str(run / "final.safetensors"))
    first = next(v for k, v in weights.items() if k.startswith("policy.mlp_extractor.policy_net.0.weight"))
    assert first.shape[1] == 51  # the clock's observation, one wider than the highway's
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 0
    assert list((run / "eval").rglob("*.csv"))


def test_the_clock_scenario_observes_the_episode_clock_in_its_last_column():
    from sb3_diffrew.vec.seats import SeatedEnv

    clock = scenario(CLOCK)
    seated = SeatedEnv(clock.config("paper", warmup_steps=50, penetration=1.0), n_seats=4, with_state=True)
    try:
        seated.reset(seed=3)
        for _ in range(10):
            out = seated.step(np.full(4, clock.keep_action))
        occupied = out.obs.any(axis=1)
        assert occupied.any()
        assert np.allclose(out.obs[occupied, -1], 10 / 180)
        assert out.state.shape == (clock.state_dim(seated.base.config, 4),)
    finally:
        seated.close()
