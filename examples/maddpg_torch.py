"""MADDPG with a shared critic on airis.VecEnv, CleanRL-style, in one file.

Scenario P1 (no charging): the option is always COMM, the environment's safety rule ends the
task, and the two agents (MUAV: speed, heading, transmit power; AUAV: speed, heading) learn
continuous actions from the shared reward r (docs/MODEL.md §4.1). One centralised critic
Q(s, a_M, a_A) serves both actors, as in the paper's CT-MADDPG (both agents see the same state
and share the reward, so one critic is every agent's critic).

    pip install ./python torch
    python examples/maddpg_torch.py --steps 20000

This is a readable starting point, not airis's tuned recipe (`airis train`, docs/RESULTS.md).
"""

import argparse
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import airis

p = argparse.ArgumentParser()
p.add_argument("--steps", type=int, default=20000, help="total env steps (all envs together)")
p.add_argument("--num-envs", type=int, default=16)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--buffer-size", type=int, default=200_000)
p.add_argument("--batch-size", type=int, default=256)
p.add_argument("--learning-starts", type=int, default=2000, help="env steps of random actions first")
p.add_argument("--gamma", type=float, default=0.99)
p.add_argument("--tau", type=float, default=0.005)
p.add_argument("--lr", type=float, default=3e-4)
p.add_argument("--noise", type=float, default=0.2, help="Gaussian exploration noise (std, unit actions)")
p.add_argument("--hidden", type=int, default=128)
p.add_argument("--threads", type=int, default=2)
args = p.parse_args()

torch.manual_seed(args.seed)
torch.set_num_threads(args.threads)
rng = np.random.default_rng(args.seed)
N = args.num_envs
env = airis.VecEnv(N, set={"scenario.charging": False}, seed=args.seed, autoreset_mode="same_step")
OBS, ACT_M, ACT_A = 12, 3, 2


def mlp(i, o, out=None):
    layers = [nn.Linear(i, args.hidden), nn.ReLU(), nn.Linear(args.hidden, args.hidden), nn.ReLU(), nn.Linear(args.hidden, o)]
    return nn.Sequential(*layers, *([out] if out else []))


actor_m, actor_a = mlp(OBS, ACT_M, nn.Tanh()), mlp(OBS, ACT_A, nn.Tanh())
critic = mlp(OBS + ACT_M + ACT_A, 1)
targets = [mlp(OBS, ACT_M, nn.Tanh()), mlp(OBS, ACT_A, nn.Tanh()), mlp(OBS + ACT_M + ACT_A, 1)]
for t, o in zip(targets, (actor_m, actor_a, critic)):
    t.load_state_dict(o.state_dict())
t_actor_m, t_actor_a, t_critic = targets
actor_opt = torch.optim.Adam([*actor_m.parameters(), *actor_a.parameters()], lr=args.lr)
critic_opt = torch.optim.Adam(critic.parameters(), lr=args.lr)

# Replay: one row per env step. `next_obs` is the end state's observation where the episode
# ended (same-step auto-reset puts it in infos["final_obs"]).
cap = args.buffer_size
buf = {k: np.zeros((cap, w), np.float32) for k, w in
       [("obs", OBS), ("act", ACT_M + ACT_A), ("rew", 1), ("next_obs", OBS), ("done", 1)]}
size, ptr = 0, 0

obs, _ = env.reset(seed=args.seed)
comm = np.full(N, airis.COMM, np.uint32)
episodes, start = [], time.time()
for it in range(args.steps // N):
    step = it * N
    if step < args.learning_starts:
        act = rng.uniform(-1, 1, (N, ACT_M + ACT_A)).astype(np.float32)
    else:
        with torch.no_grad():
            o = torch.from_numpy(obs)
            act = torch.cat([actor_m(o), actor_a(o)], 1).numpy()
        act = np.clip(act + rng.normal(0, args.noise, act.shape), -1, 1).astype(np.float32)
    prev = obs.copy()  # `obs` is the env's buffer: the step overwrites it
    obs, rew, term, trunc, infos = env.step({"option": comm, "muav": act[:, :ACT_M], "auav": act[:, ACT_M:]})
    nxt = np.where(term[:, None], infos["final_obs"], obs)
    idx = (ptr + np.arange(N)) % cap
    for k, v in (("obs", prev), ("act", act), ("rew", rew[:, None]), ("next_obs", nxt), ("done", term[:, None])):
        buf[k][idx] = v
    ptr, size = (ptr + N) % cap, min(size + N, cap)
    for i in np.flatnonzero(term):
        episodes.append(float(infos["airis_episode"]["throughput"][i]))

    if step >= args.learning_starts:
        j = rng.integers(0, size, args.batch_size)
        b = {k: torch.from_numpy(v[j]) for k, v in buf.items()}
        with torch.no_grad():
            a2 = torch.cat([t_actor_m(b["next_obs"]), t_actor_a(b["next_obs"])], 1)
            y = b["rew"] + args.gamma * (1 - b["done"]) * t_critic(torch.cat([b["next_obs"], a2], 1))
        q_loss = F.mse_loss(critic(torch.cat([b["obs"], b["act"]], 1)), y)
        critic_opt.zero_grad()
        q_loss.backward()
        critic_opt.step()
        # Both actors ascend the one critic with the other agent's action from its own actor.
        a = torch.cat([actor_m(b["obs"]), actor_a(b["obs"])], 1)
        pi_loss = -critic(torch.cat([b["obs"], a], 1)).mean()
        actor_opt.zero_grad()
        pi_loss.backward()
        actor_opt.step()
        with torch.no_grad():
            for t, o in zip(targets, (actor_m, actor_a, critic)):
                for pt, po in zip(t.parameters(), o.parameters()):
                    pt.mul_(1 - args.tau).add_(args.tau * po)

    if (it + 1) % max(1, 2000 // N) == 0 and episodes:
        print(f"step {step + N:>7}  episodes {len(episodes):>5}  throughput (last 20) "
              f"{np.mean(episodes[-20:]):8.1f} bit/Hz  {time.time() - start:6.1f} s", flush=True)

print(f"done: {args.steps // N * N} env steps, {len(episodes)} episodes, mean throughput of the "
      f"last 20: {np.mean(episodes[-20:]) if episodes else float('nan'):.1f} bit/Hz, {time.time() - start:.1f} s")
