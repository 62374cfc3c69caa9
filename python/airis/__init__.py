"""airis: the batched master-UAV / aerial-IRS IoT network simulator, from Python.

``airis.VecEnv`` is a Gymnasium 1.x vector env over N environments stepped as one Rust batch
(CPU SIMD + threads, or wgpu); ``airis.pettingzoo.parallel_env`` is a PettingZoo ``ParallelEnv``
of one environment with the two agents ``muav`` and ``auav``; ``airis.Env`` is one environment
as a ``gymnasium.Env``. ``import airis`` registers ``"airis/AerialIRS-v0"``:
``gymnasium.make`` gives an ``Env``, ``gymnasium.make_vec`` a ``VecEnv``. The model (every equation,
unit and default) is ``docs/MODEL.md`` of the airis repository.

``step`` and ``reset`` return copies by default (``copy=True``, as Gymnasium's own vector
envs): a library may keep what it is given. With ``copy=False`` they return the same numpy
arrays every time, viewing the simulator's output buffers (no copy), and the next ``step``
overwrites them: copy what you keep (``obs.copy()``).
"""

from __future__ import annotations

from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv as _GymVectorEnv
from gymnasium.vector.utils import batch_space

from . import _airis

__all__ = ["VecEnv", "Env", "ENV_ID", "CHARGE", "COMM", "TERM", "OBS_DIM", "EPISODE_FIELDS",
           "EPISODE_KEY", "ACTION_HEADS", "FEATURES"]
__version__ = _airis.__version__

CHARGE, COMM, TERM = 0, 1, 2
OBS_DIM = _airis.OBS_DIM
#: The info key of airis's episode metrics (``infos["airis_episode"]``, masked by
#: ``infos["_airis_episode"]``); ``infos["episode"]`` is left to Gymnasium's
#: ``RecordEpisodeStatistics`` (``r``, ``l``, ``t``).
EPISODE_KEY = "airis_episode"
#: Action heads (``action_head=``): how the actors' [-1, 1] outputs become physical actions.
ACTION_HEADS = ("polar", "xy", "gn_frame")
#: Observation features (``features=``): what the agents see of the observation.
FEATURES = ("paper", "offset", "gn_offset", "scenario", "scenario_clock", "scenario_frame")
#: The episode metrics (MODEL.md §5) reported in ``infos[EPISODE_KEY]`` for finished envs.
EPISODE_FIELDS = (
    "n_tau", "charges", "crashed", "cross_border", "invalid", "nonfinite",
    "e_m", "e_a", "throughput", "e_mmax", "e_amax", "guarded",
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
    """``{"scenario.e_mmax": 45000}`` as the CLI's ``--set scenario.e_mmax=45000`` strings; a
    nested dict (``{"scenario": {"e_mmax": 45000}}``, as Hydra and YAML configs give it) is the
    same keys, dotted."""
    out: list[str] = []

    def walk(prefix: str, m: Mapping[Any, Any]) -> None:
        for k, v in m.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(v, Mapping) and v:
                walk(key, v)
            else:
                out.append(f"{key}={_toml_value(v)}")

    walk("", set or {})
    return out


def _per_env(x: Any, n: int, name: str) -> Optional[np.ndarray]:
    if x is None:
        return None
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name} = {x!r}: expected numbers (an array of N or a scalar)") from e
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name}: shape {a.shape}, expected ({n},) or a scalar")
    # The simulator keeps batteries as float32: beyond its range they would become inf.
    big = np.isfinite(a) & (np.abs(a) > np.finfo(np.float32).max)
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise ValueError(f"{name}[{i}] = {a[i]}: beyond float32's range")
    return np.ascontiguousarray(a)


# One EpisodeMetrics record (src/env/mod.rs) as a numpy structured dtype.
_EPISODE_DTYPE = np.dtype({
    "names": [f for f, _, _ in _airis.EPISODE_LAYOUT],
    "formats": [k for _, _, k in _airis.EPISODE_LAYOUT],
    "offsets": [o for _, o, _ in _airis.EPISODE_LAYOUT],
    "itemsize": _airis.EPISODE_BYTES,
})
assert tuple(_EPISODE_DTYPE.names) == EPISODE_FIELDS
_MODES = {m.name.lower(): m for m in AutoresetMode}


def _autoreset_mode(mode: Any) -> AutoresetMode:
    """``AutoresetMode.NEXT_STEP`` or its name in any case (``"next_step"``)."""
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str) and mode.lower() in _MODES:
        return _MODES[mode.lower()]
    raise ValueError(
        f"autoreset_mode = {mode!r}: expected AutoresetMode.NEXT_STEP, SAME_STEP or DISABLED "
        "(or its name)"
    )


def _seed(seed: Any, name: str = "seed") -> Optional[int]:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**64:
        raise ValueError(f"{name} = {seed!r}: expected an integer from 0 to 2**64 - 1, or None")
    return int(seed)


def _array(x: Any, name: str) -> np.ndarray:
    """``x`` as a numpy array (lists, scalars, CPU tensors), refused with its name otherwise."""
    if type(x) is np.ndarray:
        return x
    try:
        return np.asarray(x)
    except Exception as e:  # e.g. a ragged list, a CUDA tensor
        raise TypeError(f"{name}: {type(x).__name__} is not an array ({e})") from e


def _batch_of_one(x: Any, name: str, shape: tuple) -> np.ndarray:
    """One env's action entry as the batch of one that ``VecEnv.step`` takes; an entry of the
    wrong size is refused by name (the single-env wrappers: ``airis.Env``, the PettingZoo env)."""
    a = np.asarray(x)
    if a.size != int(np.prod(shape)):
        raise ValueError(f"{name}: shape {a.shape}, expected {shape[1:] or '()'}")
    return a.reshape(shape)


class _Closed:
    """What a closed env holds instead of its batch: any use says so, by name."""

    def __getattr__(self, name: str):
        raise RuntimeError("this airis.VecEnv is closed (close() was called): make a new one")

    def __getitem__(self, key: str):
        return self.__getattr__(key)


class VecEnv(_GymVectorEnv):
    """N environments of one config as a Gymnasium vector env.

    Args:
        num_envs: N.
        config: a TOML config path, or None for the embedded default (the paper's scenario).
        set: config overrides, ``{"scenario.e_mmax": 45000}``; refused exactly as the CLI's
            ``--set`` (a ``ValueError`` naming the key and value).
        backend: ``"cpu"``, ``"gpu"`` (any wgpu adapter, lavapipe included) or ``"auto"``.
        seed: seeds the action spaces' samplers (the dynamics themselves are deterministic).
        e_mmax, e_amax: per-env battery capacities [J] (arrays of N, or scalars).
        layouts: GN layouts, each a (K, 2) array [m]; ``layout_index`` (N,) picks each env's.
            With ``env_dist.enabled`` (in ``config`` or ``set``: MODEL.md §1.7) each env draws
            its layout, K and batteries instead, first at construction and again whenever its
            episode ends, from its own stream under ``seed``, exactly as ``airis train`` draws
            them (``reset()`` restarts the scenarios being flown); ``e_mmax``, ``e_amax`` and
            ``layouts`` then conflict and are refused.
        physical_actions: actions in physical units (v [m/s], azimuth [rad], p_t [W]) instead
            of the actors' [-1, 1] (MODEL.md §4.4).
        autoreset_mode: Gymnasium 1.x's ``AutoresetMode`` (or its name); default NEXT_STEP,
            as Gymnasium's own vector envs.
        action_head: how [-1, 1] actions become physical ones, as ``train.action_head`` of the
            Rust learners (src/learn/action_head.rs): ``"polar"`` (the paper: speed and
            heading), ``"xy"`` (each UAV's velocity as a vector, norm clipped to 1) or
            ``"gn_frame"`` (that vector in the linked GN's frame at the MUAV: (radial, tangential),
            flying to the GN is u_r = -1). Ignored with ``physical_actions``.
        features: what the observation shows, as ``train.features`` (src/learn/features.rs):
            ``"paper"`` (MODEL.md §4.3), ``"offset"`` (entries 2 and 5, the constant heights,
            replaced by the AUAV's offset from the MUAV in units of 10 m, clamped to ±4) or
            ``"gn_offset"`` (that offset in the GN frame) or ``"scenario"`` (gn_offset, the
            next GN of the tour, energies in 10 kJ: MODEL.md §6.1, for policies that fly many
            scenarios) or ``"scenario_clock"`` (scenario with the link clock, the share of the
            linked GN's N_u slots still to come, in entry 11; reads the backend's slot counters
            every step, a download on the GPU backend) or ``"scenario_frame"`` (scenario_clock
            with the next GN as its offset from the MUAV in the GN frame, in entries 3 and 4).
        copy: return copies (default, as Gymnasium's vector envs; a caller may keep them), or,
            with False, the simulator's buffers themselves, rewritten by the next step.

    Spaces: observation Box(12,) (MODEL.md §4.3); action Dict(option: Discrete(3)
    {0 CHARGE, 1 COMM, 2 TERM}, muav: Box(3,) (v_M, az_M, p_t), auav: Box(2,) (v_A, az_A)).
    ``option`` may also be (N, 1), and any integer dtype or floats with integer values;
    ``muav``/``auav`` float32 or float64. Reward: the agents' shared reward r (§4.1);
    ``infos["reward_option"]`` is the option reward r_ω (§4.2). Episodes always terminate (no
    time limit: every episode ends within ``max_episode_slots`` slots), so ``truncated`` is
    always False.

    Auto-reset (``metadata["autoreset_mode"]``), as ``gymnasium.vector.SyncVectorEnv``:

    - NEXT_STEP (default): the step that ends an episode returns its end state in ``obs``; the
      next step ignores that env's action and returns the first observation of the next
      episode with reward 0 and ``terminated`` False.
    - SAME_STEP: the step that ends an episode returns the next episode's first observation;
      the end state's is ``infos["final_obs"][i]`` (where ``infos["_final_obs"][i]``). Unlike
      SyncVectorEnv, ``final_obs`` is an (N, 12) float array, not an object array; rows
      outside the mask are 0 (``copy=False``: stale).
    - DISABLED: as NEXT_STEP, but the env waits for ``reset(options={"reset_mask": mask})``;
      stepping it before is refused.

    ``infos["airis_episode"][name][i]`` are the metrics of the episode that ended (where
    ``infos["_airis_episode"][i]``, on the step that returns ``terminated``); the other rows
    are 0 (as SyncVectorEnv's infos; ``copy=False``: stale).
    """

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
        autoreset_mode: Union[AutoresetMode, str] = AutoresetMode.NEXT_STEP,
        action_head: str = "polar",
        features: str = "paper",
        copy: bool = True,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: expected an integer >= 1")
        if num_envs >= 2**63:
            raise MemoryError(f"num_envs = {num_envs}: more environments than any memory holds")
        n = int(num_envs)
        mode = _autoreset_mode(autoreset_mode)
        seed = _seed(seed)
        for name, v in (("config", config), ("backend", backend), ("action_head", action_head),
                        ("features", features)):
            if not isinstance(v, str) and not (name == "config" and (v is None or hasattr(v, "__fspath__"))):
                raise TypeError(f"{name} = {v!r}: expected a string")
        if set is not None and not isinstance(set, Mapping):
            raise TypeError(f"set = {set!r}: expected a dict of 'section.key': value")
        lays = None
        if layouts is not None:
            if isinstance(layouts, np.ndarray) and layouts.ndim == 2:
                layouts = [layouts]
            try:
                lays = [np.ascontiguousarray(np.asarray(l, dtype=np.float64)) for l in layouts]
            except (TypeError, ValueError) as e:
                raise TypeError(f"layouts: expected a list of (K, 2) arrays of numbers ({e})") from e
            for j, l in enumerate(lays):
                if l.ndim != 2:
                    raise ValueError(f"layouts[{j}]: shape {l.shape}, expected (K, 2)")
        idx = None
        if layout_index is not None:
            idx = _array(layout_index, "layout_index")
            if idx.dtype.kind not in "iu":
                raise TypeError(f"layout_index: dtype {idx.dtype}, expected an integer dtype")
            if idx.dtype.kind == "u" and idx.size and idx.max() > np.iinfo(np.int64).max:
                raise ValueError(f"layout_index: {idx.max()} is not a layout index")
            idx = np.ascontiguousarray(idx, dtype=np.int64)
        if idx is not None and idx.shape != (n,):
            raise ValueError(f"layout_index: shape {idx.shape}, expected ({n},)")
        try:
            self._batch = _airis.Batch(
                n,
                config=None if config is None else str(config),
                sets=_sets(set),
                backend=backend,
                seed=0 if seed is None else seed,
                e_mmax=_per_env(e_mmax, n, "e_mmax"),
                e_amax=_per_env(e_amax, n, "e_amax"),
                layouts=lays,
                layout_index=idx,
                autoreset=mode.name.lower(),
                action_head=action_head,
                features=features,
            )
        except ValueError as e:
            # A config file that cannot be read or parsed is named by its path: say which
            # argument the path came from.
            if config is not None and str(e).startswith(str(config)):
                raise ValueError(f"config = {e}") from None
            raise
        self.num_envs = n
        self.metadata = {"autoreset_mode": mode}
        self.render_mode = None
        self.physical_actions = bool(physical_actions)
        self.copy = bool(copy)
        self.action_head, self.features = action_head, features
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
        self._views = v = self._batch.views()
        self._episode = {f: v["episode_" + f] for f in EPISODE_FIELDS}
        # The infos of every step: the same views, in a new dict each step (wrappers add keys).
        self._info = {
            "reward_option": v["reward_option"],
            "rate": v["rate"],
            "valid": v["valid"],
            "option": v["option"],
            "prev_option": v["prev_option"],
            "returning": v["returning"],
            EPISODE_KEY: self._episode,
            "_" + EPISODE_KEY: v["terminated"],
        }
        if mode == AutoresetMode.SAME_STEP:
            self._info.update({"final_obs": v["final_obs"], "_final_obs": v["terminated"]})
        if seed is not None:
            self.action_space.seed(seed)
            self.single_action_space.seed(seed)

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
        """Each env's E_Mmax [J] now (observation entries 8 and 10 are divided by it; with
        ``[env_dist]`` it changes whenever the env's episode ends)."""
        return self._batch.batteries()[0]

    @property
    def e_amax(self) -> np.ndarray:
        """Each env's E_Amax [J] now (observation entries 9 and 11 are divided by it)."""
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

    @property
    def autoreset_mode(self) -> AutoresetMode:
        return self.metadata["autoreset_mode"]

    # -- the Gymnasium vector API ----------------------------------------------------------
    def reset(self, *, seed: Optional[Union[int, Sequence[int]]] = None, options: Optional[dict] = None):
        """Every env to the start of an episode, or with ``options={"reset_mask": mask}`` (a
        bool array of N) those where ``mask`` is true. ``seed`` (an int, or one per env: the
        first is used) reseeds the action spaces."""
        if seed is not None:
            if np.ndim(seed) != 0:  # one per env (SyncVectorEnv's form): the first
                seeds = np.asarray(seed, dtype=object).ravel()
                if seeds.size == 0:
                    raise ValueError(f"seed = {seed!r}: an empty list of seeds")
                seed = seeds[0]
            s = _seed(seed, "seed")
            self.action_space.seed(s)
            self.single_action_space.seed(s)
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"options = {options!r}: expected a dict or None")
        mask = None if options is None else options.get("reset_mask")
        if mask is None:
            self._batch.reset()
        else:
            mask = _array(mask, "reset_mask")
            if mask.dtype != np.bool_:
                raise TypeError(f"reset_mask: dtype {mask.dtype}, expected bool")
            if mask.shape != (self.num_envs,):
                raise ValueError(f"reset_mask: shape {mask.shape}, expected ({self.num_envs},)")
            self._batch.reset_envs(np.ascontiguousarray(mask))
        obs = self._views["obs"]
        return (obs.copy() if self.copy else obs), {}

    def step(self, actions: Mapping[str, np.ndarray]):
        """One slot of every env; ``actions`` is a dict of batched arrays like ``action_space``
        samples. Returns (obs, reward, terminated, truncated, infos): new arrays (``copy=True``)
        or views of the simulator's buffers (``copy=False``). Non-finite action components are counted (``nonfinite`` in the
        episode metrics) and replaced by 0; they never reach the state. Refused actions
        (a ``TypeError`` / ``ValueError`` / ``KeyError`` naming the entry) change nothing."""
        try:
            opt, m, a = actions["option"], actions["muav"], actions["auav"]
            keys = actions.keys()
        except KeyError:
            missing = [k for k in ("option", "muav", "auav") if k not in actions]
            raise KeyError(f"actions: missing {', '.join(missing)} (expected option, muav, auav)") from None
        except (TypeError, IndexError, ValueError, AttributeError):
            raise TypeError(
                f"actions: {type(actions).__name__}, expected a dict with 'option', 'muav' and 'auav'"
            ) from None
        if len(keys) != 3:
            extra = sorted(map(str, set(keys) - {"option", "muav", "auav"}))
            raise KeyError(f"actions: unknown key {extra[0]!r} (expected option, muav, auav)")
        if not self.copy:
            self._batch.step(_array(opt, "option"), _array(m, "muav"), _array(a, "auav"),
                             self.physical_actions)
            v = self._views
            return v["obs"], v["reward"], v["terminated"], v["truncated"], dict(self._info)
        # New arrays, written by the Rust side straight from its buffers (memory that earlier
        # steps returned and Python dropped is reused, not paged in afresh).
        r = self._batch.step(_array(opt, "option"), _array(m, "muav"), _array(a, "auav"),
                             self.physical_actions, True)
        # The metrics: one record array (0 outside the mask), a field view of it per metric.
        rec = r[11].view(_EPISODE_DTYPE)[:, 0]
        info = {"reward_option": r[4], "rate": r[5], "valid": r[6], "option": r[7],
                "prev_option": r[8], "returning": r[9], "_" + EPISODE_KEY: r[10]}
        if len(r) > 12:
            info["final_obs"], info["_final_obs"] = r[12], r[13]
        info[EPISODE_KEY] = {f: rec[f] for f in EPISODE_FIELDS}
        return r[0], r[1], r[2], r[3], info

    def close_extras(self, **kwargs):
        # The simulator's memory goes now; a later step or reset is refused by name, not with
        # an AttributeError on None.
        self._batch = self._views = _Closed()

    def __repr__(self) -> str:
        if isinstance(self._batch, _Closed):
            return f"airis.VecEnv(num_envs={self.num_envs}, closed)"
        return f"airis.VecEnv(num_envs={self.num_envs}, backend={self.backend!r})"


# One env as a gymnasium.Env, and both under one Gymnasium id (gymnasium.make / make_vec).
from .single import ENV_ID, Env, register as _register  # noqa: E402

_register()
