"""A hand-written policy in NumPy over thousands of airis environments at once.

Both UAVs fly towards the linked GN (the observation carries its position), the MUAV transmits
at full power, the AUAV stays on the MUAV, and the option level turns to TERM once the
leftover energy after the return (observation entries 10 and 11, MODEL.md §3.5) runs low. It
shows the vector API end to end; it is much simpler than airis's heuristic
(`airis rollout`).

    python examples/numpy_policy.py --envs 4096
"""

import argparse
import time

import numpy as np

import airis

p = argparse.ArgumentParser()
p.add_argument("--envs", type=int, default=4096)
p.add_argument("--reserve", type=float, default=0.03, help="TERM when leftover energy / capacity < this")
p.add_argument("--backend", default="cpu")
args = p.parse_args()

N = args.envs
env = airis.VecEnv(N, backend=args.backend, physical_actions=True)
v_max, p_tmax = env._batch.action_scale
obs, _ = env.reset(seed=0)
done = np.zeros(N, bool)
throughput = np.zeros(N)
steps, start = 0, time.time()
while not done.all():
    xm, ym, xa, ya, xg, yg = (obs[:, k] * 100 for k in (0, 1, 3, 4, 6, 7))
    heading_m = np.arctan2(yg - ym, xg - xm)
    dist_m = np.hypot(xg - xm, yg - ym)
    heading_a = np.arctan2(ym - ya, xm - xa)  # the AUAV chases the MUAV
    dist_a = np.hypot(xm - xa, ym - ya)
    actions = {
        "option": np.where(np.minimum(obs[:, 10], obs[:, 11]) < args.reserve, airis.TERM, airis.COMM),
        "muav": np.stack([np.minimum(dist_m, v_max), heading_m, np.full(N, p_tmax)], 1).astype(np.float32),
        "auav": np.stack([np.minimum(dist_a, v_max), heading_a], 1).astype(np.float32),
    }
    obs, reward, term, trunc, infos = env.step(actions)
    first = term & ~done  # each env's first episode
    throughput[first] = infos["airis_episode"]["throughput"][first]
    done |= term
    steps += 1

print(f"{N} envs, first episodes done in {steps} slots ({N * steps / (time.time() - start):.3g} env-steps/s "
      f"incl. the policy): throughput mean {throughput.mean():.1f}, min {throughput.min():.1f}, "
      f"max {throughput.max():.1f} bit/Hz")
