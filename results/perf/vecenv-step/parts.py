"""Per-part µs per step of VecEnv.step at N = 65536 (both IRS modes, like for like and the
defaults), with a build whose lib.rs carries the timers of timers_patch.py (not the shipped
build): python parts.py TAG STEPS OUT.json; airis._airis.prof_report() gives the sums."""
import os, sys, time, json
os.environ.setdefault("RAYON_NUM_THREADS", "2")
for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(v, "1")
import numpy as np, airis
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "bench" / "peers"))
from model import Model
from step_numpy import random_policy
tag = sys.argv[1]; steps = int(sys.argv[2]); out = sys.argv[3]
n = 65536
res = {}
for bits in (0, 2):
    for case, kw in (("like for like", dict(autoreset_mode="same_step", copy=False)), ("defaults", {})):
        env = airis.VecEnv(n, set={"irs.phase_bits": bits}, physical_actions=True, seed=0, **kw)
        env.reset()
        m = Model.from_toml(env.config_toml); c = m.c; em0 = np.float32(m.e_mmax)
        rng = np.random.default_rng(1)
        def acts():
            u = rng.random((n, 6), dtype=np.float32)
            opt, act = random_policy(c, env._views["obs"][:, 8] * em0, u)
            return {"option": opt.astype(np.uint32), "muav": np.ascontiguousarray(act[:, :3]), "auav": np.ascontiguousarray(act[:, 3:])}
        for _ in range(20):
            env.step(acts())
        airis._airis.prof_report()
        tot = 0.0
        for _ in range(steps):
            d = acts()
            t = time.perf_counter(); r = env.step(d); tot += time.perf_counter() - t
            del r
        parts = dict(airis._airis.prof_report())
        parts = {k: v for k, v in parts.items() if k != "-"}
        parts["VecEnv.step (whole)"] = tot / steps * 1e6
        parts["Python around Batch.step"] = parts["VecEnv.step (whole)"] - sum(v for k, v in parts.items() if k != "VecEnv.step (whole)")
        res[f"{bits}-{case}"] = parts
json.dump(dict(tag=tag, loadavg=os.getloadavg(), parts=res), open(out, "w"), indent=1)
print(tag, os.getloadavg())
for k, p in res.items():
    print(k, " ".join(f"{a}={b:.0f}" for a, b in p.items()))
