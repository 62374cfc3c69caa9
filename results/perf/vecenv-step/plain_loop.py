"""A plain loop of VecEnv.step at N = 65536 over eight pre-made action dicts (nothing else
allocates between steps): python plain_loop.py ll|def STEPS, under `perf stat -e page-faults`.
ll = same_step, copy=False; def = the defaults."""
import os, sys, time
os.environ.setdefault("RAYON_NUM_THREADS", "2")
import numpy as np, airis
mode = sys.argv[1]; steps = int(sys.argv[2])
kw = dict(autoreset_mode="same_step", copy=False) if mode == "ll" else {}
n = 65536
env = airis.VecEnv(n, physical_actions=True, seed=0, **kw); env.reset()
rng = np.random.default_rng(1)
acts = []
for _ in range(8):
    u = rng.random((n, 6), dtype=np.float32)
    acts.append({"option": (u[:, 0] < 0.5).astype(np.uint32), "muav": np.ascontiguousarray(u[:, 1:4] * [10, 3, 1], dtype=np.float32), "auav": np.ascontiguousarray(u[:, 4:] * [10, 3], dtype=np.float32)})
for i in range(5): env.step(acts[i % 8])
t = time.perf_counter()
for i in range(steps): env.step(acts[i % 8])
print(mode, (time.perf_counter() - t) / steps * 1e6, "us/step")
