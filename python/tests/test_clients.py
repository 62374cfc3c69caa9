"""Third-party code that no one here wrote drives airis as a new user would: Gymnasium's vector
wrappers (stacked as CleanRL stacks them), TorchRL, skrl and SuperSuit, each a short rollout
whose numbers are checked against airis's own (the same actions give the same rewards)."""

import gymnasium as gym
import gymnasium.wrappers.vector as W
import numpy as np
import pytest
from gymnasium import spaces

import airis
from airis.pettingzoo import parallel_env

N = 8


def random_dict_actions(rng, n, p_term=0.02):
    return {
        "option": rng.choice(3, n, p=[0.1, 0.9 - p_term, p_term]),
        "muav": rng.uniform(-1, 1, (n, 3)).astype(np.float32),
        "auav": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
    }


def raw_rewards(actions, **kw):
    """What airis.VecEnv itself returns for these actions: (rewards, terminated) per step."""
    env = airis.VecEnv(len(actions[0]["option"]), **kw)
    env.reset()
    out = []
    for a in actions:
        _, r, t, _, _ = env.step(a)
        out.append((r.copy(), t.copy()))  # views: the next step rewrites them
    return out


# -- Gymnasium's vector wrappers ----------------------------------------------------------------
def test_cleanrl_wrapper_stack_runs_and_records_episodes():
    """CleanRL's continuous-action stack (ppo_continuous_action.py; ClipAction aside, which is
    for Box action spaces): RecordEpisodeStatistics's `episode` agrees with airis's own
    per-episode metrics (`airis_episode`) and with the raw rewards summed here."""
    env = airis.VecEnv(N, seed=0)
    base = env
    env = W.FlattenObservation(env)
    env = W.RecordEpisodeStatistics(env)
    env = W.NormalizeObservation(env)
    env = W.TransformObservation(env, lambda o: np.clip(o, -10, 10), env.observation_space)
    env = W.NormalizeReward(env, gamma=0.99)
    env = W.TransformReward(env, lambda r: np.clip(r, -10, 10))
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    ret, length, seen = np.zeros(N), np.zeros(N, int), 0
    after_end = np.zeros(N, bool)
    for _ in range(600):
        obs, rew, term, trunc, infos = env.step(random_dict_actions(rng, N))
        assert np.isfinite(obs).all() and (np.abs(obs) <= 10).all() and np.isfinite(rew).all()
        raw = base._views["reward"]
        ret = np.where(after_end, 0, ret) + np.where(after_end, 0, raw)
        length = np.where(after_end, 0, length) + ~after_end
        if "episode" in infos:
            done = infos["_episode"]
            np.testing.assert_array_equal(done, term)
            np.testing.assert_array_equal(infos["episode"]["l"][done], length[done])
            np.testing.assert_array_equal(infos["episode"]["l"][done],
                                          infos["airis_episode"]["n_tau"][done])
            np.testing.assert_allclose(infos["episode"]["r"][done], ret[done], rtol=1e-5)
            seen += int(done.sum())
        after_end = term | trunc
    assert seen >= N, f"{seen} episodes recorded"


def _toy_single_obs_wrapper(env):
    return gym.wrappers.TransformObservation(env, lambda o: 2 * o, env.observation_space)


# Every wrapper of gymnasium.wrappers.vector that applies to a Box observation and a Dict
# action: (name, constructor).
APPLICABLE = [
    ("RecordEpisodeStatistics", lambda e: W.RecordEpisodeStatistics(e)),
    ("NormalizeObservation", lambda e: W.NormalizeObservation(e)),
    ("NormalizeReward", lambda e: W.NormalizeReward(e, gamma=0.99)),
    ("ClipReward", lambda e: W.ClipReward(e, -1.0, 1.0)),
    ("TransformReward", lambda e: W.TransformReward(e, lambda r: 0.01 * r)),
    ("TransformObservation", lambda e: W.TransformObservation(e, lambda o: o * 2, e.observation_space)),
    ("FlattenObservation", lambda e: W.FlattenObservation(e)),
    ("ReshapeObservation", lambda e: W.ReshapeObservation(e, (3, 4))),
    ("DtypeObservation", lambda e: W.DtypeObservation(e, np.float64)),
    ("TransformAction", lambda e: W.TransformAction(e, lambda a: a, e.action_space)),
    ("DictInfoToList", lambda e: W.DictInfoToList(e)),
    ("VectorizeTransformObservation",
     lambda e: W.VectorizeTransformObservation(e, gym.wrappers.TransformObservation,
                                               func=lambda o: 2 * o,
                                               observation_space=e.single_observation_space)),
    ("VectorizeTransformReward",
     lambda e: W.VectorizeTransformReward(e, gym.wrappers.ClipReward, min_reward=-1.0, max_reward=1.0)),
    ("VectorizeTransformAction",
     lambda e: W.VectorizeTransformAction(e, gym.wrappers.TransformAction, func=lambda a: a,
                                          action_space=e.single_action_space)),
    ("NumpyToTorch", lambda e: W.NumpyToTorch(e)),
]


# Gymnasium's observation wrappers take NEXT_STEP (and DISABLED) envs only.
OBS_WRAPPERS = {"NormalizeObservation", "TransformObservation", "FlattenObservation",
                "ReshapeObservation", "DtypeObservation", "VectorizeTransformObservation"}


@pytest.mark.parametrize("name,make", APPLICABLE, ids=[a for a, _ in APPLICABLE])
@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_each_applicable_vector_wrapper_runs(name, make, mode):
    # ... and NormalizeObservation NEXT_STEP only.
    refused = mode == "same_step" or (mode == "disabled" and name == "NormalizeObservation")
    if name in OBS_WRAPPERS and refused:
        with pytest.raises(ValueError, match=r"Expected .*autoreset_mode.* to be .*NEXT_STEP"):
            make(airis.VecEnv(N, autoreset_mode=mode))
        return
    env = make(airis.VecEnv(N, seed=1, autoreset_mode=mode))
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    torch_actions = name == "NumpyToTorch"
    ends = 0
    for _ in range(300):
        a = random_dict_actions(rng, N, p_term=0.05)
        if torch_actions:
            import torch
            a = {k: torch.as_tensor(v) for k, v in a.items()}
        obs, rew, term, trunc, infos = env.step(a)
        ends += int(np.asarray(term).sum())
        assert np.isfinite(np.asarray(obs)).all() and np.isfinite(np.asarray(rew)).all()
        if mode == "disabled" and np.asarray(term).any():
            env.reset(options={"reset_mask": np.asarray(term) | np.asarray(trunc)})
    assert ends > 0
    if name == "DictInfoToList":
        assert isinstance(infos, list) and len(infos) == N


# The rest of gymnasium.wrappers.vector, and why they do not apply: each refuses airis's spaces.
NOT_APPLICABLE = [
    ("ClipAction", lambda e: W.ClipAction(e)),  # Box action spaces only
    ("RescaleAction", lambda e: W.RescaleAction(e, -1.0, 1.0)),  # Box action spaces only
    ("FilterObservation", lambda e: W.FilterObservation(e, ["x"])),  # Dict observations only
    ("GrayscaleObservation", lambda e: W.GrayscaleObservation(e)),  # RGB images only
    ("ResizeObservation", lambda e: W.ResizeObservation(e, (2, 2))),  # images only
    ("RescaleObservation", lambda e: W.RescaleObservation(e, -1.0, 1.0)),  # bounded Box only
    ("HumanRendering", lambda e: W.HumanRendering(e)),  # needs render_mode rgb_array
]


@pytest.mark.parametrize("name,make", NOT_APPLICABLE, ids=[a for a, _ in NOT_APPLICABLE])
def test_the_other_vector_wrappers_refuse_these_spaces(name, make):
    with pytest.raises((AssertionError, ValueError, TypeError, gym.error.Error, KeyError)):
        make(airis.VecEnv(2))


def test_the_vector_wrappers_are_all_accounted_for():
    listed = {a for a, _ in APPLICABLE} | {a for a, _ in NOT_APPLICABLE}
    # RecordVideo needs rendering (as HumanRendering); JaxToNumpy / JaxToTorch / ArrayConversion
    # convert from an env that speaks JAX (or another array API); airis speaks NumPy.
    others = {"RecordVideo", "JaxToNumpy", "JaxToTorch", "ArrayConversion"}
    assert set(W.__all__) == listed | others


# -- TorchRL -------------------------------------------------------------------------------------


class ToyDictActionEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (3,), np.float32)
    action_space = spaces.Dict({"k": spaces.Discrete(3), "x": spaces.Box(-1, 1, (2,), np.float32)})

    def reset(self, *, seed=None, options=None):
        return np.zeros(3, np.float32), {}

    def step(self, a):
        return np.zeros(3, np.float32), 0.0, False, False, {}


def test_torchrl_gym_wrapper_refuses_any_dict_action_vector_env():
    """The spec-shape failure is TorchRL's: Gymnasium's own SyncVectorEnv of a toy Dict-action
    env fails exactly as airis.VecEnv does, and so does airis under the plain wrapper."""
    from torchrl.envs import GymWrapper

    toy = gym.vector.SyncVectorEnv([ToyDictActionEnv] * 4,
                                   autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    msg = r"spec.shape \(torch.Size\(\[\]\)\) must match the env batch size"
    with pytest.raises(ValueError, match=msg):
        GymWrapper(toy)
    with pytest.raises(ValueError, match=msg):
        GymWrapper(airis.VecEnv(4, autoreset_mode="disabled"))
    # ... and it takes no NEXT_STEP env at all.
    with pytest.raises(RuntimeError, match=r"auto-reset mode must be one of SAME_STEP or DISABLED"):
        GymWrapper(airis.VecEnv(4))


def test_torchrl_gym_wrapper_over_vecenv():
    """airis.torchrl.GymWrapper: TorchRL's specs check passes, and a random rollout with
    TorchRL's own resets gives the rewards that airis gives for the same actions and resets."""
    import torch
    from torchrl.envs.utils import check_env_specs

    from airis.torchrl import GymWrapper

    env = GymWrapper(airis.VecEnv(N, autoreset_mode="disabled"))
    assert env.batch_size == torch.Size([N])
    check_env_specs(env)
    torch.manual_seed(0)
    td = env.rollout(400, break_when_any_done=False)
    assert td.batch_size == torch.Size([N, 400])
    done = td["next", "done"].squeeze(-1).numpy()
    assert done.sum() >= N
    # Replay: one-hot options, and TorchRL resets the envs that finished before the next step.
    ref = airis.VecEnv(N, autoreset_mode="disabled")
    ref.reset()
    for t in range(400):
        a = {"option": td["option"][:, t].argmax(-1).numpy(), "muav": td["muav"][:, t].numpy(),
             "auav": td["auav"][:, t].numpy()}
        obs, rew, term, _, _ = ref.step(a)
        np.testing.assert_array_equal(rew, td["next", "reward"][:, t, 0].numpy(), err_msg=f"step {t}")
        np.testing.assert_array_equal(term, done[:, t])
        np.testing.assert_array_equal(obs, td["next", "observation"][:, t].numpy(), err_msg=f"step {t}")
        if term.any():
            ref.reset(options={"reset_mask": term.copy()})


def test_torchrl_pettingzoo_wrapper():
    import torch
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(parallel_env(), return_state=True)
    check_env_specs(env)
    torch.manual_seed(0)
    td = env.rollout(300, break_when_any_done=False)
    r_m = td["next", "muav", "reward"].squeeze(-1)
    r_a = td["next", "auav", "reward"].squeeze(-1)
    assert torch.equal(r_m, r_a), "the agents share the reward"
    assert td["next", "done"].sum() >= 1
    np.testing.assert_array_equal(td["next", "muav", "observation"][..., 0, :].numpy(),
                                  td["next", "state"].numpy())


# -- skrl ----------------------------------------------------------------------------------------
def test_skrl_gymnasium_wrapper():
    """skrl flattens the Dict action in its sorted key order (auav, muav, option) and sends the
    option back as (N, 1): the same rewards and terminations as airis's own step."""
    import torch
    from skrl.envs.wrappers.torch import wrap_env

    env = wrap_env(airis.VecEnv(N, autoreset_mode="same_step"), wrapper="gymnasium")
    assert env.num_envs == N
    obs, _ = env.reset()
    assert obs.shape == (N, 12)
    rng = np.random.default_rng(3)
    acts = [random_dict_actions(rng, N, p_term=0.05) for _ in range(300)]
    ref = raw_rewards(acts, autoreset_mode="same_step")
    for t, a in enumerate(acts):
        flat = np.concatenate([a["auav"], a["muav"], a["option"][:, None].astype(np.float32)], 1)
        obs, rew, term, trunc, _ = env.step(torch.as_tensor(flat))
        assert rew.shape == term.shape == (N, 1)
        np.testing.assert_array_equal(rew[:, 0].numpy(), ref[t][0], err_msg=f"step {t}")
        np.testing.assert_array_equal(term[:, 0].numpy(), ref[t][1])
    assert sum(r[1].sum() for r in ref) > 0


def test_skrl_pettingzoo_wrapper():
    import torch
    from skrl.envs.wrappers.torch import wrap_env

    env = wrap_env(parallel_env(), wrapper="pettingzoo")
    assert env.possible_agents == ["muav", "auav"]
    direct = parallel_env()
    obs, _ = env.reset()
    direct.reset()
    rng = np.random.default_rng(4)
    episodes = 0
    for t in range(600):
        opt = int(rng.choice(3, p=[0.1, 0.88, 0.02]))
        m, a = rng.uniform(-1, 1, 3).astype(np.float32), rng.uniform(-1, 1, 2).astype(np.float32)
        # Dict(action, option) flattened: action (3), option (1)
        obs, rew, term, trunc, _ = env.step({"muav": torch.as_tensor([[*m, opt]]),
                                             "auav": torch.from_numpy(a[None])})
        _, r2, t2, _, _ = direct.step({"muav": {"option": opt, "action": m}, "auav": a})
        assert rew["muav"].item() == np.float32(r2["muav"]) and rew["auav"].item() == np.float32(r2["auav"])
        assert bool(term["muav"].item()) == t2["muav"]
        if t2["muav"]:
            episodes += 1
            env.reset()
            direct.reset()
    assert episodes >= 1


# -- SuperSuit -----------------------------------------------------------------------------------
def test_supersuit_wrappers_on_the_parallel_env():
    """SuperSuit's observation and reward wrappers apply to the PettingZoo env; its vector-env
    conversion needs every agent to have the same action space, which airis's two agents do
    not have (the MUAV decides the option), and pad_action_space pads Box/Discrete only."""
    import supersuit as ss
    from pettingzoo.test import parallel_api_test

    env = ss.agent_indicator_v0(
        ss.frame_stack_v1(ss.clip_reward_v0(ss.dtype_v0(parallel_env(), np.float64), -1, 1), 3))
    assert env.observation_space("muav").shape == (3 * 12 + 2,)
    obs, _ = env.reset(seed=0)
    steps, inner = 0, parallel_env()
    inner.reset(seed=0)
    while env.agents:
        a = {"muav": {"option": airis.COMM, "action": np.zeros(3, np.float32)},
             "auav": np.zeros(2, np.float32)}
        obs, rew, _, _, _ = env.step(a)
        _, r2, _, _, _ = inner.step(a)
        assert rew["muav"] == np.clip(r2["muav"], -1, 1)
        assert obs["muav"].dtype == np.float64 and obs["muav"].shape == (38,)
        steps += 1
    assert steps > 10
    parallel_api_test(ss.frame_stack_v1(parallel_env(), 3), num_cycles=300)
    with pytest.raises(AssertionError, match="action spaces not consistent"):
        ss.pettingzoo_env_to_vec_env_v1(parallel_env())
