"""One airis environment as a ``gymnasium.Env``, for code that builds its own vector env
(``gymnasium.vector.SyncVectorEnv``, ``AsyncVectorEnv``) or takes a single env:

    import gymnasium as gym, airis
    env = gym.make("airis/AerialIRS-v0", set={"scenario.e_mmax": 45000})
    envs = gym.make_vec("airis/AerialIRS-v0", num_envs=4096)   # an airis.VecEnv (one Rust batch)

Under it is a ``VecEnv`` of one env with auto-reset off: as Gymnasium's ``Env`` contract asks,
the step that ends an episode returns its end state, and the next episode starts at ``reset()``
(with a scenario distribution, the scenario drawn when the episode ended). The dynamics are
deterministic; ``reset(seed=s)`` seeds the action space's sampler (and ``np_random``).
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium

from . import EPISODE_FIELDS, EPISODE_KEY, VecEnv, _batch_of_one

__all__ = ["Env", "ENV_ID"]

#: The id under which ``import airis`` registers ``Env`` (``gymnasium.make``) and ``VecEnv``
#: (``gymnasium.make_vec``, its vector entry point).
ENV_ID = "airis/AerialIRS-v0"


class Env(gymnasium.Env):
    """One environment. Keyword arguments go to ``VecEnv`` (``config``, ``set``, ``backend``,
    ``seed``, ``e_mmax``, ``e_amax``, ``layouts``, ``physical_actions``, ``action_head``,
    ``features``); ``num_envs``, ``autoreset_mode`` and ``copy`` are fixed (1, DISABLED, copies).

    Spaces: those of one env of ``VecEnv`` (``single_observation_space``,
    ``single_action_space``): observation Box(12,), action Dict(option: Discrete(3), muav:
    Box(3,), auav: Box(2,)). ``info`` holds the step's ``reward_option``, ``rate``, ``valid``,
    ``option``, ``prev_option`` and ``returning``, and on the step that ends an episode its
    metrics under ``EPISODE_KEY``."""

    metadata = {"render_modes": []}

    def __init__(self, **kwargs: Any):
        fixed = sorted(k for k in ("num_envs", "autoreset_mode", "copy") if k in kwargs)
        if fixed:
            raise TypeError(
                f"{fixed[0]}: airis.Env is one environment with auto-reset off and copies "
                "(airis.VecEnv takes num_envs, autoreset_mode and copy)"
            )
        self._vec = VecEnv(1, autoreset_mode="disabled", copy=True, **kwargs)
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self.render_mode = None
        self._ended = False

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if options:  # None and {} (what Gymnasium's checker passes) mean the same
            raise ValueError(f"options = {options!r}: airis.Env.reset takes no options")
        obs, _ = self._vec.reset(seed=seed)
        self._ended = False
        return obs[0], {}

    def step(self, action: dict):
        if self._ended:
            raise RuntimeError("step() after the episode ended: call reset()")
        if not isinstance(action, dict):
            raise TypeError(
                f"action: {type(action).__name__}, expected a dict with 'option', 'muav' and 'auav'"
            )
        missing = [k for k in ("option", "muav", "auav") if k not in action]
        if missing:
            raise KeyError(f"action: missing {', '.join(missing)} (expected option, muav, auav)")
        extra = sorted(map(str, set(action) - {"option", "muav", "auav"}))
        if extra:
            raise KeyError(f"action: unknown key {extra[0]!r} (expected option, muav, auav)")
        batched = {
            "option": _batch_of_one(action["option"], "action['option']", (1,)),
            "muav": _batch_of_one(action["muav"], "action['muav']", (1, 3)),
            "auav": _batch_of_one(action["auav"], "action['auav']", (1, 2)),
        }
        obs, reward, terminated, truncated, infos = self._vec.step(batched)
        done = bool(terminated[0])
        info: dict[str, Any] = {
            "reward_option": float(infos["reward_option"][0]),
            "rate": float(infos["rate"][0]),
            "valid": bool(infos["valid"][0]),
            "option": int(infos["option"][0]),
            "prev_option": int(infos["prev_option"][0]),
            "returning": bool(infos["returning"][0]),
        }
        if done:
            info[EPISODE_KEY] = {f: infos[EPISODE_KEY][f][0].item() for f in EPISODE_FIELDS}
        self._ended = done
        return obs[0], float(reward[0]), done, bool(truncated[0]), info

    def close(self) -> None:
        self._vec.close()

    @property
    def vec(self) -> VecEnv:
        """The ``VecEnv`` of one env under this env (its config, batteries, backend)."""
        return self._vec


def register() -> None:
    """Registers ``ENV_ID`` with Gymnasium (done by ``import airis``; a second call is a no-op)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="airis.single:Env",
                           vector_entry_point="airis:VecEnv")
