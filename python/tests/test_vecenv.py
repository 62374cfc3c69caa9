"""airis.VecEnv: the Gymnasium vector API, determinism, agreement with the Rust CLI, the
zero-copy buffers, and bad input refused with the CLI's messages."""

import csv
import json
import os

import gymnasium as gym
import numpy as np
import pytest

import airis
from airis import CHARGE, COMM, TERM
from conftest import run_cli


def random_actions(rng, n, dtype=np.float32):
    return {
        "option": rng.integers(0, 3, n),
        "muav": rng.uniform(-1, 1, (n, 3)).astype(dtype),
        "auav": rng.uniform(-1, 1, (n, 2)).astype(dtype),
    }


# -- API conformance ------------------------------------------------------------------------
def test_spaces_and_step_contract():
    n = 8
    env = airis.VecEnv(n, seed=3)
    assert isinstance(env, gym.vector.VectorEnv)
    # Gymnasium's own default, which its wrappers expect (NormalizeObservation refuses others).
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert env.single_observation_space.shape == (12,)
    assert set(env.single_action_space.spaces) == {"option", "muav", "auav"}
    obs, info = env.reset(seed=3)
    assert obs.shape == (n, 12) and obs.dtype == np.float32 and isinstance(info, dict)
    assert env.observation_space.contains(obs)
    for _ in range(50):
        a = env.action_space.sample()
        assert env.action_space.contains(a)
        obs, rew, term, trunc, infos = env.step(a)
        assert obs.shape == (n, 12) and rew.shape == (n,) and rew.dtype == np.float32
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and not trunc.any()
        assert np.isfinite(obs).all()
        for k in ("airis_episode", "_airis_episode", "reward_option"):
            assert k in infos
        # `episode` is RecordEpisodeStatistics's; `final_obs` belongs to SAME_STEP only.
        assert "episode" not in infos and "final_obs" not in infos
        assert (infos["_airis_episode"] == term).all()


def test_episodes_end_and_report_metrics_and_reset_same_step():
    """Every env finishes within max_episode_slots, reports its metrics on the finishing step,
    and its obs that step is the start observation again (same-step auto-reset)."""
    n = 16
    env = airis.VecEnv(n, seed=0, autoreset_mode="same_step")
    obs0 = env.reset()[0].copy()
    rng = np.random.default_rng(0)
    finished = np.zeros(n, bool)
    for _ in range(env.max_episode_slots):
        obs, _, term, _, infos = env.step(random_actions(rng, n))
        if term.any():
            i = np.flatnonzero(term)
            np.testing.assert_array_equal(obs[i], obs0[i])
            assert (infos["airis_episode"]["n_tau"][i] >= 1).all()
            assert (infos["airis_episode"]["e_mmax"][i] == 35000).all()
            flew = i[infos["airis_episode"]["n_tau"][i] >= 2]
            assert (infos["final_obs"][flew, 8] < 1).all(), "the end state has spent energy"
            finished[i] = True
        if finished.all():
            break
    assert finished.all()


# -- determinism ----------------------------------------------------------------------------
def rollout(seed, steps=120, n=32, **kw):
    env = airis.VecEnv(n, seed=seed, **kw)
    env.reset(seed=seed)
    out = []
    for _ in range(steps):
        obs, rew, term, _, infos = env.step(env.action_space.sample())
        out.append((obs.copy(), rew.copy(), term.copy(), infos["airis_episode"]["throughput"].copy()))
    return out


def test_same_seed_same_trajectories_other_seed_differs():
    a, b, c = rollout(7), rollout(7), rollout(8)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    assert any(not np.array_equal(x[0], y[0]) for x, y in zip(a, c))


# -- Python and Rust give the same trajectory -------------------------------------------------
@pytest.mark.parametrize("p1", [False, True])
def test_replaying_the_cli_heuristic_rollout_gives_its_trajectory(airis_bin, tmp_path, p1):
    """`airis rollout` (the heuristic, env 0) writes every slot's option and applied actions;
    replayed through VecEnv in physical units they give the same rates, rewards and the
    same episode metrics, bit for bit. P1's safety rule turns a COMM slot into TERM from the
    action asked, which the trace does not keep: there the replay asks for the costliest slot
    (full speed away from the station, full power), which the rule refuses as it refused the
    heuristic's."""
    sets = ["--set", "scenario.charging=false"] if p1 else []
    r = run_cli(airis_bin, "rollout", "--out", tmp_path, *sets)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(open(tmp_path / "trajectory.csv")))
    summary = json.load(open(tmp_path / "summary.json"))
    env = airis.VecEnv(1, set={"scenario.charging": False} if p1 else None, physical_actions=True)
    obs, _ = env.reset()
    station = obs[0, :2].astype(np.float64) * 100
    v_max, p_tmax = env._batch.action_scale
    f32 = lambda k: np.float32(float(row[k]))
    for t, row in enumerate(rows):
        first_term = p1 and int(row["option"]) == TERM and int(rows[t - 1]["option"]) != TERM
        a = {
            "option": np.array([int(row["option"])]),
            "muav": np.array([[f32("v_m"), f32("az_m"), f32("p_t")]], np.float32),
            "auav": np.array([[f32("v_a"), f32("az_a")]], np.float32),
        }
        if first_term:
            away = lambda x, y: np.arctan2(y * 100 - station[1], x * 100 - station[0])
            a["muav"][0] = [v_max, away(obs[0, 0], obs[0, 1]), p_tmax]
            a["auav"][0] = [v_max, away(obs[0, 3], obs[0, 4])]
        obs, rew, term, _, infos = env.step(a)
        assert infos["option"][0] == int(row["option"]), t
        assert infos["rate"][0] == f32("rate"), t
        assert rew[0] == f32("reward"), t
        assert infos["reward_option"][0] == f32("reward_option"), t
        assert bool(term[0]) == (t == len(rows) - 1), t
    ep = infos["airis_episode"]
    assert ep["n_tau"][0] == summary["n_tau"] == len(rows)
    assert ep["charges"][0] == summary["charges"]
    assert np.float32(ep["throughput"][0]) == np.float32(summary["throughput"])
    assert bool(ep["crashed"][0]) == summary["crashed"]


# -- zero copy ------------------------------------------------------------------------------
def test_step_returns_the_same_buffers_rewritten_in_place():
    n = 64
    env = airis.VecEnv(n, autoreset_mode="same_step", copy=False)
    obs0, _ = env.reset()
    rng = np.random.default_rng(1)
    o1, r1, t1, tr1, i1 = env.step(random_actions(rng, n))
    first = o1.copy()
    o2, r2, t2, tr2, i2 = env.step(random_actions(rng, n))
    assert o1 is o2 is obs0 and r1 is r2 and t1 is t2 and tr1 is tr2
    assert i1["final_obs"] is i2["final_obs"] and i1["airis_episode"]["throughput"] is i2["airis_episode"]["throughput"]
    assert i1 is not i2, "a new infos dict each step (wrappers add their keys to it)"
    assert o2.ctypes.data == obs0.ctypes.data and not o2.flags.owndata
    assert not np.array_equal(first, o2), "the buffer is rewritten by the next step"
    # The views keep the simulator alive after the env object goes.
    del env
    assert np.isfinite(o2).all()


def test_by_default_step_returns_copies_that_the_next_step_leaves_alone():
    """As Gymnasium's vector envs (copy=True): a client may keep what a step returned (TorchRL
    does, as tensors that share the arrays' memory)."""
    n = 16
    env = airis.VecEnv(n, autoreset_mode="same_step")
    env.reset()
    rng = np.random.default_rng(1)
    kept, snap = [], []
    for _ in range(300):
        out = env.step(random_actions(rng, n))
        kept.append(out)
        snap.append([x.copy() for x in out[:4]] + [out[4]["airis_episode"]["n_tau"].copy(),
                                                    out[4]["final_obs"].copy()])
    for out, s in zip(kept, snap):
        for x, y in zip(list(out[:4]) + [out[4]["airis_episode"]["n_tau"], out[4]["final_obs"]], s):
            np.testing.assert_array_equal(x, y)
    assert not np.array_equal(snap[0][0], snap[-1][0])


def test_copies_are_recycled_only_once_nothing_views_them():
    """copy=True reuses the memory of arrays that Python dropped (no fresh pages every step),
    but never memory that anything still sees: a kept view, or one metric of the infos."""
    n = 16
    env = airis.VecEnv(n, autoreset_mode="same_step")
    env.reset()
    rng = np.random.default_rng(2)
    kept, snap, addresses = [], [], set()
    for t in range(300):
        obs, rew, term, trunc, infos = env.step(random_actions(rng, n))
        addresses.add(obs.ctypes.data)
        if t % 10 == 0:  # keep a view of the observation and one metric, drop the rest
            kept.append((obs[:, 8], infos["airis_episode"]["e_m"], infos["final_obs"][:, 0]))
            snap.append([x.copy() for x in kept[-1]])
        del obs, rew, term, trunc, infos
    for k, s in zip(kept, snap):
        for x, y in zip(k, s):
            np.testing.assert_array_equal(x, y)
    # The dropped steps' observations came from a handful of buffers (the kept ones aside).
    assert len(addresses) <= len(kept) + 4, len(addresses)


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_copies_equal_the_views_and_recycled_memory_a_client_wrote_is_zeroed_again(mode):
    """copy=True writes its arrays with streaming stores into recycled memory: they equal the
    step's buffers bit for bit, and the records outside the mask are 0 even where a client had
    written into the array whose memory is reused."""
    n = 40000  # chunks on rayon's pool
    kw = dict(autoreset_mode=mode, seed=4)
    cp, vw = airis.VecEnv(n, **kw), airis.VecEnv(n, copy=False, **kw)
    cp.reset()
    vw.reset()
    rng = np.random.default_rng(5)
    ends = 0
    for t in range(40):
        a = random_actions(rng, n)
        a["option"] = np.where(rng.random(n) < 0.9, a["option"] % 2, TERM)
        got, ref = cp.step(a), vw.step(a)
        for x, y in zip(got[:4], ref[:4]):
            np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8), err_msg=f"step {t}")
        term = got[2]
        ends += int(term.sum())
        for f in airis.EPISODE_FIELDS:
            e = got[4]["airis_episode"][f]
            np.testing.assert_array_equal(e[term], ref[4]["airis_episode"][f][term])
            assert not e[~term].any(), (f, t)
            e[:] = 1  # the client's own memory; dropped below, recycled by a later step
        if mode == "same_step":
            fo = got[4]["final_obs"]
            np.testing.assert_array_equal(fo[term], ref[4]["final_obs"][term])
            assert not fo[~term].any()
            fo[:] = 1
        got[0][:] = -1
        del got
    assert ends > 0


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_a_batch_split_across_threads_steps_each_env_as_a_small_batch(mode):
    """At this N the action head, the features and the copies run in chunks on rayon's pool
    (on a machine with two or more cores), and NEXT_STEP holds many envs at once. The envs are
    independent: env i's outputs are those of a small batch given env i's actions, at the
    start, at the chunk border and at the end of the batch; with copy=True the metrics and
    final observations are 0 outside the mask."""
    n = 33000  # two chunks of 16500 envs
    rows = np.r_[0:3, n // 2 - 3:n // 2 + 3, n - 3:n]
    # A few batteries (each distinct one is checked against the config's rules).
    em = np.random.default_rng(0).choice(np.linspace(30000, 45000, 6), n)
    kw = dict(autoreset_mode=mode, features="scenario", action_head="xy")
    big, small = airis.VecEnv(n, e_mmax=em, **kw), airis.VecEnv(len(rows), e_mmax=em[rows], **kw)
    ob, _ = big.reset()
    os_, _ = small.reset()
    np.testing.assert_array_equal(ob[rows], os_)
    rng = np.random.default_rng(3)
    ends = 0
    for t in range(150):
        a = random_actions(rng, n)
        a["option"] = np.where(rng.random(n) < 0.97, a["option"] % 2, TERM)
        got_b = big.step(a)
        got_s = small.step({k: v[rows] for k, v in a.items()})
        for x, y in zip(got_b[:4], got_s[:4]):
            np.testing.assert_array_equal(x[rows], y, err_msg=f"step {t}")
        ib, is_ = got_b[4], got_s[4]
        for k in ("reward_option", "rate", "valid", "option", "prev_option", "returning",
                  "_airis_episode"):
            np.testing.assert_array_equal(ib[k][rows], is_[k], err_msg=f"{k} at step {t}")
        term = got_b[2]
        for f in airis.EPISODE_FIELDS:
            np.testing.assert_array_equal(ib["airis_episode"][f][rows], is_["airis_episode"][f])
            assert not ib["airis_episode"][f][~term].any()
        if mode == "same_step":
            np.testing.assert_array_equal(ib["final_obs"][rows], is_["final_obs"])
            assert not ib["final_obs"][~term].any() and term[ib["_final_obs"]].all()
        ends += int(term[rows].sum())
    assert ends >= 2 * len(rows), f"only {ends} episode ends among the compared envs"


def test_scenario_clock_counts_down_the_linked_gns_slots_of_each_env():
    """features="scenario_clock": entry 11 is the link clock (N_u - n mod N_u) / N_u of each
    env's own slot index n (1 at a reset), the other entries those of "scenario"; a final
    observation's clock is that of its episode's length."""
    n, n_u = 64, 30
    kw = dict(autoreset_mode="same_step", action_head="xy", seed=5)
    clk, sc = airis.VecEnv(n, features="scenario_clock", **kw), airis.VecEnv(n, features="scenario", **kw)
    oc, _ = clk.reset()
    os_, _ = sc.reset()
    np.testing.assert_array_equal(oc[:, 11], 1.0)
    np.testing.assert_array_equal(oc[:, :11], os_[:, :11])
    slot = np.zeros(n, dtype=np.int64)
    rng = np.random.default_rng(1)
    ends = 0
    for t in range(400):
        a = random_actions(rng, n)
        a["option"] = np.where(rng.random(n) < 0.98, a["option"] % 2, TERM)
        oc, _, term, trunc, ic = clk.step(a)
        os_, _, _, _, is_ = sc.step(a)
        done = term | trunc
        slot = np.where(done, 0, slot + 1)
        np.testing.assert_allclose(oc[:, 11], (n_u - slot % n_u) / n_u, rtol=0, atol=1e-7,
                                   err_msg=f"step {t}")
        np.testing.assert_array_equal(oc[:, :11], os_[:, :11], err_msg=f"step {t}")
        if done.any():
            ends += int(done.sum())
            n_tau = ic["airis_episode"]["n_tau"][done].astype(np.int64)
            np.testing.assert_allclose(ic["final_obs"][done][:, 11], (n_u - n_tau % n_u) / n_u,
                                       rtol=0, atol=1e-7)
    assert ends >= n, f"only {ends} episode ends"


def test_scenario_frame_gives_the_next_gn_in_the_linked_gns_frame_of_each_env():
    """features="scenario_frame": entries 3 and 4 are the next GN's offset from the MUAV along
    e_r (from the linked GN to the MUAV) and e_t (e_r turned +90°), in units of 100 m; the other
    entries those of "scenario_clock", the next GN's position that of "scenario_clock"'s 3 and 4."""
    n = 64
    kw = dict(autoreset_mode="same_step", action_head="gn_frame", seed=6)
    fr, clk = airis.VecEnv(n, features="scenario_frame", **kw), airis.VecEnv(n, features="scenario_clock", **kw)
    of, _ = fr.reset()
    oc, _ = clk.reset()
    rng = np.random.default_rng(2)
    keep = [k for k in range(12) if k not in (3, 4)]
    for t in range(200):
        np.testing.assert_array_equal(of[:, keep], oc[:, keep], err_msg=f"step {t}")
        d = oc[:, 0:2] - oc[:, 6:8]
        r = np.hypot(d[:, 0], d[:, 1])
        er = np.where(r[:, None] > 1e-5, d / np.maximum(r, 1e-30)[:, None], [1.0, 0.0])
        et = np.stack([-er[:, 1], er[:, 0]], axis=1)
        g = oc[:, 3:5] - oc[:, 0:2]
        np.testing.assert_allclose(of[:, 3], (g * er).sum(1), rtol=0, atol=1e-5, err_msg=f"step {t}")
        np.testing.assert_allclose(of[:, 4], (g * et).sum(1), rtol=0, atol=1e-5, err_msg=f"step {t}")
        a = random_actions(rng, n)
        a["option"] = np.where(rng.random(n) < 0.98, a["option"] % 2, TERM)
        of, _, _, _, _ = fr.step(a)
        oc, _, _, _, _ = clk.step(a)


def test_a_bad_option_far_into_a_large_batch_is_named_and_changes_nothing():
    n = 40000
    env = airis.VecEnv(n, autoreset_mode="same_step", copy=False)
    obs, _ = env.reset()
    before = obs.copy()
    good = random_actions(np.random.default_rng(0), n)
    for bad, msg in (([30001, 35000], r"option\[30001\] = 3: expected 0"),
                     ([7, 39999], r"option\[7\] = 3: expected 0")):
        opt = good["option"].copy()
        opt[bad] = 3
        with pytest.raises(ValueError, match=msg):
            env.step(dict(good, option=opt))
        np.testing.assert_array_equal(obs, before)
    twin = airis.VecEnv(n, autoreset_mode="same_step", copy=False)
    twin.reset()
    np.testing.assert_array_equal(env.step(good)[0], twin.step(good)[0])


# -- bad input ------------------------------------------------------------------------------
def test_unknown_config_key_has_the_cli_message(airis_bin, tmp_path):
    r = run_cli(airis_bin, "rollout", "--set", "scenario.nope=1", "--out", tmp_path)
    assert r.returncode == 2
    cli = r.stderr.strip().removeprefix("error: ")
    with pytest.raises(ValueError) as e:
        airis.VecEnv(2, set={"scenario.nope": 1})
    assert str(e.value) == cli


DIST = {"env_dist.enabled": True, "env_dist.k": [6, 14], "env_dist.e_mmax": [30000.0, 45000.0],
        "env_dist.e_amax": [5000.0, 15000.0]}


def batteries_over_episodes(env, steps):
    """Each step's (E_Mmax, E_Amax) per env, and the metrics' batteries of the episodes that end:
    every env flies TERM at the station, so each episode lasts one slot."""
    n = env.num_envs
    act = {"option": np.full(n, airis.TERM), "muav": np.zeros((n, 3)), "auav": np.zeros((n, 2))}
    env.reset()
    seen, ended = [], []
    for _ in range(steps):
        before = np.stack([env.e_mmax, env.e_amax], axis=1)
        seen.append(before)
        _, _, term, _, info = env.step(act)
        if term.any():
            ep = info[airis.EPISODE_KEY]
            ended.append((before[term], np.stack([ep["e_mmax"][term], ep["e_amax"][term]], axis=1)))
    return np.array(seen), ended


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_a_scenario_distribution_draws_each_env_anew_at_every_reset(mode):
    # [env_dist] as airis train reads it: a new scenario whenever an episode ends, from each
    # env's own stream, so the same seed gives the same scenarios.
    a = airis.VecEnv(6, set=DIST, seed=4, autoreset_mode=mode)
    seen, ended = batteries_over_episodes(a, 12)
    b_seen, _ = batteries_over_episodes(airis.VecEnv(6, set=DIST, seed=4, autoreset_mode=mode), 12)
    np.testing.assert_array_equal(seen, b_seen)
    c_seen, _ = batteries_over_episodes(airis.VecEnv(6, set=DIST, seed=5, autoreset_mode=mode), 12)
    assert not np.array_equal(seen, c_seen)
    assert ((seen[..., 0] >= 30000) & (seen[..., 0] <= 45000)).all()
    assert ((seen[..., 1] >= 5000) & (seen[..., 1] <= 15000)).all()
    # Every env flew several scenarios, and each ended episode was flown under the batteries
    # shown before its step.
    assert all(len(np.unique(seen[:, i, 0])) >= 4 for i in range(6)), seen[:, :, 0]
    assert ended
    for before, metrics in ended:
        np.testing.assert_array_equal(before.astype(np.float32), metrics)
    # The observation is the new scenario's: E_M / E_Mmax = 1 at every start.
    obs, _ = a.reset()
    assert (obs[:, 8] == 1.0).all()


def test_a_scenario_distribution_and_per_env_scenarios_conflict():
    with pytest.raises(ValueError, match=r"env_dist.enabled = true .* conflict"):
        airis.VecEnv(2, set=DIST, e_mmax=30000.0)


def test_bad_config_values_name_key_and_value(airis_bin, tmp_path):
    r = run_cli(airis_bin, "rollout", "--set", "scenario.e_mmax=-5", "--out", tmp_path)
    with pytest.raises(ValueError) as e:
        airis.VecEnv(2, set={"scenario.e_mmax": -5})
    assert str(e.value) == r.stderr.strip().removeprefix("error: ")
    with pytest.raises(ValueError, match=r"e_mmax\[1\] = -1.*scenario.e_mmax = -1"):
        airis.VecEnv(2, e_mmax=[35000, -1])
    with pytest.raises(ValueError, match=r"e_amax: shape \(3,\), expected \(2,\)"):
        airis.VecEnv(2, e_amax=[1, 2, 3])
    with pytest.raises(ValueError, match=r"backend: unknown backend \"tpu\""):
        airis.VecEnv(2, backend="tpu")
    with pytest.raises(ValueError, match=r"num_envs"):
        airis.VecEnv(0)
    with pytest.raises(ValueError, match=r"layouts\[0\]"):
        airis.VecEnv(2, layouts=[np.zeros((3, 3))])
    with pytest.raises(ValueError, match=r"layout_index\[1\] = 5"):
        airis.VecEnv(2, layouts=[np.ones((3, 2)) * 10], layout_index=[0, 5])


def test_a_batch_too_large_for_memory_is_refused_with_the_cli_message(airis_bin, tmp_path):
    """`airis.VecEnv(num_envs=2**40)` used to abort the interpreter (a failed allocation in
    Rust). Now a MemoryError with the CLI's message; the Python batch's own buffers make its
    byte count a little larger. Run in a child interpreter: a regression kills it, not pytest."""
    import re
    import subprocess
    import sys

    n = 2**40
    r = run_cli(airis_bin, "rollout", "--envs", n, "--out", tmp_path)
    assert r.returncode == 2
    code = f"import airis\ntry:\n    airis.VecEnv({n})\nexcept MemoryError as e:\n    print(e)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-500:]
    shape = lambda m: re.sub(r"[0-9.]+", "#", m.strip())
    cli = "num_envs" + r.stderr.strip().removeprefix("error: command line: --envs")
    assert shape(p.stdout) == shape(cli), (p.stdout, r.stderr)
    need_py = int(re.search(r"at least (\d+) bytes", p.stdout).group(1))
    need_cli = int(re.search(r"at least (\d+) bytes", r.stderr).group(1))
    assert need_cli < need_py < 1.5 * need_cli


def test_bad_actions_are_refused_and_change_nothing():
    n = 4
    env = airis.VecEnv(n)
    obs, _ = env.reset()
    before = obs.copy()
    good = random_actions(np.random.default_rng(0), n)
    cases = [
        (dict(good, muav=good["muav"][:, :2]), ValueError, r"muav: shape \(4, 2\), expected \(4, 3\)"),
        (dict(good, auav=good["auav"][:3]), ValueError, r"auav: shape \(3, 2\), expected \(4, 2\)"),
        (dict(good, option=good["option"][:2]), ValueError, r"option: shape \(2,\), expected \(4,\)"),
        (dict(good, option=np.array([0.0, 1.0, 0.5, 2.0])), ValueError, r"option\[2\] = 0.5: expected 0"),
        (dict(good, option=np.array([0, 1, np.nan, 2])), ValueError, r"option\[2\] = NaN"),
        (dict(good, option=good["option"].astype(str)), TypeError, r"option: dtype <U"),
        (dict(good, option=np.ones((4, 2), np.int64)), ValueError, r"option: shape \(4, 2\)"),
        (dict(good, muav=good["muav"].astype(np.int64)), TypeError, r"muav: dtype int64"),
        (dict(good, option=np.array([0, 1, 7, 2])), ValueError, r"option\[2\] = 7"),
        (dict(good, option=np.array([0, 1, 3, 2], np.uint32)), ValueError, r"option\[2\] = 3"),
        ({"option": good["option"], "muav": good["muav"]}, KeyError, r"missing auav"),
        (dict(good, extra=1), KeyError, r"unknown key 'extra'"),
        ((good["option"], good["muav"]), TypeError, r"expected a dict"),
    ]
    for actions, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            env.step(actions)
        np.testing.assert_array_equal(obs, before)


def test_a_closed_env_refuses_step_and_reset_by_name():
    # The bug: close() left None in place of the batch, so a later step raised
    # "AttributeError: 'NoneType' object has no attribute 'step'".
    env = airis.VecEnv(2)
    env.reset()
    actions = random_actions(np.random.default_rng(0), 2)
    env.close()
    env.close()  # a second close is harmless, as in Gymnasium
    for call in (lambda: env.step(actions), lambda: env.reset(), lambda: env.backend):
        with pytest.raises(RuntimeError, match=r"airis.VecEnv is closed"):
            call()
    assert repr(env) == "airis.VecEnv(num_envs=2, closed)"


def test_nan_actions_are_counted_and_never_reach_the_state():
    n = 8
    env = airis.VecEnv(n)
    env.reset()
    rng = np.random.default_rng(2)
    finished = np.zeros(n, bool)
    counted = np.zeros(n, np.int64)
    for t in range(env.max_episode_slots):
        a = random_actions(rng, n)
        a["option"][:] = COMM if t < 30 else TERM
        a["muav"][:, 0] = np.nan
        a["auav"][::2, 1] = np.inf
        obs, rew, term, _, infos = env.step(a)
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        counted[term & ~finished] = infos["airis_episode"]["nonfinite"][term & ~finished]
        finished |= term
        if finished.all():
            break
    assert finished.all()
    assert (counted >= 30).all(), counted


# -- per-env parameters and backends --------------------------------------------------------
def test_per_env_batteries_and_layouts():
    n = 4
    lay = [np.array([[10.0, 10.0], [-20.0, 30.0]]), np.array([[50.0, -50.0]])]
    env = airis.VecEnv(n, e_mmax=[30000, 35000, 40000, 45000], e_amax=15000,
                       layouts=lay, layout_index=[0, 1, 0, 1])
    obs, _ = env.reset()
    # The linked GN in the observation is each env's own first tour point (/100).
    # (-20, 30) is nearer the station (-75, 0) than (10, 10), so it is visited first.
    np.testing.assert_allclose(obs[:, 6:8], [[-0.2, 0.3], [0.5, -0.5], [-0.2, 0.3], [0.5, -0.5]], rtol=1e-6)
    done = np.zeros(n, bool)
    em = np.zeros(n)
    rng = np.random.default_rng(0)
    while not done.all():
        _, _, term, _, infos = env.step(random_actions(rng, n))
        new = term & ~done
        em[new] = infos["airis_episode"]["e_mmax"][new]
        done |= term
    np.testing.assert_array_equal(em, [30000, 35000, 40000, 45000])


def test_a_nan_battery_or_layout_point_is_refused_as_not_finite():
    # The bug: a NaN went to the config rules spelt as Rust's "NaN", no TOML value, and was
    # refused as "wrong type" instead of as what it is.
    for kw, msg in [(dict(e_mmax=[np.nan, 30000.0]), r"e_mmax\[0\] = NaN.*scenario.e_mmax = nan: must be a finite number"),
                    (dict(layouts=[np.array([[np.nan, 0.0]])]), r"layouts\[0\]: .*\[\[nan, 0.0\]\]: must be a finite number")]:
        with pytest.raises(ValueError, match=msg):
            airis.VecEnv(2, **kw)


def test_nested_set_dicts_are_the_dotted_keys():
    # The bug: set={"scenario": {"k": 3}} was refused ("scenario = ...: wrong type").
    a = airis.VecEnv(2, set={"scenario": {"e_mmax": 40000.0, "k": 4, "gn_layout": []}})
    b = airis.VecEnv(2, set={"scenario.e_mmax": 40000.0, "scenario.k": 4, "scenario.gn_layout": []})
    assert a.config_toml == b.config_toml and a.e_mmax.tolist() == [40000.0] * 2
    with pytest.raises(ValueError, match=r"scenario.nope = 1: unknown key"):
        airis.VecEnv(2, set={"scenario": {"nope": 1}})


def test_a_battery_too_large_for_the_f32_charge_is_refused_per_env():
    # The bug: an episode with E_Mmax = 1e12 J never ended (its drain rounded away).
    with pytest.raises(ValueError, match=r"e_mmax\[1\] = 1000000000000.*at most 1\.0\d+e7 J"):
        airis.VecEnv(2, e_mmax=np.array([35000.0, 1e12]))
    with pytest.raises(ValueError, match=r"scenario.e_amax = 50000000: at most"):
        airis.VecEnv(2, set={"scenario.e_amax": 5e7})


@pytest.mark.skipif(os.environ.get("VK_DRIVER_FILES") is None and os.environ.get("CI") is None,
                    reason="needs a wgpu adapter (the README's test command sets one up)")
def test_gpu_backend_agrees_with_cpu():
    n = 256
    cpu, gpu = airis.VecEnv(n, backend="cpu"), airis.VecEnv(n, backend="gpu")
    assert gpu.backend.startswith("gpu")
    oc, og = cpu.reset()[0], gpu.reset()[0]
    rng = np.random.default_rng(5)
    for _ in range(100):
        a = random_actions(rng, n)
        oc, rc, tc, _, _ = cpu.step(a)
        og, rg, tg, _, _ = gpu.step(a)
        np.testing.assert_allclose(og, oc, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(rg, rc, rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(tg, tc)


def test_the_step_releases_the_gil():
    """Another Python thread runs while a step is in progress. With the GIL held, it could run
    only at the forced switches around the call (every 0.2 ms here), never in the middle of a
    step that takes milliseconds. The 2-bit IRS search keeps the step long on a fast machine
    (closed form, 262144 envs took 18 ms on an idle 2-core Zen 3: too close to a fixed bound)."""
    import sys
    import threading
    import time

    n = 262144
    env = airis.VecEnv(n, set={"irs.phase_bits": 2})
    env.reset()
    a = random_actions(np.random.default_rng(0), n)
    opt = a["option"].astype(np.uint32)
    stamps, stop = [], threading.Event()

    def stamp():
        while not stop.is_set():
            stamps.append(time.perf_counter())

    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0002)
    t = threading.Thread(target=stamp)
    t.start()
    try:
        windows = []
        for _ in range(3):
            t0 = time.perf_counter()
            env._batch.step(opt, a["muav"], a["auav"], False)
            t1 = time.perf_counter()
            windows.append((t0, t1))
    finally:
        stop.set()
        t.join()
        sys.setswitchinterval(old)
    for t0, t1 in windows:
        # 25 switch intervals: the 30 % margins hold what may run around the call itself.
        assert t1 - t0 > 0.005, ("the step is too short for this test", t1 - t0)
        lo, hi = t0 + 0.3 * (t1 - t0), t1 - 0.3 * (t1 - t0)
        inside = sum(lo < x < hi for x in stamps)
        assert inside > 10, (inside, t1 - t0)


# -- the Rust learners' action heads and features, as options --------------------------------
def test_features_show_the_auav_offset_in_place_of_the_heights():
    """`features="offset"`: entries 2 and 5 are the AUAV's offset from the MUAV in units of
    10 m, clamped to ±4 (src/learn/features.rs); the other entries are the paper's. In
    "gn_offset" the same offset in the linked GN's frame (the same length)."""
    n = 16
    envs = {f: airis.VecEnv(n, features=f) for f in ("paper", "offset", "gn_offset")}
    for e in envs.values():
        e.reset()
    rng = np.random.default_rng(6)
    for _ in range(60):
        a = random_actions(rng, n)
        a["option"][:] = COMM
        out = {f: e.step(a)[0] for f, e in envs.items()}
        paper, off, gn = out["paper"], out["offset"], out["gn_offset"]
        rest = [0, 1, 3, 4, 6, 7, 8, 9, 10, 11]
        np.testing.assert_array_equal(off[:, rest], paper[:, rest])
        np.testing.assert_array_equal(gn[:, rest], paper[:, rest])
        d = np.clip((paper[:, [3, 4]] - paper[:, [0, 1]]) * 10, -4, 4)
        np.testing.assert_allclose(off[:, [2, 5]], d, rtol=1e-5, atol=1e-6)
        far = (np.abs(d) < 4).all(1) & (np.abs(gn[:, [2, 5]]) < 4).all(1)  # unclamped: a rotation keeps the length
        np.testing.assert_allclose(np.hypot(gn[far, 2], gn[far, 5]), np.hypot(d[far, 0], d[far, 1]),
                                   rtol=1e-4, atol=1e-5)
    assert (np.abs(off[:, [2, 5]]) > 0).any()


@pytest.mark.parametrize("head", ["xy", "gn_frame"])
def test_action_heads_fly_the_vector_they_name(head):
    """`action_head="xy"`: u = (1, 0) flies east at v_max; "gn_frame": u = (-1, 0) flies
    straight at the linked GN. Each against the same flight asked for in physical units."""
    n = 4
    env = airis.VecEnv(n, action_head=head)
    ref = airis.VecEnv(n, physical_actions=True)
    obs, _ = env.reset()
    ref.reset()
    v_max, p_tmax = env.action_scale
    for _ in range(10):
        u = {"option": np.full(n, COMM), "muav": np.tile(np.float32([1, 0, 1]), (n, 1)),
             "auav": np.tile(np.float32([1, 0]), (n, 1))}
        if head == "xy":
            az_m = az_a = np.zeros(n)
        else:
            u["muav"][:, 0] = u["auav"][:, 0] = -1
            az_m = np.arctan2(obs[:, 7] - obs[:, 1], obs[:, 6] - obs[:, 0])
            az_a = az_m  # both in the MUAV's frame
        phys = {"option": u["option"],
                "muav": np.stack([np.full(n, v_max), az_m, np.full(n, p_tmax)], 1).astype(np.float32),
                "auav": np.stack([np.full(n, v_max), az_a], 1).astype(np.float32)}
        obs, *_ = env.step(u)
        obs_ref, *_ = ref.step(phys)
        np.testing.assert_allclose(obs, obs_ref, rtol=1e-4, atol=1e-5)


def test_unknown_head_and_features_are_refused_by_name():
    with pytest.raises(ValueError, match=r'action_head = "polarx": unknown action head'):
        airis.VecEnv(2, action_head="polarx")
    with pytest.raises(ValueError, match=r'features = "pixels": unknown features'):
        airis.VecEnv(2, features="pixels")


# -- the calls that failed in issue #28, as a new user made them ------------------------------
def test_record_episode_statistics_wraps_the_default_env():
    """It raised "Attempted to add episode stats with key 'episode' but this key already
    exists in info" at the first step."""
    env = gym.wrappers.vector.RecordEpisodeStatistics(airis.VecEnv(8))
    env.reset(seed=0)
    a = {"option": np.full(8, TERM), "muav": np.zeros((8, 3), np.float32),
         "auav": np.zeros((8, 2), np.float32)}
    _, _, term, _, infos = env.step(a)  # TERM at the station: every episode ends at once
    assert term.all() and (infos["episode"]["l"] == 1).all() and infos["_episode"].all()


def test_normalize_observation_wraps_the_default_env():
    """It refused: "Expected autoreset_mode to be NEXT_STEP or DISABLED, got SAME_STEP"."""
    env = gym.wrappers.vector.NormalizeObservation(airis.VecEnv(8))
    env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    assert np.isfinite(obs).all()


def test_a_discrete_option_of_shape_n_by_1_and_integral_floats_are_taken():
    """skrl sends the option as (N, 1); it was refused ("option: shape (8, 1), expected (8,)")."""
    rng = np.random.default_rng(9)
    a = random_actions(rng, 8)
    runs = []
    for opt in (a["option"], a["option"][:, None], a["option"].astype(np.float32)[:, None],
                a["option"].astype(np.uint8)):
        env = airis.VecEnv(8)
        env.reset()
        runs.append(env.step(dict(a, option=opt))[:4])
    for r in runs[1:]:
        for x, y in zip(r, runs[0]):
            np.testing.assert_array_equal(x, y)
