"""The team horizon: a CAV that leaves keeps the team's later rewards in its return, through a
bootstrap of its exit from a teammate's value, on the real simulation."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from envs.highway.config import HighwayConfig
from sb3_diffrew.algos import build_model, default_hyperparams, make_algo_env, per_decision
from sb3_diffrew.vec.seats import SeatedEnv

# Entering at full speed, vehicles that keep speed and lane leave within a few hundred steps.
FAST_EXITS = HighwayConfig(penetration=1.0, warmup_steps=100, depart_speed=None)


def exits(env: SeatedEnv, steps: int):
    """Drive ``keep`` for ``steps`` decisions; yields each step whose output holds an exit."""
    env.reset(seed=0)
    for _ in range(steps):
        out = env.step(np.full(env.n_seats, 4))
        if out.exits:
            yield out


def test_under_the_team_horizon_an_exit_ends_on_a_teammates_next_observation():
    env = SeatedEnv(FAST_EXITS, "dr", n_seats=8, horizon="team")
    seen = 0
    try:
        for out in exits(env, 300):
            for seat in out.exits:
                assert out.truncated[seat] and not out.terminated[seat]  # bootstrapped, not ended
                mate = out.bootstrap_seat[seat]
                assert mate != seat and mate in env._seat_of.values()  # a CAV seated for the next decision
                assert np.array_equal(out.terminal_obs[seat], out.obs[mate])
                seen += 1
    finally:
        env.close()
    assert seen > 5


def test_under_the_vehicle_horizon_an_exit_is_terminal():
    env = SeatedEnv(FAST_EXITS, "dr", n_seats=8, horizon="vehicle")
    seen = 0
    try:
        for out in exits(env, 300):
            for seat in out.exits:
                assert out.terminated[seat] and not out.truncated[seat]
                assert not out.bootstrap_seat
                seen += 1
    finally:
        env.close()
    assert seen > 5


@pytest.mark.parametrize("algo", ["mappo", "madqn"])
def test_what_the_learner_appends_to_a_bootstrapped_exit_is_the_teammates(algo):
    """MAPPO's critic input (observation + global state) and MADQN's (observation + mask) of
    a bootstrapped exit are exactly the teammate's next input, so V or max Q of the exit is the
    teammate's value of the team's return."""
    hp = {**default_hyperparams(algo), "normalize_reward": False}
    venv = make_algo_env(algo, hp, FAST_EXITS, "dr", None, n_envs=2, n_seats=8, horizon="team")
    venv.seed(0)
    venv.reset()
    seen = 0
    try:
        for _ in range(300):
            obs, _, dones, infos = venv.step(np.full(venv.num_envs, 4))
            for i in np.flatnonzero(dones):
                if "exit" in infos[i] and "bootstrap_row" in infos[i]:
                    assert infos[i]["TimeLimit.truncated"]
                    assert np.array_equal(infos[i]["terminal_observation"], obs[infos[i]["bootstrap_row"]])
                    seen += 1
    finally:
        venv.close()
    assert seen > 5


def test_a_leaving_cavs_stored_reward_adds_the_discounted_value_of_the_teams_return():
    """MAPPO's rollout: the exit row's reward is the team reward plus gamma V(teammate's next
    input); under the vehicle horizon it is the team reward alone."""
    stored = {}
    for horizon in ("team", "vehicle"):
        hp = per_decision({**default_hyperparams("mappo"), "normalize_reward": False}, 1)
        venv = make_algo_env("mappo", hp, FAST_EXITS, "dr", None, n_envs=1, n_seats=8, horizon=horizon)
        model = build_model("mappo", venv, hp, FAST_EXITS.episode_steps, 8, 0, "cpu")
        model._setup_learn(1)  # its info buffers
        captured = []

        class Probe:  # the arguments _store_step hands the rollout buffer
            def __init__(self, into: list) -> None:
                self.into = into

            def add(self, obs, actions, rewards, *rest, **kw):
                self.into.append(np.array(rewards))

        class Go:
            def update_locals(self, _):
                pass

            def on_step(self):
                return True

        venv.seed(0)
        obs = venv.reset()
        try:
            for _ in range(300):
                new_obs, rewards, dones, infos = venv.step(np.full(venv.num_envs, 4))
                exit_rows = [i for i in np.flatnonzero(dones) if "exit" in infos[i]
                             and ("bootstrap_row" in infos[i]) == (horizon == "team")]
                model._store_step(Go(), Probe(captured), obs, np.zeros(8, bool), np.full(8, 4), th.zeros(8),
                                  th.zeros(8), np.ones((8, 9), bool), new_obs, rewards.copy(), dones, infos)
                if exit_rows:
                    i = exit_rows[0]
                    mate = new_obs[infos[i].get("bootstrap_row", i)][None]
                    with th.no_grad():
                        value = model.policy.predict_values(th.as_tensor(mate))
                    stored[horizon] = (captured[-1][i], rewards[i], float(value))
                    break
                obs = new_obs
        finally:
            venv.close()
    got, reward, value = stored["team"]
    assert got == pytest.approx(reward + hp["gamma"] * value, rel=1e-5)
    got, reward, _ = stored["vehicle"]
    assert got == reward
