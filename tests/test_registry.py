"""The algorithm registry: an algorithm is one module that registers its entry, and no other
module names it; VDN, added that way, trains and evaluates through train.py."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from sb3_diffrew.algos import DEFAULT_ALGO, algo_names, default_hyperparams, entry, paper_names
from sb3_diffrew.algos.registry import MODULES

ROOT = Path(__file__).resolve().parents[1]
# Where a name may stand as a string outside sb3_diffrew/algos/, and why.
ALLOWED = {
    ("sb3_diffrew/run.py", "upgrade_legacy"): "config.yaml files written before: their names as written",
    ("sb3_diffrew/run.py", "_upgrade_schedule"): "the same",
    ("sb3_diffrew/run.py", "RunConfig"): "the default algorithm (tested equal to DEFAULT_ALGO below)",
    ("sb3_diffrew/report/claims.py", "madqn_least_stable"): "the paper's claim names MADQN",
}


def _names_in(path: Path, names: set[str]) -> list[tuple[str, int, str]]:
    """(enclosing top-level function or class, line, name) of every string constant that is
    an algorithm's name."""
    found = []
    for top in ast.parse(path.read_text()).body:
        where = getattr(top, "name", "<module>")
        for node in ast.walk(top):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
                found.append((where, node.lineno, node.value))
    return found


def test_no_algorithm_name_outside_its_module_and_the_registry():
    names = set(algo_names())
    stray = []
    for path in [*(ROOT / "sb3_diffrew").rglob("*.py"), *(ROOT / "envs").rglob("*.py")]:
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("sb3_diffrew/algos/"):
            continue
        stray += [f"{rel}:{line} ({where}) names {name!r}" for where, line, name in _names_in(path, names)
                  if (rel, where) not in ALLOWED]
    assert not stray, "ask the registry (sb3_diffrew.algos.entry) instead:\n" + "\n".join(stray)


def test_the_name_check_finds_a_name_where_one_is_planted(tmp_path):
    planted = tmp_path / "m.py"
    planted.write_text('def f(algo):\n    return algo == "qmix"\n')
    assert _names_in(planted, set(algo_names())) == [("f", 2, "qmix")]


def test_every_module_registers_and_every_name_has_a_whole_entry():
    from sb3_diffrew.run import RunConfig

    assert RunConfig().algo == DEFAULT_ALGO in algo_names()
    assert len(MODULES) == len(set(MODULES))
    assert paper_names() == ("qmix", "madqn", "mappo")  # Tables 3, 4, 5
    for name in algo_names():
        e = entry(name)
        assert e.name == name and e.defaults() == default_hyperparams(name)
        assert set(e.sources) == set(e.defaults()), f"{name}: every default says where it comes from"
        assert e.model_class().file_algo == e.family
        assert not (e.paper_table and e.beside_paper)
    with pytest.raises(ValueError, match="allowed are"):
        entry("ppo")


def test_vdn_is_qmix_with_the_sum_for_a_mixer_and_no_mixer_settings():
    from sb3_diffrew.algos import check_hyperparams

    assert {"mixer", "mixer_embed_dim", "hypernet_dim"} <= set(default_hyperparams("qmix"))
    assert not {"mixer", "mixer_embed_dim", "hypernet_dim"} & set(default_hyperparams("vdn"))
    with pytest.raises(ValueError, match="unknown vdn hyperparameters"):
        check_hyperparams("vdn", {"mixer_embed_dim": 8})
    assert entry("vdn").horizons == ("team",) and entry("vdn").paper_table is None


def test_vdn_trains_and_evaluates_through_train_py(tmp_path):
    from safetensors.torch import load_file

    from sb3_diffrew.cli import evaluate, train

    argv = ["--algo", "vdn", "--reward", "dr", "--episodes", "3", "--run-dir", str(tmp_path),
            "--run-name", "vdn", "--checkpoint-every", "1", "--eval-every", "2", "--penetration", "1.0",
            "--n-envs", "1", "--eval-episodes", "1", "--no-progress", "--set", "env.warmup_steps=50",
            "--set", "batch_size=2", "--set", "learning_starts_episodes=2", "--set", "buffer_size=8"]
    assert train.main(argv) == 0
    run = tmp_path / "vdn"
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["algo"] == "vdn" and cfg["horizon"] == "team"
    weights = load_file(str(run / "final.safetensors"))
    assert any(k.startswith("policy.agent.") for k in weights)
    assert not any("mixer" in k for k in weights)  # the sum has no weights
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress"]) == 0
