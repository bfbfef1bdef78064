"""The command line as a package: ``--config`` and ``--print-config``, the ``sb3-diffrew``
dispatcher, and a non-editable ``pip install .`` whose installed commands train, sweep and
report from outside the clone."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
import yaml

from sb3_diffrew import cli
from sb3_diffrew.cli import train

ROOT = Path(__file__).resolve().parents[1]


def _printed_config(capsys, argv: list[str]) -> dict:
    capsys.readouterr()
    assert train.main([*argv, "--print-config"]) == 0
    return yaml.safe_load(capsys.readouterr().out)


def test_print_config_prints_the_resolved_config_and_writes_nothing(tmp_path, capsys):
    cfg = _printed_config(capsys, ["--algo", "ippo", "--set", "ent_coef_decay_episodes=30",
                                   "--run-dir", str(tmp_path / "runs")])
    assert cfg["algo"] == "ippo" and cfg["hyperparams"]["ent_coef_decay_episodes"] == 30
    assert cfg["schedule"]["entropy"] == "0.01 -> 0 over 30 episodes"
    assert cfg["env"]["penetration"] == 0.5 and cfg["vec_env"] == "seats"
    assert not (tmp_path / "runs").exists()


def test_config_file_is_the_base_that_flags_and_set_override(tmp_path, capsys):
    first = _printed_config(capsys, ["--algo", "madqn", "--penetration", "0.75",
                                     "--set", "learning_rate=1e-4", "--set", "reward.dr_sigma=40"])
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(first))
    again = _printed_config(capsys, ["--config", str(path)])
    assert again == first  # a config.yaml read back resolves to itself
    changed = _printed_config(capsys, ["--config", str(path), "--seed", "3", "--set", "gamma=0.9",
                                       "--penetration", "0.25"])
    assert changed["algo"] == "madqn" and changed["seed"] == 3
    assert changed["hyperparams"]["gamma"] == 0.9 and changed["hyperparams"]["learning_rate"] == 1e-4
    assert changed["env"]["penetration"] == 0.25 and changed["reward_config"]["dr_sigma"] == 40


def test_the_main_jobs_recipe_resolves_to_the_flags_it_stands_for(capsys):
    # configs/driver.yaml is the README's main job; docs/learning.md measured these flags.
    recipe = _printed_config(capsys, ["--config", str(ROOT / "configs" / "driver.yaml")])
    flags = _printed_config(capsys, [
        "--algo", "ippo", "--episodes", "5000", "--decision-interval", "5",
        "--set", "env.cav_speed_mode=25", "--set", "env.lane_change_entry_guard=6.0",
        "--set", "env.lane_change_yield=true",
        "--set", "ent_coef=0.05", "--set", "ent_coef_decay_episodes=5000"])
    assert recipe == flags
    assert recipe["schedule"]["entropy"] == "0.05 -> 0 over 5000 episodes"


def test_the_bundled_driver_config_is_the_clones_and_resolves_by_name(capsys, tmp_path, monkeypatch):
    """``--config driver`` (an installed package, any folder) reads the packaged copy of the
    README's ``configs/driver.yaml``: the same bytes, the same resolved run."""
    from sb3_diffrew.configs import bundled_config

    assert bundled_config("driver").read_bytes() == (ROOT / "configs" / "driver.yaml").read_bytes()
    by_path = _printed_config(capsys, ["--config", str(ROOT / "configs" / "driver.yaml")])
    monkeypatch.chdir(tmp_path)  # no configs/ folder here
    assert _printed_config(capsys, ["--config", "driver"]) == by_path


@pytest.mark.parametrize("text, message", [
    ("algo: ippo\nwarp: 9\n", "unknown keys ['warp']"),
    ("seed: three\n", "seed='three' must be int"),
    ("algo: sac\n", "not one of"),
    ("env: 5\n", "env must be a mapping"),
    ("env:\n  penetration: 2.0\n", "penetration"),
    ("- a list\n", "not a mapping"),
])
def test_a_bad_config_file_exits_2_naming_what_is_wrong(tmp_path, capsys, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(SystemExit) as err:
        train.main(["--config", str(path), "--run-dir", str(tmp_path / "runs")])
    assert err.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_dispatcher_runs_a_subcommand_and_refuses_an_unknown_one(capsys):
    assert cli.main(["train", "--algo", "qmix", "--print-config"]) == 0
    assert "algo: qmix" in capsys.readouterr().out
    assert cli.main(["fly"]) == 2
    assert "unknown command 'fly'" in capsys.readouterr().err
    assert cli.main([]) == 2


@pytest.mark.slow  # ~45 s: a venv, an install, a Ray sweep
def test_non_editable_install_gives_commands_that_train_sweep_and_report(tmp_path):
    """``pip install .`` (not -e) into a fresh venv; the commands run from a folder outside the
    clone, so nothing can come from the clone's files. The venv reuses this environment's
    installed dependencies (a path entry, no network); the package itself is copied in."""
    venv = tmp_path / "venv"
    # without pip: this environment's pip and setuptools (through the path entry) build it
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    bin_dir = venv / "bin"
    ask = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    site = Path(subprocess.run([bin_dir / "python", "-c", ask], check=True, capture_output=True,
                               text=True).stdout.strip())
    (site / "_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    source = tmp_path / "source"  # a copy: the build writes build/ and egg-info beside the sources
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "runs", "sweeps", "build", "*.egg-info", "__pycache__", ".*_cache"))
    subprocess.run([bin_dir / "python", "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q",
                    str(source)], check=True, env=env, cwd=tmp_path)
    shutil.rmtree(source)
    work = tmp_path / "elsewhere"
    work.mkdir()

    def run(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run([str(bin_dir / argv[0]), *argv[1:]], cwd=work, env=env, timeout=timeout,
                              capture_output=True, text=True)

    where = run("python", "-c", "import sb3_diffrew, envs; print(sb3_diffrew.__file__, envs.__file__)")
    assert where.returncode == 0 and str(ROOT) not in where.stdout and str(venv) in where.stdout
    # PEP 561: type checkers read the installed package's hints
    assert (Path(where.stdout.split()[0]).parent / "py.typed").is_file()
    done = run("sb3-diffrew-sweep", "--name", "tiny", "--algos", "ippo", "--rewards", "dr",
               "--penetrations", "0.5", "--seeds", "0", "--episodes", "1", "--eval-trials", "1",
               "--eval-episodes", "1", "--n-envs", "1", "--set", "env.warmup_steps=20",
               "--set", "episodes_per_update=1", "--set", "batch_size=64", "--no-progress")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = run("sb3-diffrew", "report", "sweeps/tiny")
    assert report.returncode == 0, report.stdout[-3000:] + report.stderr[-3000:]
    assert list((work / "sweeps" / "tiny").rglob("*.md"))


def test_the_version_comes_from_the_package_and_python_m_sb3_diffrew_runs_the_command():
    import re
    import subprocess
    import sys
    from pathlib import Path

    import sb3_diffrew

    root = Path(__file__).resolve().parents[1]
    expected = re.search(r'^version = "([^"]+)"', (root / "pyproject.toml").read_text(), re.M)[1]
    assert sb3_diffrew.__version__ == expected
    out = subprocess.run([sys.executable, "-m", "sb3_diffrew", "--version"], capture_output=True, text=True,
                         cwd=root, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == f"sb3-diffrew {expected}"


def test_an_edited_config_file_reads_1e_4_as_the_number_it_is(tmp_path, capsys):
    """The README's print-edit-config workflow: YAML 1.1 reads 1e-4 as a string, a user means
    the learning rate."""
    import yaml

    from sb3_diffrew.cli import train

    path = tmp_path / "run.yaml"
    path.write_text("algo: ippo\nhyperparams:\n  learning_rate: 1e-4\n  ent_coef: 5e-3\n")
    assert train.main(["--config", str(path), "--print-config"]) == 0
    hp = yaml.safe_load(capsys.readouterr().out)["hyperparams"]
    assert hp["learning_rate"] == 1e-4 and hp["ent_coef"] == 5e-3


def test_an_installed_command_imports_a_reward_from_the_users_working_folder(tmp_path):
    """`sb3-diffrew train --reward mine:fn` in the folder holding mine.py, with no PYTHONPATH."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "mine.py").write_text("def fn(record, config):\n    return 1.0\n")
    command = shutil.which("sb3-diffrew") or str(Path(sys.executable).parent / "sb3-diffrew")
    out = subprocess.run([command, "train", "--algo", "ippo", "--reward", "mine:fn", "--print-config"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120,
                         env={k: v for k, v in __import__("os").environ.items() if k != "PYTHONPATH"})
    assert out.returncode == 0, out.stderr
    assert "reward: mine:fn" in out.stdout


def test_the_pretrained_driver_loads_and_drives_well_above_keep_with_todays_code(tmp_path, monkeypatch):
    """`evaluate.py --pretrained driver` right after installing: the packaged model still loads
    and drives (success above `keep` by 40 points on the same episodes), evaluated in a copy
    under runs/, never in the package."""
    import pandas as pd

    from sb3_diffrew.cli import evaluate
    from sb3_diffrew.pretrained import packaged

    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in packaged("driver").iterdir())
    assert evaluate.main(["--pretrained", "driver", "--trials", "1", "--episodes", "20", "--no-progress",
                          "--policy", "keep"]) == 0
    tables = list((tmp_path / "runs" / "pretrained_driver" / "eval").glob("*/metrics.csv"))
    rows = pd.read_csv(tables[0])
    best = rows[rows["model"] == "best"]["success_rate_mean"].iloc[0]
    keep = rows[rows["run"] == "reference:keep"]["success_rate_mean"].iloc[0]
    assert best > keep + 40
    assert sorted(p.name for p in packaged("driver").iterdir()) == before
