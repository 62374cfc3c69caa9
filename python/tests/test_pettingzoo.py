"""The PettingZoo parallel env passes PettingZoo's own API test and plays whole episodes."""

import numpy as np
from pettingzoo.test import parallel_api_test

from airis.pettingzoo import parallel_env


def test_parallel_api():
    parallel_api_test(parallel_env(), num_cycles=1000)


def test_parallel_api_p1():
    parallel_api_test(parallel_env(set={"scenario.charging": False}), num_cycles=1000)


def test_episode_ends_with_metrics_and_both_agents_leave():
    env = parallel_env()
    obs, infos = env.reset(seed=0)
    assert set(obs) == {"muav", "auav"} and np.array_equal(obs["muav"], obs["auav"])
    steps = 0
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        assert rewards["muav"] == rewards["auav"]
    assert all(terms.values()) and not any(truncs.values())
    assert infos["muav"]["episode"]["n_tau"] == steps
