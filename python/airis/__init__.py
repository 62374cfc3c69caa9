"""airis: the batched master-UAV / aerial-IRS IoT network simulator, from Python.

``airis.VecEnv`` is a Gymnasium 1.x vector env over N environments stepped as one Rust batch
(CPU SIMD + threads, or wgpu); ``airis.pettingzoo.parallel_env`` is a PettingZoo ``ParallelEnv``
of one environment with the two agents ``muav`` and ``auav``. The model (every equation,
unit and default) is ``docs/MODEL.md`` of the airis repository.

Buffers are shared, not copied: ``step`` returns the same numpy arrays every time, viewing the
simulator's output buffers, and the next ``step`` overwrites them. Copy what you keep
(``obs.copy()``), as with any in-place vector env.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv as _GymVectorEnv
from gymnasium.vector.utils import batch_space

from . import _airis

__all__ = ["VecEnv", "CHARGE", "COMM", "TERM", "OBS_DIM", "EPISODE_FIELDS"]
__version__ = _airis.__version__

CHARGE, COMM, TERM = 0, 1, 2
OBS_DIM = _airis.OBS_DIM
#: The episode metrics (MODEL.md §5) reported in ``infos["episode"]`` for finished envs.
EPISODE_FIELDS = (
    "n_tau", "charges", "crashed", "cross_border", "invalid", "nonfinite",
    "e_m", "e_a", "throughput", "e_mmax", "e_amax",
)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def _sets(set: Optional[Mapping[str, Any]]) -> list[str]:
    """``{"scenario.e_mmax": 45000}`` as the CLI's ``--set scenario.e_mmax=45000`` strings."""
    return [f"{k}={_toml_value(v)}" for k, v in (set or {}).items()]


def _per_env(x: Any, n: int, name: str) -> Optional[np.ndarray]:
    if x is None:
        return None
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name}: shape {a.shape}, expected ({n},) or a scalar")
    return np.ascontiguousarray(a)


class VecEnv(_GymVectorEnv):
    """N environments of one config as a Gymnasium vector env (same-step auto-reset).

    Args:
        num_envs: N.
        config: a TOML config path, or None for the embedded default (the paper's scenario).
        set: config overrides, ``{"scenario.e_mmax": 45000}``; refused exactly as the CLI's
            ``--set`` (a ``ValueError`` naming the key and value).
        backend: ``"cpu"``, ``"gpu"`` (any wgpu adapter, lavapipe included) or ``"auto"``.
        seed: seeds the action spaces' samplers (the dynamics themselves are deterministic).
        e_mmax, e_amax: per-env battery capacities [J] (arrays of N, or scalars).
        layouts: GN layouts, each a (K, 2) array [m]; ``layout_index`` (N,) picks each env's.
        physical_actions: actions in physical units (v [m/s], azimuth [rad], p_t [W]) instead
            of the actors' [-1, 1] (MODEL.md §4.4).

    Spaces: observation Box(12,) (MODEL.md §4.3); action Dict(option: Discrete(3)
    {0 CHARGE, 1 COMM, 2 TERM}, muav: Box(3,) (v_M, az_M, p_t), auav: Box(2,) (v_A, az_A)).
    Reward: the agents' shared reward r (§4.1); ``infos["reward_option"]`` is the option
    reward r_ω (§4.2). Episodes always terminate (no time limit: every episode ends within
    ``max_episode_slots`` slots), so ``truncated`` is always False.

    Auto-reset: ``AutoresetMode.SAME_STEP``. An env whose episode ends in this step is already
    reset: ``obs[i]`` is the first observation of its next episode, ``infos["final_obs"][i]``
    the observation of the end state (where ``infos["_final_obs"][i]``), and
    ``infos["episode"][name][i]`` its metrics (where ``infos["_episode"][i]``). Unlike
    Gymnasium's SyncVectorEnv, ``final_obs`` is an (N, 12) float array, not an object array;
    rows outside the mask are stale.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        config: Optional[str] = None,
        set: Optional[Mapping[str, Any]] = None,
        backend: str = "cpu",
        seed: Optional[int] = None,
        e_mmax: Union[None, float, Sequence[float], np.ndarray] = None,
        e_amax: Union[None, float, Sequence[float], np.ndarray] = None,
        layouts: Optional[Sequence[np.ndarray]] = None,
        layout_index: Optional[Sequence[int]] = None,
        physical_actions: bool = False,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: expected an integer >= 1")
        n = int(num_envs)
        lays = None
        if layouts is not None:
            lays = [np.ascontiguousarray(np.asarray(l, dtype=np.float64)) for l in layouts]
            for j, l in enumerate(lays):
                if l.ndim != 2:
                    raise ValueError(f"layouts[{j}]: shape {l.shape}, expected (K, 2)")
        idx = None
        if layout_index is not None:
            idx = np.asarray(layout_index)
            if idx.dtype.kind not in "iu":
                raise TypeError(f"layout_index: dtype {idx.dtype}, expected an integer dtype")
            idx = np.ascontiguousarray(idx, dtype=np.int64)
        self._batch = _airis.Batch(
            n,
            config=None if config is None else str(config),
            sets=_sets(set),
            backend=backend,
            seed=0 if seed is None else int(seed),
            e_mmax=_per_env(e_mmax, n, "e_mmax"),
            e_amax=_per_env(e_amax, n, "e_amax"),
            layouts=lays,
            layout_index=idx,
        )
        self.num_envs = n
        self.physical_actions = bool(physical_actions)
        v_max, p_tmax = self._batch.action_scale
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        if self.physical_actions:
            muav = spaces.Box(
                np.array([0, -np.pi, 0], np.float32),
                np.array([v_max, np.pi, p_tmax], np.float32),
                dtype=np.float32,
            )
            auav = spaces.Box(
                np.array([0, -np.pi], np.float32), np.array([v_max, np.pi], np.float32), dtype=np.float32
            )
        else:
            muav = spaces.Box(-1.0, 1.0, (3,), np.float32)
            auav = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.single_action_space = spaces.Dict(
            {"option": spaces.Discrete(3), "muav": muav, "auav": auav}
        )
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._views = self._batch.views()
        self._episode = {f: self._views["episode_" + f] for f in EPISODE_FIELDS}
        if seed is not None:
            self.action_space.seed(int(seed))
            self.single_action_space.seed(int(seed))

    # -- what the buffers are --------------------------------------------------------------
    @property
    def backend(self) -> str:
        """``"cpu (T threads, KERNEL)"`` or ``"gpu: <adapter>"``."""
        return self._batch.backend

    @property
    def config_toml(self) -> str:
        """The resolved config as TOML."""
        return self._batch.config_toml

    @property
    def max_episode_slots(self) -> int:
        return self._batch.max_episode_slots

    @property
    def e_mmax(self) -> np.ndarray:
        """Each env's E_Mmax [J] (observation entries 8 and 10 are divided by it)."""
        return self._batch.batteries()[0]

    @property
    def e_amax(self) -> np.ndarray:
        """Each env's E_Amax [J] (observation entries 9 and 11 are divided by it)."""
        return self._batch.batteries()[1]

    @property
    def e_th(self) -> float:
        """E_th [J]: airis's learners and random baseline offer TERM only once E_M <= E_th
        (MODEL.md §6); the env itself accepts TERM at any time."""
        return self._batch.e_th

    @property
    def action_scale(self) -> tuple:
        """(v_max [m/s], p_tmax [W]): what the unit actions map onto (MODEL.md §4.4)."""
        return self._batch.action_scale

    @property
    def p1(self) -> bool:
        """P1 (no CHARGE option; only the safety rule terminates) rather than P2."""
        return self._batch.charging == 0

    def _infos(self) -> dict:
        v = self._views
        done = v["terminated"]
        return {
            "reward_option": v["reward_option"],
            "rate": v["rate"],
            "valid": v["valid"],
            "option": v["option"],
            "prev_option": v["prev_option"],
            "returning": v["returning"],
            "final_obs": v["final_obs"],
            "_final_obs": done,
            "episode": self._episode,
            "_episode": done,
        }

    # -- the Gymnasium vector API ----------------------------------------------------------
    def reset(self, *, seed: Optional[Union[int, Sequence[int]]] = None, options: Optional[dict] = None):
        """Every env to the start of an episode. ``seed`` reseeds the action spaces."""
        if seed is not None:
            s = int(seed if np.ndim(seed) == 0 else np.asarray(seed).ravel()[0])
            self.action_space.seed(s)
            self.single_action_space.seed(s)
        self._batch.reset()
        return self._views["obs"], {}

    def step(self, actions: Mapping[str, np.ndarray]):
        """One slot of every env; ``actions`` is a dict of batched arrays like ``action_space``
        samples. Returns (obs, reward, terminated, truncated, infos), all views of the
        simulator's buffers. Non-finite action components are counted (``nonfinite`` in the
        episode metrics) and replaced by 0; they never reach the state."""
        if not isinstance(actions, Mapping):
            raise TypeError(
                f"actions: {type(actions).__name__}, expected a dict with 'option', 'muav' and 'auav'"
            )
        missing = [k for k in ("option", "muav", "auav") if k not in actions]
        if missing:
            raise KeyError(f"actions: missing {', '.join(missing)} (expected option, muav, auav)")
        extra = sorted(set(actions) - {"option", "muav", "auav"})
        if extra:
            raise KeyError(f"actions: unknown key {extra[0]!r} (expected option, muav, auav)")
        opt = np.asarray(actions["option"])
        if opt.dtype.kind not in "iu":
            raise TypeError(f"option: dtype {opt.dtype}, expected an integer dtype")
        if opt.shape != (self.num_envs,):
            raise ValueError(f"option: shape {opt.shape}, expected ({self.num_envs},)")
        if opt.dtype != np.uint32:
            if opt.size and (opt.min() < 0 or opt.max() > TERM):
                i = int(np.flatnonzero((opt < 0) | (opt > TERM))[0])
                raise ValueError(f"option[{i}] = {opt[i]}: expected 0 (CHARGE), 1 (COMM) or 2 (TERM)")
            opt = opt.astype(np.uint32)
        m = self._actor(actions["muav"], "muav", 3)
        a = self._actor(actions["auav"], "auav", 2)
        self._batch.step(opt, m, a, self.physical_actions)
        v = self._views
        return v["obs"], v["reward"], v["terminated"], v["truncated"], self._infos()

    def _actor(self, x: Any, name: str, width: int) -> np.ndarray:
        x = np.asarray(x)
        if x.dtype.kind != "f":
            raise TypeError(f"{name}: dtype {x.dtype}, expected float32 (or another float dtype)")
        if x.shape != (self.num_envs, width):
            raise ValueError(f"{name}: shape {x.shape}, expected ({self.num_envs}, {width})")
        return x if x.dtype == np.float32 else x.astype(np.float32)

    def close_extras(self, **kwargs):
        self._batch = None

    def __repr__(self) -> str:
        return f"airis.VecEnv(num_envs={self.num_envs}, backend={self.backend!r})"
