"""Shared fixtures: real SUMO through libsumo, one simulation per test at a time."""

from __future__ import annotations

import pytest
import torch

from envs import highway_v0

# One intra-op thread: torch's default (one per core) fights the env worker processes on
# small machines (a QMIX test took 246 s with default threads, 12 s with one).
torch.set_num_threads(1)


@pytest.fixture
def make_env():
    """Factory for highway envs that are closed after the test (libsumo: one per process)."""
    made = []

    def factory(**kwargs):
        env = highway_v0.parallel_env(**kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


@pytest.fixture
def empty_road(make_env):
    """An env with no inflow and no warm-up, for hand-placed vehicles."""
    env = make_env(flow_per_lane=0.0, warmup_steps=0)
    env.reset(seed=0)
    return env
