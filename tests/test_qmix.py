"""QMIX: monotonic mixing, masking of empty slots and illegal actions, the two-step matrix
game, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from matrix_game import greedy_return, make_vec
from safetensors.torch import load_file

from sb3_diffrew.algos import default_hyperparams, load_model_file
from sb3_diffrew.algos.qmix import QMIX, QMixer, QMIXPolicy
from sb3_diffrew.persistence import UnsafeOrUnreadableModel, save_model

K, D, S, A = 4, 6, 10, 9


def test_mixer_is_monotonic_in_every_agent_q():
    th.manual_seed(0)
    mixer = QMixer(K, S)
    qs = th.randn(256, K, requires_grad=True)
    q_tot = mixer(qs, th.randn(256, S))
    (grad,) = th.autograd.grad(q_tot.sum(), qs)
    assert (grad >= 0).all()


def synthetic_batch(seed: int = 0, b: int = 3, t: int = 5) -> dict[str, th.Tensor]:
    g = th.Generator().manual_seed(seed)
    active = th.rand(b, t + 1, K, generator=g) > 0.4
    avail = th.ones(b, t + 1, K, A, dtype=th.bool)
    avail[..., 0] = False  # action 0 is never legal here
    avail[~active] = False
    avail[..., 4] |= ~active  # empty slots: keep/hold only
    actions = th.randint(1, A, (b, t, K), generator=g)
    actions[~active[:, :-1]] = 4
    return {"obs": th.randn(b, t + 1, K, D, generator=g), "state": th.randn(b, t + 1, S, generator=g),
            "avail": avail, "active": active, "actions": actions,
            "reward": th.randn(b, t, generator=g), "terminated": th.zeros(b, t),
            "filled": th.ones(b, t)}


def small_qmix(policy="QMIXPolicy", **kwargs) -> QMIX:
    dims = {"n_seats": K, "obs_dim": D, "n_actions": A, "state_dim": S, "episode_steps": 5}
    return QMIX(policy, None, dims=dims, seed=0, buffer_size=4, **kwargs)


def test_empty_slot_observations_change_neither_q_tot_nor_the_loss():
    model = small_qmix()
    batch = synthetic_batch()
    base = model.loss(batch).item()
    changed = dict(batch)
    obs = batch["obs"].clone()
    obs[~batch["active"]] = 1e3 * th.randn_like(obs[~batch["active"]])
    changed["obs"] = obs
    assert model.loss(changed).item() == pytest.approx(base, rel=1e-6)


def test_empty_slot_q_values_do_not_reach_the_mixer():
    mixer = QMixer(K, S)
    active = th.tensor([[True, False, True, False]])
    qs, state = th.randn(1, K), th.randn(1, S)
    other = qs.clone()
    other[~active] = 1e4
    assert th.allclose(mixer(qs * active, state), mixer(other * active, state))


@pytest.mark.parametrize("double_q", [True, False])
def test_target_max_never_picks_an_unavailable_action(double_q):
    model = small_qmix(double_q=double_q)
    batch = synthetic_batch(seed=1)
    base = model.loss(batch).item()
    with th.no_grad():  # make the illegal action 0 look best to both networks
        model.policy.agent.fc2.bias[0] += 1e4
        model.policy.target_agent.fc2.bias[0] += 1e4
    assert model.loss(batch).item() == pytest.approx(base, rel=1e-5)


def test_masked_actions_are_never_selected_greedy_or_exploring():
    model = small_qmix(epsilon_start=1.0, epsilon_anneal_episodes=10**9)
    rng = np.random.default_rng(0)
    for deterministic in (True, False):
        state = None
        for _ in range(200):
            masks = rng.random((K, A)) > 0.5
            masks[:, 4] = True
            actions, state = model.predict(rng.normal(size=(K, D)), state=state,
                                           deterministic=deterministic, action_masks=masks)
            assert masks[np.arange(K), actions].all()


def test_qmix_solves_the_two_step_matrix_game():
    venv = make_vec(copies=4)
    model = QMIX("QMIXPolicy", venv, seed=1, learning_rate=5e-3, gamma=0.99, batch_size=32, buffer_size=500,
                 learning_starts_episodes=32, target_update_episodes=20,
                 epsilon_anneal_episodes=800, epsilon_finish=0.05, hidden_dim=32,
                 mixer_embed_dim=16, hypernet_dim=32, optimizer="adam")
    model.learn(total_timesteps=2 * 2 * 1600)  # 2 steps x 2 agents x 1600 episodes
    assert greedy_return(model) == 8.0


def load_qmix(path, venv, **hp):
    return load_model_file("qmix", path, venv, {**default_hyperparams("qmix"), **hp},
                           venv.episode_steps, venv.n_seats, seed=0, device="cpu")


def test_save_load_predict_gives_the_same_actions(tmp_path):
    venv = make_vec(copies=1)
    model = QMIX("QMIXPolicy", venv, seed=0, buffer_size=4)
    path = tmp_path / "qmix.safetensors"
    save_model(model, path)
    weights = load_file(str(path))  # plain tensors, no pickled code
    assert "policy.agent.fc1.weight" in weights and "policy.mixer.hyper_w1.0.weight" in weights
    assert "policy.target_mixer.hyper_w1.0.weight" in weights
    loaded = load_qmix(path, venv, buffer_size=4)
    rng = np.random.default_rng(0)
    s1 = s2 = None
    for _ in range(20):
        obs = rng.normal(size=(venv.n_seats, 3))
        a1, s1 = model.predict(obs, state=s1)
        a2, s2 = loaded.predict(obs, state=s2)
        assert (a1 == a2).all()


def test_loading_a_file_of_another_shape_fails_clearly(tmp_path):
    venv = make_vec(copies=1)
    path = tmp_path / "q.safetensors"
    save_model(QMIX("QMIXPolicy", venv, seed=0, hidden_dim=32, buffer_size=4), path)
    other = tmp_path / "other.safetensors"
    other.write_bytes(b"not a checkpoint")
    with pytest.raises(UnsafeOrUnreadableModel, match="not a readable model file"):
        load_qmix(other, venv)
    with pytest.raises(UnsafeOrUnreadableModel, match="do not fit the network"):
        load_qmix(path, venv)  # hidden_dim 64, the file 32
    model = load_qmix(path, venv, hidden_dim=32, buffer_size=4)
    with pytest.raises(ValueError, match="n_seats"):
        model.set_env(small_env_with_seats(4))


def small_env_with_seats(n_seats: int):
    venv = make_vec(copies=2)
    venv.n_seats = n_seats  # four rows read as one team of four seats
    return venv


def test_td_lambda_one_gives_the_bootstrapped_monte_carlo_return():
    model = small_qmix(td_lambda=1.0, gamma=0.5)
    reward = th.tensor([[1.0, 2.0, 4.0]])
    next_tot = th.tensor([[10.0, 20.0, 8.0]])
    out = model._targets(reward, th.zeros(1, 3), th.ones(1, 3), next_tot)
    # G2 = 4 + 0.5*8 = 8; G1 = 2 + 0.5*8 = 6; G0 = 1 + 0.5*6 = 4
    assert out.tolist() == [[4.0, 6.0, 8.0]]
    one_step = small_qmix(td_lambda=0.0, gamma=0.5)._targets(reward, th.zeros(1, 3), th.ones(1, 3), next_tot)
    assert one_step.tolist() == [[6.0, 12.0, 8.0]]


@pytest.mark.parametrize("update_threads", [None, 2])
def test_same_seed_gives_the_same_learning_curve_on_cpu(update_threads):
    def losses(seed):
        venv = make_vec(copies=2)
        model = QMIX("QMIXPolicy", venv, seed=seed, batch_size=8, learning_starts_episodes=8,
                     buffer_size=50, hidden_dim=16, mixer_embed_dim=8, hypernet_dim=16,
                     update_threads=update_threads)
        model.learn(total_timesteps=2 * 2 * 60)
        return [p.detach().clone() for p in model.policy.learned_parameters()]

    a, b, c = losses(3), losses(3), losses(4)
    assert all(th.equal(x, y) for x, y in zip(a, b))
    assert not all(th.equal(x, y) for x, y in zip(a, c))


def test_learn_shows_sb3s_progress_bar_when_asked(capsys):
    model = QMIX("QMIXPolicy", make_vec(copies=1), seed=0, batch_size=2, learning_starts_episodes=2,
                 buffer_size=8, hidden_dim=8, mixer_embed_dim=4, hypernet_dim=8)
    model.learn(total_timesteps=2 * 2 * 6, progress_bar=True)
    assert model._episode_num == 6 and model._n_updates > 0
    assert "24/24" in capsys.readouterr().out


class AllSeatsPolicy(QMIXPolicy):
    """Runs the agent network on every seat, empty ones included (the reference path)."""

    def q_sequences(self, agent, batch, hiddens=None, occupied_only=False):
        return super().q_sequences(agent, batch, hiddens, occupied_only=False)


@pytest.mark.parametrize("local_q_l1", [0.0, 0.1])
def test_occupied_seats_only_give_the_same_loss_and_gradients(local_q_l1):
    occupied = small_qmix(local_q_l1=local_q_l1)
    every_seat = small_qmix(local_q_l1=local_q_l1, policy=AllSeatsPolicy)
    every_seat.policy.load_state_dict(occupied.policy.state_dict())
    batch = synthetic_batch(seed=2, b=4, t=7)
    results = []
    for model in (every_seat, occupied):
        loss = model.loss(batch)
        loss.backward()
        results.append((loss.item(), [p.grad for p in model.policy.learned_parameters()]))
    (full, g_full), (only, g_only) = results
    assert only == pytest.approx(full, rel=1e-5)
    assert all(th.allclose(a, b, atol=1e-6) for a, b in zip(g_full, g_only))


def test_batched_layers_around_the_gru_give_the_step_by_step_q_values():
    """q_sequences runs fc1 and the heads once over the batch; a plain loop of agent(x_t, h)
    (the agent's own forward, memory reset where the seat was empty) gives the same Q."""
    model = small_qmix(local_q_l1=0.1)
    policy, batch = model.policy, synthetic_batch(seed=4, b=3, t=6)
    obs, active, actions = batch["obs"], batch["active"], batch["actions"]
    b, t1, k, _ = obs.shape
    last_action = th.cat([th.full_like(actions[:, :1], -1), actions], dim=1)[:, :t1]
    last_active = th.cat([th.zeros_like(active[:, :1]), active[:, :-1]], dim=1)
    inputs = policy.agent_inputs(obs, last_action, last_active)
    hidden, reference = th.zeros(b * k, policy.hidden_dim), []
    with th.no_grad():
        for t in range(t1):
            q, hidden = policy.agent(inputs[:, t].reshape(b * k, -1),
                                     hidden * last_active[:, t].reshape(-1, 1).float())
            reference.append(q.view(b, k, -1))
        reference = th.stack(reference, dim=1)
        every_seat = policy.q_sequences(policy.agent, batch)
        occupied = policy.q_sequences(policy.agent, batch, occupied_only=True)
    assert th.allclose(every_seat, reference, atol=1e-6)
    live = active.bool()
    assert th.allclose(occupied[live], reference[live], atol=1e-6) and (occupied[~live] == 0).all()


@pytest.mark.parametrize("options", [{}, {"local_q_l1": 0.1, "seat_id": True}])
def test_numpy_decision_step_gives_the_agent_networks_q_values_and_memory(options):
    """q_step runs the agent in NumPy on the CPU; two decisions in a row (memory carried,
    reset where a seat was empty) match the torch agent's forward."""
    model = small_qmix(**options)
    policy, rng = model.policy, np.random.default_rng(5)
    copies = 3
    obs = rng.normal(size=(2, copies * K, D)).astype(np.float32)
    masks = rng.random((2, copies * K, A)) > 0.3
    masks[..., 0] = True
    masks[0, :2] = np.eye(A, dtype=bool)[0]  # two empty seats at the first decision
    hidden_t = th.zeros(copies * K, policy.hidden_dim)
    last_action, last_active = np.full((copies, K), -1), np.zeros((copies, K), bool)
    state = None
    for step in range(2):
        q, hidden, _, active = policy.q_step(obs[step], state, None, masks[step])
        with th.no_grad():
            inputs = policy.agent_inputs(th.as_tensor(obs[step]).reshape(copies, K, D),
                                         th.as_tensor(last_action), th.as_tensor(last_active))
            q_t, hidden_t = policy.agent(inputs.reshape(copies * K, -1),
                                         hidden_t * th.as_tensor(last_active.reshape(-1, 1)).float())
        q_t = q_t.numpy().reshape(copies, K, A)
        legal = masks[step].reshape(copies, K, A)
        assert np.allclose(q[legal], q_t[legal], atol=1e-5) and np.isneginf(q[~legal]).all()
        assert np.allclose(hidden, hidden_t.numpy(), atol=1e-5)
        actions = q.argmax(-1)
        state = policy.next_state(actions, hidden, active)
        last_action, last_active = state[1], state[2]


def test_updates_run_on_update_threads_and_set_the_count_back():
    """QMIX's updates may use a core the waiting env copies leave free; its rollouts keep the
    process's thread count (more threads there fight the env workers)."""
    assert th.get_num_threads() == 1  # tests/conftest.py
    venv = make_vec(copies=2)
    model = QMIX("QMIXPolicy", venv, seed=0, batch_size=4, learning_starts_episodes=4,
                 buffer_size=20, hidden_dim=8, mixer_embed_dim=4, hypernet_dim=8, update_threads=2)
    during_updates, during_steps = set(), set()
    step_optimizer, q_step = model.policy.optimizer.step, model.policy.q_step

    def record_update(*args, **kwargs):
        during_updates.add(th.get_num_threads())
        return step_optimizer(*args, **kwargs)

    def record_step(*args, **kwargs):
        during_steps.add(th.get_num_threads())
        return q_step(*args, **kwargs)

    model.policy.optimizer.step, model.policy.q_step = record_update, record_step
    model.learn(total_timesteps=2 * 2 * 20)
    assert model._n_updates > 0 and during_updates == {2} and during_steps == {1}
    assert th.get_num_threads() == 1
    with pytest.raises(ValueError, match="update_threads"):
        QMIX("QMIXPolicy", venv, update_threads=0)


def test_qmix_trains_with_its_rewards_scaled(tmp_path):
    """normalize_reward for QMIX (beyond the paper): the vector layer scales the rewards the
    recorder reads; the setting is recorded and the run finishes."""
    from test_training import run_train

    run = run_train(tmp_path, "qmix", "dr", episodes=3, extra=["--set", "normalize_reward=true"])
    assert "normalize_reward: true" in (run / "config.yaml").read_text()
    assert (run / "final.safetensors").exists()


def test_vdn_is_qmix_with_the_sum_of_the_agents_q_values_and_trains_through_train_py(tmp_path):
    """`--set mixer=vdn`: Q_tot is exactly the sum of the agents' Q-values (no state, no weights),
    and a VDN run trains, saves, and evaluates like a QMIX one."""
    import torch as th
    import yaml
    from test_training import run_train

    from sb3_diffrew.algos.qmix.policies import VDNMixer
    from sb3_diffrew.cli import evaluate

    qs = th.randn(4, 7, 8)
    assert th.equal(VDNMixer(8)(qs, th.randn(4, 7, 93)), qs.sum(-1))
    assert not list(VDNMixer(8).parameters())
    run = run_train(tmp_path, "qmix", "dr", episodes=3, extra=["--set", "mixer=vdn"])
    assert yaml.safe_load((run / "config.yaml").read_text())["hyperparams"]["mixer"] == "vdn"
    argv = [str(run), "--trials", "1", "--episodes", "1", "--no-progress", "--no-reference"]
    assert evaluate.main(argv) == 0
