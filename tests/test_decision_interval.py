"""A decision every k simulation steps (``--decision-interval``, beyond the paper): the same
simulation as deciding every step with the lane change in the first step and the speed action
repeated, rewards summed over the k steps, the paper's metrics untouched."""

from __future__ import annotations

import numpy as np
import pytest

from envs.highway.config import HighwayConfig
from envs.highway.highway import HighwayEnv
from sb3_diffrew.cli import train
from sb3_diffrew.metrics import MetricsAccumulator
from sb3_diffrew.rewards import make_reward_env
from sb3_diffrew.vec.seats import SeatedEnv

K = 5


def _policy(obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Deterministic in each seat's observation, changing lanes now and then."""
    weights = np.cos(np.arange(obs.shape[1] * 9, dtype=np.float64)).reshape(obs.shape[1], 9)
    return np.where(masks, obs @ weights, -np.inf).argmax(axis=1)


def test_k_steps_per_decision_are_k_steps_of_the_lane_change_then_hold_lane():
    """The seat layer at k = 5 against the raw env stepped by hand: per decision, each seated
    CAV's action for one step, then its speed action with hold lane for four; every other CAV
    keeps speed and lane. Same observations, summed rewards and episode metrics."""
    cfg = HighwayConfig(penetration=1.0, episode_steps=60)
    coarse = SeatedEnv(cfg, "dr", n_seats=8, decision_interval=K)
    raw = make_reward_env(HighwayEnv(cfg), "dr")
    base = raw.unwrapped
    metrics = MetricsAccumulator(cfg.step_length, cfg.d_max)
    try:
        out = coarse.reset(seed=4)
        raw.reset(seed=4)
        lane_changes = summaries = 0
        for _ in range(2 * cfg.episode_steps // K):  # two episodes
            seats = dict(coarse._seat_of)  # slot -> seat at the decision
            for k, seat in seats.items():  # the same vehicles in the same rows
                assert np.array_equal(out.obs[seat], base._last_rows[k])
            actions = _policy(out.obs, out.masks)
            lane_changes += sum(int(actions[seat] // 3 != 1) for seat in seats.values())
            summed = dict.fromkeys(seats.values(), 0.0)
            for sub in range(K):
                step = {k: int(actions[seat]) if sub == 0 else 3 + int(actions[seat]) % 3
                        for k, seat in seats.items()}
                slot_step = base.step_slots(step)
                per_cav, _ = raw.rewards_of(base.step_record) if slot_step.acting else ([], {})
                metrics.add_step(base.step_record)
                for k, r in zip(slot_step.acting, per_cav):
                    if k in seats:
                        summed[seats[k]] += r
            out = coarse.step(actions)
            for seat, total in summed.items():
                assert out.rewards[seat] == pytest.approx(total, rel=1e-5)
            if out.summary is not None:
                summaries += 1
                metrics.end_episode()
                np.testing.assert_equal(out.summary["metrics"], metrics.summary())
                metrics = MetricsAccumulator(cfg.step_length, cfg.d_max)
                raw.reset()
        assert summaries == 2 and lane_changes > 0
    finally:
        coarse.close()
        raw.close()


def test_decision_interval_is_recorded_and_scales_the_schedule(tmp_path, capsys):
    capsys.readouterr()
    assert train.main(["--algo", "ippo", "--decision-interval", "5", "--print-config"]) == 0
    printed = capsys.readouterr().out
    assert "decision_interval: 5" in printed and "env_steps_per_update: 144" in printed
    # gamma is per simulation step: per 0.5 s decision 0.98^5, the paper's horizon in seconds
    assert f"gamma_per_decision: {0.98 ** 5}" in printed
    assert train.main(["--algo", "madqn", "--print-config"]) == 0
    assert "gamma_per_decision" not in capsys.readouterr().out  # the paper's decision every step
    with pytest.raises(SystemExit) as err:
        train.main(["--decision-interval", "7", "--run-dir", str(tmp_path)])
    assert err.value.code == 2 and "divides episode_steps" in capsys.readouterr().err


@pytest.mark.parametrize("algo", ["ippo", "madqn"])
def test_training_hands_the_algorithm_gamma_per_decision(tmp_path, monkeypatch, algo):
    """Deciding every K steps, the algorithm discounts by gamma^K per decision (0.98 per 0.1 s
    stays the horizon in seconds); the recorded config keeps the per-step gamma."""
    from sb3_diffrew import training

    built = []
    real_build = training.build_model

    def spy(*args, **kwargs):
        built.append(real_build(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(training, "build_model", spy)
    assert train.main(["--algo", algo, "--decision-interval", str(K), "--episodes", "1",
                       "--n-envs", "1", "--eval-every", "0", "--no-progress",
                       "--set", "env.warmup_steps=50", "--run-dir", str(tmp_path)]) == 0
    assert built and built[0].gamma == pytest.approx(0.98 ** K)
    (config,) = tmp_path.glob("*/config.yaml")
    assert "gamma: 0.98\n" in config.read_text()
