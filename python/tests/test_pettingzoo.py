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
    assert infos["muav"]["airis_episode"]["n_tau"] == steps


def test_space_dicts_are_the_space_methods():
    """skrl's PettingZoo wrapper (and others) read the dict attributes that PettingZoo's own
    environments have."""
    env = parallel_env()
    assert set(env.observation_spaces) == set(env.action_spaces) == set(env.possible_agents)
    for a in env.possible_agents:
        assert env.observation_spaces[a] is env.observation_space(a)
        assert env.action_spaces[a] is env.action_space(a)


def test_an_unknown_agent_is_refused_and_close_closes_the_simulator():
    # The bugs: an action for an agent that does not exist was silently dropped, and close()
    # kept the batch alive (a later step went on stepping it).
    import pytest

    env = parallel_env()
    env.reset(seed=0)
    obs0 = env.state()
    actions = {a: env.action_space(a).sample() for a in env.agents}
    with pytest.raises(KeyError, match=r"unknown agent 'ghost' \(expected muav, auav\)"):
        env.step({**actions, "ghost": 1})
    np.testing.assert_array_equal(env.state(), obs0)  # refused: nothing stepped
    env.close()
    with pytest.raises(RuntimeError, match=r"closed"):
        env.step(actions)
