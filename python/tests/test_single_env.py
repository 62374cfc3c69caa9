"""`airis.Env` (one env as a `gymnasium.Env`) and the Gymnasium id that `import airis`
registers: `gymnasium.make` gives an `Env`, `gymnasium.make_vec` a `VecEnv` (one Rust batch),
and Gymnasium's own checker passes. (Its episodes against `VecEnv`'s are checked through
SyncVectorEnv in test_autoreset.py.)"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import airis


def test_gymnasium_checker_passes():
    with warnings.catch_warnings():
        # The observation Box is unbounded (MODEL.md §4.3 bounds no feature set as a whole).
        warnings.filterwarnings("ignore", message=".*Box observation space (min|max)imum")
        check_env(gym.make(airis.ENV_ID).unwrapped, skip_render_check=True)


def test_make_gives_an_env_and_make_vec_one_batch_with_the_keywords_passed_on():
    env = gym.make(airis.ENV_ID, set={"scenario.e_mmax": 40000.0})
    assert isinstance(env.unwrapped, airis.Env)
    assert env.unwrapped.vec.e_mmax.tolist() == [40000.0]
    vec = gym.make_vec(airis.ENV_ID, num_envs=5, set={"scenario.e_mmax": 40000.0})
    assert isinstance(vec, airis.VecEnv) and vec.num_envs == 5
    assert vec.e_mmax.tolist() == [40000.0] * 5
    for mode in ("sync", "async"):  # Gymnasium's own vector envs over airis.Env
        envs = gym.make_vec(airis.ENV_ID, num_envs=3, vectorization_mode=mode)
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (3, airis.OBS_DIM)
        obs, *_ = envs.step(envs.action_space.sample())
        assert obs.shape == (3, airis.OBS_DIM)
        envs.close()
    # Bad keywords are refused by name, as VecEnv refuses them.
    with pytest.raises(ValueError, match=r"scenario.nope"):
        gym.make(airis.ENV_ID, set={"scenario.nope": 1})
    with pytest.raises(TypeError, match=r"num_envs: airis.Env is one environment"):
        airis.Env(num_envs=4)


def test_an_episode_is_the_vec_envs_and_ends_with_its_metrics():
    env, vec = airis.Env(), airis.VecEnv(1, autoreset_mode="disabled")
    o1, _ = env.reset(seed=3)
    o2, _ = vec.reset(seed=3)
    np.testing.assert_array_equal(o1, o2[0])
    start = o1.copy()
    rng = np.random.default_rng(0)
    for t in range(vec.max_episode_slots):
        a = {"option": int(rng.integers(0, 3)), "muav": rng.uniform(-1, 1, 3).astype(np.float32),
             "auav": rng.uniform(-1, 1, 2).astype(np.float32)}
        obs, r, term, trunc, info = env.step(a)
        o2, r2, t2, u2, i2 = vec.step({k: np.asarray(v)[None] for k, v in a.items()})
        np.testing.assert_array_equal(obs, o2[0])
        assert (r, term, trunc) == (float(r2[0]), bool(t2[0]), False)
        assert isinstance(r, float) and isinstance(term, bool)
        assert info["rate"] == float(i2["rate"][0])
        if term:
            break
    assert term, "the episode ended within max_episode_slots"
    m = info[airis.EPISODE_KEY]
    assert m == {f: i2[airis.EPISODE_KEY][f][0].item() for f in airis.EPISODE_FIELDS}
    assert m["n_tau"] == t + 1
    with pytest.raises(RuntimeError, match=r"call reset\(\)"):
        env.step(a)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, start)


def test_bad_actions_name_the_entry_and_change_nothing():
    env = airis.Env()
    obs, _ = env.reset()
    good = env.action_space.sample()
    for action, exc, msg in [
        (dict(good, muav=np.zeros(2)), ValueError, r"action\['muav'\]: shape \(2,\), expected \(3,\)"),
        (dict(good, option=[1, 1]), ValueError, r"action\['option'\]: shape \(2,\)"),
        ({"option": 1, "muav": good["muav"]}, KeyError, r"missing auav"),
        (dict(good, extra=0), KeyError, r"unknown key 'extra'"),
        ([1, 2, 3], TypeError, r"expected a dict"),
        (dict(good, option=7), ValueError, r"option\[0\] = 7"),
    ]:
        with pytest.raises(exc, match=msg):
            env.step(action)
    o2, *_ = env.step(good)  # still at the start: the refused actions stepped nothing
    ref = airis.Env()
    ref.reset()
    np.testing.assert_array_equal(o2, ref.step(good)[0])
    env.close()
    with pytest.raises(RuntimeError, match=r"closed"):
        env.reset()
