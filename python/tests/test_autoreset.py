"""The three autoreset modes of Gymnasium 1.x, each against `gymnasium.vector.SyncVectorEnv`
running the same environments one by one (its semantics are the definition): the same
observations, rewards, terminations and truncations step after step, through many episode
ends, from the same actions."""

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import airis

N = 6
# Different batteries make the envs' episodes end at different steps.
E_MMAX = [30000.0, 32000.0, 35000.0, 38000.0, 41000.0, 45000.0]


def actions(rng, n, t):
    """Random actions; TERM now and then so that episodes end early as well as late."""
    opt = rng.choice(3, n, p=[0.2, 0.75, 0.05]) if t % 7 else np.full(n, airis.COMM)
    return {
        "option": opt,
        "muav": rng.uniform(-1, 1, (n, 3)).astype(np.float32),
        "auav": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
    }


def assert_same(t, ours, ref):
    """One step's (obs, reward, terminated, truncated) of both, equal."""
    for name, x, y in zip(("obs", "reward", "terminated", "truncated"), ours[:4], ref[:4]):
        np.testing.assert_array_equal(x, np.asarray(y).astype(x.dtype), err_msg=f"{name} at step {t}")


def pair(mode, **kw):
    ours = airis.VecEnv(N, e_mmax=E_MMAX, autoreset_mode=mode, **kw)
    # The reference's sub-envs: `airis.Env`, one env on a batch of 1 with auto-reset off (its
    # episode ends with the end state's observation, and `reset` starts the next one).
    ref = SyncVectorEnv([lambda e=e: airis.Env(e_mmax=e, **kw) for e in E_MMAX], autoreset_mode=mode)
    return ours, ref


@pytest.mark.parametrize("features", ["paper", "scenario"])
@pytest.mark.parametrize("p1", [False, True], ids=["P2", "P1"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_autoreset_mode_matches_sync_vector_env(mode, p1, features):
    # The learners' features too: NEXT_STEP's first observation after an end is the backend's
    # (for an env that landed), which must be the one its features made at the end.
    kw = {"set": {"scenario.charging": False}} if p1 else {}
    kw["features"] = features
    ours, ref = pair(mode, **kw)
    assert ours.metadata["autoreset_mode"] == ref.metadata["autoreset_mode"] == mode
    o1, _ = ours.reset(seed=0)
    o2, _ = ref.reset(seed=0)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(1)
    ends = 0
    for t in range(3 * ours.max_episode_slots):
        a = actions(rng, N, t)
        o1, r1, t1, u1, i1 = got = ours.step(a)
        o2, r2, t2, u2, i2 = ref.step(a)
        assert_same(t, got, (o2, r2, t2, u2))
        if mode == AutoresetMode.SAME_STEP and t2.any():
            np.testing.assert_array_equal(i1["_final_obs"], i2["_final_obs"])
            for i in np.flatnonzero(t2):
                np.testing.assert_array_equal(i1["final_obs"][i], i2["final_obs"][i])
        ends += int(t1.sum())
    assert ends >= 3 * N, f"only {ends} episode ends: the test saw too few resets"


@pytest.mark.parametrize("p1", [False, True], ids=["P2", "P1"])
def test_disabled_mode_matches_sync_vector_env(p1):
    """DISABLED: the user resets the finished envs with `reset_mask`; in between, the
    others go on. Envs still running are sometimes reset too (any env may be reset)."""
    kw = {"set": {"scenario.charging": False}} if p1 else {}
    ours, ref = pair(AutoresetMode.DISABLED, **kw)
    o1, _ = ours.reset(seed=0)
    ref.reset(seed=0)
    rng = np.random.default_rng(2)
    ends = 0
    for t in range(3 * ours.max_episode_slots):
        a = actions(rng, N, t)
        o1, r1, t1, u1, _ = got = ours.step(a)
        assert_same(t, got, ref.step(a))
        mask = t1 | u1
        if t % 50 == 49:
            mask = mask.copy()
            mask[t % N] = True  # mid-episode
        if mask.any():
            ends += int(t1.sum())
            o1, _ = ours.reset(options={"reset_mask": mask.copy()})
            o2, _ = ref.reset(options={"reset_mask": mask.copy()})
            np.testing.assert_array_equal(o1, o2, err_msg=f"obs after reset_mask at step {t}")
    assert ends >= 3 * N


def test_disabled_mode_refuses_a_step_of_an_env_that_was_not_reset():
    env = airis.VecEnv(2, autoreset_mode="disabled")
    env.reset()
    a = {"option": np.full(2, airis.TERM), "muav": np.zeros((2, 3), np.float32),
         "auav": np.zeros((2, 2), np.float32)}
    for _ in range(env.max_episode_slots):
        _, _, term, _, _ = env.step(a)
        if term.any():
            break
    assert term.all()
    with pytest.raises(ValueError, match=r"env 0 ended its episode and autoreset_mode is DISABLED"):
        env.step(a)
    env.reset(options={"reset_mask": np.array([True, True])})
    env.step(a)


def test_next_step_reports_the_end_state_and_the_episode_metrics_together():
    """NEXT_STEP: the finishing step's obs is the end state (energy spent), its infos carry the
    metrics; the next step is the reset (reward 0, the start observation)."""
    env = airis.VecEnv(4)
    start = env.reset()[0].copy()
    a = {"option": np.full(4, airis.COMM), "muav": np.zeros((4, 3), np.float32),
         "auav": np.zeros((4, 2), np.float32)}
    for t in range(env.max_episode_slots):
        if t == 20:
            a["option"][:] = airis.TERM
        obs, rew, term, _, infos = env.step(a)
        if term.any():
            break
    assert term.all()
    assert (obs[:, 8] < 1).all(), "the end state has spent energy"
    assert (infos["_airis_episode"] == term).all()
    assert (infos["airis_episode"]["n_tau"] == t + 1).all()
    obs, rew, term, _, _ = env.step(a)
    np.testing.assert_array_equal(obs, start)
    assert not term.any() and (rew == 0).all()


@pytest.mark.parametrize("bad", ["sometimes", 3, None])
def test_unknown_autoreset_mode_is_refused_by_name(bad):
    with pytest.raises(ValueError, match=r"autoreset_mode = .*expected AutoresetMode.NEXT_STEP"):
        airis.VecEnv(2, autoreset_mode=bad)
