"""Where the time of one `airis.VecEnv.step` goes, in µs per step (issue #28's speed item).

    nice -n 5 python bench/peers/profile_vecenv_step.py [--envs 65536] [--bits 0,2]
                                                         [--steps 40] [--rounds 5] [--json OUT]

For each IRS mode and each VecEnv configuration (like for like with the Rust batch:
`autoreset_mode="same_step", copy=False`; the defaults: NEXT_STEP and copies; the defaults with
the actors' [-1, 1] actions, `physical_actions=False`), it times, interleaved over `--rounds`
rounds of `--steps` steps each (the median over rounds is reported):

- `VecEnv.step`: the whole call, as `side_by_side.py` times it;
- `Batch.step (no copies)`: the Rust call alone, without copies (options and actions read,
  action head, the backend's step with the GIL released, the autoreset bookkeeping);
- `wrapper`: the difference, i.e. the Python around it (the dict parse, `_array`, the infos
  dict) and the copies (made in Python before this change, in Rust since);
- the returned bytes (what `copy=True` hands out: Gymnasium's copy semantics) and the time
  of `np.copyto` of those arrays into arrays that stay resident (the memcpy alone, one
  thread, no allocation and no page faults).

The actions are drawn as `side_by_side.py` draws them (the random policy, outside the timers).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
os.environ.setdefault("RAYON_NUM_THREADS", "2")

import numpy as np  # noqa: E402

sys.path.insert(0, str(HERE))
from model import Model  # noqa: E402
from step_numpy import random_policy  # noqa: E402


def _returned_arrays(out):
    """The memory a step returned (obs, reward, terminated, truncated, infos): each array's
    own, or the array it views (the episode metrics are field views of one record array)."""
    got = list(out[:4])
    for v in out[4].values():
        got += list(v.values()) if isinstance(v, dict) else [v]
    bases = {}
    for a in got:
        while isinstance(a.base, np.ndarray):
            a = a.base
        bases[id(a)] = a
    return list(bases.values())


class Case:
    def __init__(self, name, n, bits, physical, **kw):
        import airis
        self.name, self.n, self.physical = name, n, physical
        self.env = airis.VecEnv(n, set={"irs.phase_bits": bits}, physical_actions=physical,
                                seed=0, **kw)
        self.env.reset()
        m = Model.from_toml(self.env.config_toml)
        self.c, self.e_mmax = m.c, np.float32(m.e_mmax)
        self.rng = np.random.default_rng(1)
        out = self.env.step(self.actions())
        arrays = _returned_arrays(out) if self.env.copy else []
        self.bytes = sum(a.nbytes for a in arrays)
        self.sinks = [np.empty_like(a) for a in arrays]
        self.t = {"VecEnv.step": [], "Batch.step (no copies)": [], "memcpy of the returned bytes": []}

    def actions(self):
        u = self.rng.random((self.n, 6), dtype=np.float32)
        em = self.env._views["obs"][:, 8] * self.e_mmax
        opt, act = random_policy(self.c, em, u)
        if not self.physical:  # the same actions as the actors' [-1, 1] outputs
            act = 2.0 * u[:, 1:] - 1.0
        return {"option": opt.astype(np.uint32), "muav": np.ascontiguousarray(act[:, :3]),
                "auav": np.ascontiguousarray(act[:, 3:])}

    def round(self, steps):
        env, b = self.env, self.env._batch
        full = raw = cp = 0.0
        for _ in range(steps):
            d = self.actions()
            t = time.perf_counter()
            out = env.step(d)
            full += time.perf_counter() - t
            if self.env.copy:
                arrays = _returned_arrays(out)
                t = time.perf_counter()
                for s, a in zip(self.sinks, arrays):
                    np.copyto(s, a)
                cp += time.perf_counter() - t
            del out
            d = self.actions()
            t = time.perf_counter()
            b.step(d["option"], d["muav"], d["auav"], self.physical)
            raw += time.perf_counter() - t
        us = 1e6 / steps
        self.t["VecEnv.step"].append(full * us)
        self.t["Batch.step (no copies)"].append(raw * us)
        self.t["memcpy of the returned bytes"].append(cp * us)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=65536)
    ap.add_argument("--bits", default="0,2")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    rows = []
    for bits in [int(x) for x in a.bits.split(",")]:
        cases = [
            Case("like for like (same_step, copy=False)", a.envs, bits, True,
                 autoreset_mode="same_step", copy=False),
            Case("defaults (next_step, copies)", a.envs, bits, True),
            Case("defaults, physical_actions=False", a.envs, bits, False),
        ]
        for _ in range(a.rounds):
            for c in cases:
                c.round(a.steps)
        for c in cases:
            med = {k: statistics.median(v) for k, v in c.t.items()}
            med["wrapper"] = med["VecEnv.step"] - med["Batch.step (no copies)"]
            rows.append(dict(envs=a.envs, irs_bits=bits, case=c.name, returned_bytes=c.bytes,
                             us_per_step=med, all=c.t))
            irs = "closed form" if bits == 0 else f"{bits}-bit"
            print(f"{irs:11} | {c.name:40} | VecEnv.step {med['VecEnv.step']:7.0f} µs | "
                  f"Batch.step {med['Batch.step (no copies)']:7.0f} µs | wrapper {med['wrapper']:6.0f} µs | "
                  f"returned {c.bytes / 2**20:5.2f} MiB, memcpy {med['memcpy of the returned bytes']:5.0f} µs",
                  flush=True)
    if a.json:
        a.json.write_text(json.dumps(dict(loadavg=os.getloadavg(), rows=rows), indent=1))


if __name__ == "__main__":
    main()
