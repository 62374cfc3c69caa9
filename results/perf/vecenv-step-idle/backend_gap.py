"""Is the backend's step slower after a NumPy policy? `Batch.step` (same_step, copy=False,
physical actions) back to back with pre-drawn actions, against the same with side_by_side's
random policy drawn between the steps (outside the timer): python backend_gap.py [OUT.json]"""
import json, os, statistics, sys, time
from pathlib import Path
os.environ.setdefault("RAYON_NUM_THREADS", "2")
import numpy as np, airis
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "bench" / "peers"))
from model import Model
from step_numpy import random_policy
n, res = 65536, {}
for bits in (0, 2):
    env = airis.VecEnv(n, set={"irs.phase_bits": bits}, physical_actions=True, seed=0,
                       autoreset_mode="same_step", copy=False)
    env.reset()
    m = Model.from_toml(env.config_toml); em0 = np.float32(m.e_mmax)
    rng = np.random.default_rng(1)
    def acts():
        u = rng.random((n, 6), dtype=np.float32)
        opt, act = random_policy(m.c, env._views["obs"][:, 8] * em0, u)
        return (opt.astype(np.uint32), np.ascontiguousarray(act[:, :3]), np.ascontiguousarray(act[:, 3:]))
    pre = [acts() for _ in range(8)]
    b, t = env._batch, {"back to back": [], "policy between": []}
    for r in range(4):
        for case in t:
            s = 0.0
            for k in range(30):
                a = acts() if case == "policy between" else pre[k % 8]
                t0 = time.perf_counter(); b.step(*a, True); s += time.perf_counter() - t0
            t[case].append(s / 30 * 1e6)
    res[bits] = t
    print(bits, {k: f"{min(v):.0f}-{max(v):.0f} µs (median {statistics.median(v):.0f})" for k, v in t.items()})
if len(sys.argv) > 1:
    json.dump(dict(loadavg=os.getloadavg(), us_per_step=res), open(sys.argv[1], "w"), indent=1)
