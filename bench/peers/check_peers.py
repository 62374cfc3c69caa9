"""Correctness of the peers: airis.VecEnv and the NumPy and JAX ports driven with identical
physical actions and options, slot by slot, compared output by output.

    python bench/peers/check_peers.py [--envs 256] [--slots 200] [--no-jax] [--json OUT]
    pytest bench/peers/test_peers.py

Scenarios: P2 (default), P1 (`scenario.charging = false`), P2 with the 2-bit IRS
(`irs.phase_bits = 2`). The inputs are airis's random policy (src/policy/random.rs, with the
TERM mask read from airis's observation) plus stress: 1 % of the action rows get a NaN or an
infinity (sanitised and counted). Options >= 3 (COMM in P2) are not sent: VecEnv refuses them.

Tolerances: obs rtol 1e-4 (atol 1e-6, positions near 0), rewards rtol 1e-4 (atol 1e-4), done,
valid and executed option exact, episode metrics of finished envs (counts exact, energies and
throughput rtol 1e-4). The ports use NumPy's / XLA's transcendental functions, not airis's
polynomials, so values differ in the last bits; where such a difference flips a threshold
(border, coverage, meet, crash, P1 safety, IRS phase rounding) an env can differ for good. Such
an env is counted as diverged at its first differing slot and left out from then on; a slot-local
difference (a reward or rate only) is counted as a mismatch event. A correct port diverges in a
handful of envs at most; `check` fails above `max_diverged_frac` (2 %) or `max_event_frac`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from model import Model, EPISODE_FIELDS, TERM  # noqa: E402
from step_numpy import NumpyEnv, random_policy  # noqa: E402

SCENARIOS = {
    "P2": {},
    "P1": {"scenario.charging": False},
    "P2-2bit": {"irs.phase_bits": 2},
}
_COUNTS = ("n_tau", "charges", "crashed", "cross_border", "invalid", "nonfinite")


class JaxAdapter:
    """The JAX port stepped one slot at a time (jit of one step), outputs as numpy."""

    def __init__(self, model: Model, n: int):
        import jax
        from step_jax import JaxPort
        self.port = JaxPort(model)
        self.p = self.port.params(n)
        self.s = self.port.initial(self.p)
        self.out = self.port.empty_out(self.p, self.s)
        self._step = jax.jit(self.port.step)

    def step(self, opt, act):
        self.s, self.out = self._step(self.p, self.s, self.out, opt.astype(np.int32), act)
        o = self.out
        return dict(obs=np.asarray(o.obs), final_obs=np.asarray(o.final_obs),
                    reward=np.asarray(o.reward), reward_option=np.asarray(o.reward_option),
                    rate=np.asarray(o.rate), done=np.asarray(o.done), valid=np.asarray(o.valid),
                    option=np.asarray(o.option),
                    episode={f: np.asarray(v) for f, v in zip(EPISODE_FIELDS, o.episode)})


class NumpyAdapter:
    def __init__(self, model: Model, n: int):
        self.env = NumpyEnv(model, n)

    def step(self, opt, act):
        e = self.env
        e.step(opt, act)
        return dict(obs=e.obs, final_obs=e.final_obs, reward=e.reward,
                    reward_option=e.reward_option, rate=e.rate, done=e.done, valid=e.valid,
                    option=e.option, episode=e.episode)


def _close(a, b, rtol, atol):
    return np.abs(a - b) <= atol + rtol * np.abs(b)


def _rel(a, b, floor):
    return np.abs(a.astype(np.float64) - b) / np.maximum(np.abs(b.astype(np.float64)), floor)


def check(scenario: str = "P2", envs: int = 256, slots: int = 200, ports=("numpy", "jax"),
          seed: int = 0) -> dict:
    import airis
    sets = SCENARIOS[scenario]
    env = airis.VecEnv(envs, set=sets, physical_actions=True, seed=seed, autoreset_mode="same_step")
    model = Model.from_toml(env.config_toml)  # exactly the config airis resolved
    adapters = {}
    for name in ports:
        adapters[name] = NumpyAdapter(model, envs) if name == "numpy" else JaxAdapter(model, envs)
    obs_a, _ = env.reset()
    rng = np.random.default_rng(seed)
    res = {name: dict(diverged=np.zeros(envs, bool), first_div=[], events=0, compared=0,
                      max_rel_obs=0.0, max_rel_reward=0.0, max_rel_reward_option=0.0,
                      max_rel_rate=0.0, max_rel_episode=0.0, episodes=0, div_reasons={})
           for name in adapters}
    for name, ad in adapters.items():  # the initial observations agree
        o0 = ad.env.obs if name == "numpy" else np.asarray(ad.out.obs)
        assert np.allclose(o0, obs_a, rtol=1e-6, atol=1e-7), f"{name}: initial observation"
    options_seen = np.zeros(3, np.int64)
    for t in range(slots):
        u = rng.random((envs, 6), dtype=np.float32)
        em_a = obs_a[:, 8] * np.float32(model.e_mmax)  # airis's own state, through its obs
        opt, act = random_policy(model.c, em_a, u)
        # Stress: non-finite actions. (Options >= 3 would test "read as COMM", but VecEnv
        # refuses them with a ValueError, so they cannot be compared.)
        opt = opt.astype(np.uint32)
        bad = np.flatnonzero(rng.random(envs) < 0.01)
        act[bad, rng.integers(0, 5, bad.size)] = rng.choice(
            np.array([np.nan, np.inf, -np.inf], np.float32), bad.size)
        obs_a, rew_a, term_a, _, info = env.step({"option": opt, "muav": act[:, :3].copy(),
                                                  "auav": act[:, 3:].copy()})
        ref = dict(obs=obs_a, final_obs=info["final_obs"], reward=rew_a,
                   reward_option=info["reward_option"], rate=info["rate"],
                   done=term_a.astype(bool), valid=info["valid"].astype(bool),
                   option=info["option"].astype(np.int64), episode=info["airis_episode"])
        options_seen += np.bincount(np.minimum(ref["option"], TERM), minlength=3)
        for name, ad in adapters.items():
            got = ad.step(opt, act)
            r = res[name]
            live = ~r["diverged"]
            # State-carrying outputs: a difference here persists (diverged env).
            obs_ok = _close(got["obs"], ref["obs"], 1e-4, 1e-6).all(axis=1)
            done_ok = got["done"] == ref["done"]
            opt_ok = got["option"] == ref["option"]
            fo_ok = ~ref["done"] | _close(got["final_obs"], ref["final_obs"], 1e-4, 1e-6).all(1)
            ep_ok = np.ones(envs, bool)
            for f in EPISODE_FIELDS:
                a, b = np.asarray(got["episode"][f]), np.asarray(ref["episode"][f])
                ok = (a == b) if f in _COUNTS else _close(a, b, 1e-4, 1e-3)
                ep_ok &= ~ref["done"] | ok
            state_ok = obs_ok & done_ok & opt_ok & fo_ok & ep_ok
            newly = live & ~state_ok
            for i in np.flatnonzero(newly):
                why = ("done" if not done_ok[i] else "option" if not opt_ok[i] else
                       "final_obs" if not fo_ok[i] else "episode" if not ep_ok[i] else "obs")
                r["div_reasons"][why] = r["div_reasons"].get(why, 0) + 1
                r["first_div"].append((int(t), int(i), why))
            r["diverged"] |= newly
            live = live & state_ok
            # Slot-local outputs: a difference is one event.
            rew_ok = _close(got["reward"], ref["reward"], 1e-4, 1e-4)
            rwo_ok = _close(got["reward_option"], ref["reward_option"], 1e-4, 1e-4)
            rate_ok = _close(got["rate"], ref["rate"], 1e-4, 1e-5)
            val_ok = got["valid"] == ref["valid"]
            r["events"] += int((live & ~(rew_ok & rwo_ok & rate_ok & val_ok)).sum())
            r["compared"] += int(live.sum())
            ok = live & rew_ok & rwo_ok & rate_ok & val_ok
            if ok.any():
                r["max_rel_obs"] = max(r["max_rel_obs"], float(
                    _rel(got["obs"][ok], ref["obs"][ok], 1e-2).max()))
                for k in ("reward", "reward_option", "rate"):
                    r["max_rel_" + k] = max(r["max_rel_" + k], float(
                        _rel(got[k][ok], ref[k][ok], 1e-2).max()))
            dl = live & ref["done"]
            r["episodes"] += int(dl.sum())
            if dl.any():
                for f in ("e_m", "e_a", "throughput"):
                    r["max_rel_episode"] = max(r["max_rel_episode"], float(_rel(
                        np.asarray(got["episode"][f])[dl], ref["episode"][f][dl], 1.0).max()))
    out = {"scenario": scenario, "set": sets, "envs": envs, "slots": slots,
           "executed_option_mix": (options_seen / options_seen.sum()).round(3).tolist()}
    for name, r in res.items():
        out[name] = dict(
            diverged_envs=int(r["diverged"].sum()), diverged_reasons=r["div_reasons"],
            first_divergences=r["first_div"][:5], mismatch_events=r["events"],
            compared_env_slots=r["compared"], episodes_compared=r["episodes"],
            max_rel_obs=r["max_rel_obs"], max_rel_reward=r["max_rel_reward"],
            max_rel_reward_option=r["max_rel_reward_option"], max_rel_rate=r["max_rel_rate"],
            max_rel_episode=r["max_rel_episode"])
    return out


def verdict(r: dict, max_diverged_frac=0.02, max_event_frac=0.005) -> list[str]:
    """Problems found in a check() result (empty: the ports agree)."""
    bad = []
    for name in ("numpy", "jax"):
        if name not in r:
            continue
        x = r[name]
        if x["diverged_envs"] > max_diverged_frac * r["envs"]:
            bad.append(f"{r['scenario']} {name}: {x['diverged_envs']} of {r['envs']} envs diverged")
        if x["mismatch_events"] > max_event_frac * max(x["compared_env_slots"], 1):
            bad.append(f"{r['scenario']} {name}: {x['mismatch_events']} mismatch events")
        if x["episodes_compared"] == 0:
            bad.append(f"{r['scenario']} {name}: no finished episode compared")
    return bad


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=256)
    ap.add_argument("--slots", type=int, default=200)
    ap.add_argument("--p1-slots", type=int, default=400,
                    help="P1 episodes end by the safety rule after ~200 slots: run longer")
    ap.add_argument("--scenarios", default="P2,P1,P2-2bit")
    ap.add_argument("--no-jax", action="store_true")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    ports = ("numpy",) if a.no_jax else ("numpy", "jax")
    results, problems = [], []
    for sc in a.scenarios.split(","):
        r = check(sc, a.envs, a.p1_slots if sc == "P1" else a.slots, ports)
        results.append(r)
        problems += verdict(r)
        print(json.dumps(r, indent=1))
    if a.json:
        a.json.write_text(json.dumps(results, indent=1))
    print("FAIL:\n  " + "\n  ".join(problems) if problems else "OK: the ports agree with airis")
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
