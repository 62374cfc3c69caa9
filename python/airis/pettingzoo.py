"""A PettingZoo ``ParallelEnv`` of one airis environment with the two agents ``muav`` and ``auav``.

The option level (CHARGE / COMM / TERM) is part of the MUAV's action: the MUAV carries the
battery that powers both, and in MADDPOC the option is one joint decision, so one agent makes
it. Both agents observe the same 12 numbers (MODEL.md §4.3) and share the reward r (§4.1).
An episode always terminates (no time limit), and then both agents leave ``agents``.

    from airis.pettingzoo import parallel_env
    env = parallel_env()
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
"""

from __future__ import annotations

import functools
from typing import Any, Optional

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import EPISODE_KEY, Env, _batch_of_one

__all__ = ["AirisParallelEnv", "parallel_env"]


class AirisParallelEnv(ParallelEnv):
    """One environment (an ``airis.Env``) under the PettingZoo parallel API. Keyword
    arguments go to ``VecEnv`` (config, set, backend, e_mmax, e_amax, layouts,
    physical_actions)."""

    metadata = {"name": "airis_v0", "render_modes": []}

    def __init__(self, **kwargs: Any):
        for fixed in ("num_envs", "autoreset_mode", "copy"):
            kwargs.pop(fixed, None)
        # Auto-reset off: the end state's observation in `obs`, and `reset` starts the next
        # episode.
        self._env = Env(**kwargs)
        self.render_mode = None
        self.possible_agents = ["muav", "auav"]
        self.agents: list[str] = []
        act = self._env.action_space
        self._spaces = {
            "muav": spaces.Dict({"option": act["option"], "action": act["muav"]}),
            "auav": act["auav"],
        }
        self._obs_space = self._env.observation_space
        # The dict attributes of PettingZoo's own environments (skrl and others read them).
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = dict(self._spaces)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Space:
        self._check(agent)
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Space:
        self._check(agent)
        return self._spaces[agent]

    def _check(self, agent: str) -> None:
        if agent not in self.possible_agents:
            raise KeyError(f"agent {agent!r}: expected one of {', '.join(self.possible_agents)}")

    def _obs(self, row: np.ndarray) -> dict:
        # Copies: PettingZoo users keep observations across steps.
        return {a: row.copy() for a in self.agents}

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        obs, _ = self._env.reset(seed=seed)
        if seed is not None:
            for i, a in enumerate(self.possible_agents):
                self._spaces[a].seed(seed + i)
        self.agents = list(self.possible_agents)
        return self._obs(obs), {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        if not isinstance(actions, dict):
            raise TypeError(f"actions: {type(actions).__name__}, expected a dict of the agents' actions")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"actions: missing agent {missing[0]!r}")
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            raise KeyError(f"actions: unknown agent {unknown[0]!r} (expected {', '.join(self.agents)})")
        m = actions["muav"]
        if not isinstance(m, dict) or "option" not in m or "action" not in m:
            raise TypeError("actions['muav']: expected a dict with 'option' and 'action'")
        # Named as the agents' actions (airis.Env would name its own action dict's entries).
        one = {
            "option": _batch_of_one(m["option"], "actions['muav']['option']", (1,)),
            "muav": _batch_of_one(m["action"], "actions['muav']['action']", (1, 3)),
            "auav": _batch_of_one(actions["auav"], "actions['auav']", (1, 2)),
        }
        obs, r, done, _, step_info = self._env.step(one)
        observations = self._obs(obs)
        rewards = {a: r for a in self.agents}
        terminations = {a: done for a in self.agents}
        truncations = {a: False for a in self.agents}
        info = {k: step_info[k] for k in ("reward_option", "rate", EPISODE_KEY) if k in step_info}
        infos_out = {a: dict(info) for a in self.agents}
        if done:
            self.agents = []
        return observations, rewards, terminations, truncations, infos_out

    def render(self) -> None:
        return None

    def close(self) -> None:
        self._env.close()

    def state(self) -> np.ndarray:
        """The shared observation: both agents see the whole state (MODEL.md §4.3)."""
        return self._env.vec._views["obs"][0].copy()

    @property
    def state_space(self) -> spaces.Space:
        return self._obs_space


def parallel_env(**kwargs: Any) -> AirisParallelEnv:
    return AirisParallelEnv(**kwargs)
