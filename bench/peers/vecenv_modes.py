"""What `airis.VecEnv.step` costs in each of its modes, from Python, interleaved step by step so
that a change in the machine's load hits every row alike:

    python bench/peers/vecenv_modes.py [--envs 65536] [--steps 300] [--threads 2]

Rows: the pyo3 batch's own step (`VecEnv._batch.step`: the action arrays into the step's input,
the Rust step, the flags) and `VecEnv.step` in SAME_STEP / NEXT_STEP, with and without copies,
in P2 and P1. Random actions (uint32 options, float32 actors) drawn once; each env its own
battery (E_Mmax ~ U[30, 45] kJ), and `--warmup` steps untimed, so that episodes end at different
steps (in NEXT_STEP, some envs start their next episode in every step); time inside the call
only; the median per step."""

import argparse
import os
import time

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("--envs", type=int, default=65536)
ap.add_argument("--steps", type=int, default=300)
ap.add_argument("--threads", type=int, default=2)
ap.add_argument("--warmup", type=int, default=300)
args = ap.parse_args()
os.environ.setdefault("RAYON_NUM_THREADS", str(args.threads))

import numpy as np  # noqa: E402

import airis  # noqa: E402

n = args.envs
rng = np.random.default_rng(0)
acts = [{"option": rng.integers(0, 2, n).astype(np.uint32),
         "muav": rng.uniform(-1, 1, (n, 3)).astype(np.float32),
         "auav": rng.uniform(-1, 1, (n, 2)).astype(np.float32)} for _ in range(4)]
em = rng.uniform(30000, 45000, n)
P1 = {"set": {"scenario.charging": False}, "e_mmax": em}
P2 = {"e_mmax": em}
rows = {
    "VecEnv._batch.step (P2)": airis.VecEnv(n, autoreset_mode="same_step", copy=False, **P2),
    "same_step, copy=False (P2)": airis.VecEnv(n, autoreset_mode="same_step", copy=False, **P2),
    "next_step, copy=False (P2)": airis.VecEnv(n, copy=False, **P2),
    "same_step, copy=True (P2)": airis.VecEnv(n, autoreset_mode="same_step", **P2),
    "next_step, copy=True (P2, the defaults)": airis.VecEnv(n, **P2),
    "same_step, copy=False (P1)": airis.VecEnv(n, autoreset_mode="same_step", copy=False, **P1),
    "next_step, copy=False (P1)": airis.VecEnv(n, copy=False, **P1),
}
for e in rows.values():
    e.reset()
times = {k: [] for k in rows}
ends = {k: 0 for k in rows}
for t in range(-args.warmup, args.steps):
    a = acts[t % len(acts)]
    for k, e in rows.items():
        t0 = time.perf_counter()
        if k.startswith("VecEnv._batch"):
            e._batch.step(a["option"], a["muav"], a["auav"], False)
            term = e._views["terminated"]
        else:
            term = e.step(a)[2]
        if t >= 0:
            times[k].append(time.perf_counter() - t0)
            ends[k] += int(term.sum())
base = np.median(times["VecEnv._batch.step (P2)"])
print(f"N = {n}, {os.environ['RAYON_NUM_THREADS']} threads, median of {args.steps} steps each, "
      f"load average {os.getloadavg()[0]:.1f}")
print("| row | ms per step | env-steps/s | the pyo3 step ÷ row | episode ends per step |")
print("|---|---:|---:|---:|---:|")
for k, v in times.items():
    m = np.median(v)
    print(f"| {k} | {m * 1e3:.2f} | {n / m:.3e} | {base / m:.2f} | {ends[k] / args.steps:.0f} |")
