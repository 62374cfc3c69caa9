"""What makes the backend's step slower after a NumPy policy (issue #28)? `Batch.step`
(same_step, copy=False, physical actions, N = 65536) timed alone, with pre-drawn actions, and
between the steps (outside the timer) one of:
  - nothing ("back to back");
  - side_by_side's random policy ("policy between"; what the benchmark does);
  - a sleep as long as the policy takes ("sleep between": the pause alone, no memory touched;
    rayon's threads and this one idle);
  - a busy wait in Python as long ("spin between": the pause with this thread busy, no memory);
  - a read of every cache line of a 64 MiB NumPy array ("cache sweep between": the caches
    evicted, no policy; about as long again).
    python backend_gap_cause.py [OUT.json]"""
import json, os, statistics, sys, time
from pathlib import Path
os.environ.setdefault("RAYON_NUM_THREADS", "2")
import numpy as np, airis
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "bench" / "peers"))
from model import Model
from step_numpy import random_policy
n, res = 65536, {}
big = np.ones(16 << 20, dtype=np.float32)  # 64 MiB, twice this machine's L3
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
    acts(); t0 = time.perf_counter()
    for _ in range(10):
        acts()
    pause = (time.perf_counter() - t0) / 10  # the policy's time, for the sleep and the spin
    def spin():
        t = time.perf_counter() + pause
        while time.perf_counter() < t:
            pass
    between = {"back to back": None, "policy between": None, "sleep between": lambda: time.sleep(pause),
               "spin between": spin, "cache sweep between": lambda: big[::16].sum()}
    pre = [acts() for _ in range(8)]
    b, t = env._batch, {k: [] for k in between}
    for r in range(4):
        for case, f in between.items():
            s = 0.0
            for k in range(30):
                a = acts() if case == "policy between" else pre[k % 8]
                if f is not None:
                    f()
                t0 = time.perf_counter(); b.step(*a, True); s += time.perf_counter() - t0
            t[case].append(s / 30 * 1e6)
    res[bits] = dict(t, policy_ms=pause * 1e3)
    print(bits, f"policy {pause * 1e3:.1f} ms", {k: f"{min(v):.0f}-{max(v):.0f} µs (median {statistics.median(v):.0f})" for k, v in t.items()})
if len(sys.argv) > 1:
    json.dump(dict(cpu=open("/proc/cpuinfo").read().split("model name")[1].split("\n")[0].strip(": "),
                   loadavg=os.getloadavg(), us_per_step=res), open(sys.argv[1], "w"), indent=1)
