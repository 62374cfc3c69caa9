"""CT-MADDPG (one actor per UAV, a centralised twin critic) on airis.VecEnv in PyTorch,
CleanRL-style in one file: pure RL (no teacher, no heuristic, no demonstrations), learning to
fly P1's tour from the shared reward alone.

    pip install ./python torch matplotlib
    python examples/ct_maddpg_torch.py --minutes 20 --plot results/python-example/curve.png

The recipe is the first stage of airis's own pure-RL recipe (configs/pure.toml and
`airis train --algo ct-maddpg`, docs/RESULTS.md), here in PyTorch over the env's options:

- scenario P1 (`scenario.charging = false`): the option is always COMM and the env's safety rule
  ends the task; the two agents (MUAV: velocity and transmit power, AUAV: velocity) learn
  continuous actions from the shared reward r (docs/MODEL.md §4.1);
- `VecEnv(action_head="gn_frame")`: each UAV's velocity as a vector in the linked GN's frame
  (flying to the GN is u_r = -1, circling it a constant u_t), and `features="gn_offset"`: the
  observation's two constant height entries carry the AUAV's offset from the MUAV in that frame;
- 32 envs, each exploring with Gaussian noise at its own fixed level s·0.15, s ~ U[0.2, 1];
  3-step returns, γ = 0.95, rewards ×0.01, τ = 0.001, Adam 1e-3, batch 256, 0.25 updates per env
  step after 20000 random steps; two critics with LayerNorm, the TD target from the smaller.

Every `--eval-every` finished episodes the greedy policy (no noise) flies one episode on its own
env; its throughput [bit/Hz] is the learning curve. Episodes are deterministic, so one greedy
episode is the policy's exact score.
"""

import argparse
import csv
import os
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import airis

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("--minutes", type=float, default=20.0, help="wall-clock budget of the training")
p.add_argument("--steps", type=int, default=10**9, help="env steps at most (all envs together)")
p.add_argument("--stop-at", type=float, default=None, help="stop at the first greedy score >= this")
p.add_argument("--num-envs", type=int, default=32)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--buffer-size", type=int, default=200_000)
p.add_argument("--batch-size", type=int, default=256)
p.add_argument("--learning-starts", type=int, default=20_000, help="env steps of random actions first")
p.add_argument("--utd", type=float, default=0.25, help="gradient updates per env step")
p.add_argument("--n-step", type=int, default=3)
p.add_argument("--gamma", type=float, default=0.95)
p.add_argument("--tau", type=float, default=0.001)
p.add_argument("--lr", type=float, default=1e-3)
p.add_argument("--reward-scale", type=float, default=0.01)
p.add_argument("--sigma", type=float, default=0.15, help="exploration noise std (unit actions)")
p.add_argument("--hidden", type=int, default=128)
p.add_argument("--eval-every", type=int, default=25, help="finished episodes between greedy evaluations")
p.add_argument("--threads", type=int, default=1, help="torch threads")
p.add_argument("--csv", default=None, help="write the learning curve here")
p.add_argument("--plot", default=None, help="plot the learning curve to this PNG (needs matplotlib)")
args = p.parse_args()

torch.manual_seed(args.seed)
torch.set_num_threads(args.threads)
rng = np.random.default_rng(args.seed)
N, OBS, ACT_M, ACT_A = args.num_envs, airis.OBS_DIM, 3, 2
ENV_KW = dict(set={"scenario.charging": False}, action_head="gn_frame", features="gn_offset")
# Gymnasium's default NEXT_STEP autoreset: the step after an episode's end is its reset.
envs = gym.wrappers.vector.RecordEpisodeStatistics(airis.VecEnv(N, seed=args.seed, **ENV_KW))
greedy_env = airis.VecEnv(1, **ENV_KW)


def mlp(i, o, layer_norm=False, out=None):
    norm = (lambda: nn.LayerNorm(args.hidden)) if layer_norm else nn.Identity
    return nn.Sequential(nn.Linear(i, args.hidden), norm(), nn.ReLU(),
                         nn.Linear(args.hidden, args.hidden), norm(), nn.ReLU(),
                         nn.Linear(args.hidden, o), *([out] if out else []))


class Actors(nn.Module):
    def __init__(self):
        super().__init__()
        self.m, self.a = mlp(OBS, ACT_M, out=nn.Tanh()), mlp(OBS, ACT_A, out=nn.Tanh())

    def forward(self, o):
        return torch.cat([self.m(o), self.a(o)], 1)


class TwinCritic(nn.Module):
    def __init__(self):
        super().__init__()
        self.q1, self.q2 = (mlp(OBS + ACT_M + ACT_A, 1, layer_norm=True) for _ in range(2))

    def forward(self, o, a):
        x = torch.cat([o, a], 1)
        return self.q1(x), self.q2(x)


actor, critic = Actors(), TwinCritic()
actor_t, critic_t = Actors(), TwinCritic()
actor_t.load_state_dict(actor.state_dict())
critic_t.load_state_dict(critic.state_dict())
actor_opt = torch.optim.Adam(actor.parameters(), lr=args.lr, fused=True)
critic_opt = torch.optim.Adam(critic.parameters(), lr=args.lr, fused=True)
online = [*actor.parameters(), *critic.parameters()]
target = [*actor_t.parameters(), *critic_t.parameters()]

# Replay of n-step rows: (o, a, R = Σ γ^k r_k, o', done, γ^k).
cap = args.buffer_size
buf = {k: torch.zeros((cap, w)) for k, w in
       [("o", OBS), ("a", ACT_M + ACT_A), ("R", 1), ("o2", OBS), ("done", 1), ("disc", 1)]}
size, ptr = 0, 0


def store(**rows):
    global size, ptr
    k = len(rows["o"])
    idx = (ptr + np.arange(k)) % cap
    for name, v in rows.items():
        buf[name][idx] = torch.as_tensor(np.asarray(v, np.float32).reshape(k, -1))
    ptr, size = (ptr + k) % cap, min(size + k, cap)


# The last n steps of every env, oldest first, and how many of them belong to its episode.
n = args.n_step
win_o, win_a, win_r = np.zeros((n, N, OBS), np.float32), np.zeros((n, N, 5), np.float32), np.zeros((n, N))
win_len = np.zeros(N, int)


def add_transitions(o, a, r, o2, term, live):
    """Slides each live env's window and writes its n-step rows; an ended episode writes the
    rows of every start left in its window, with done = 1."""
    global win_len
    for w, x in ((win_o, o), (win_a, a), (win_r, r)):
        w[:-1, live] = w[1:, live]
        w[-1, live] = x[live]
    win_len = np.where(live, np.minimum(win_len + 1, n), win_len)
    full = live & ~term & (win_len == n)
    if full.any():
        R = sum(args.gamma ** k * win_r[k, full] for k in range(n))
        store(o=win_o[0, full], a=win_a[0, full], R=R, o2=o2[full], done=np.zeros(full.sum()),
              disc=np.full(full.sum(), args.gamma ** n))
    ended = live & term
    for j in range(n):  # starts j = 0 (oldest) .. n - 1 (this step)
        e = ended & (win_len >= n - j)
        if e.any():
            R = sum(args.gamma ** (k - j) * win_r[k, e] for k in range(j, n))
            store(o=win_o[j, e], a=win_a[j, e], R=R, o2=o2[e], done=np.ones(e.sum()),
                  disc=np.full(e.sum(), args.gamma ** (n - j)))
    win_len = np.where(ended, 0, win_len)


def update():
    j = torch.randint(0, size, (args.batch_size,))
    o, a, R, o2, done, disc = (buf[k][j] for k in ("o", "a", "R", "o2", "done", "disc"))
    with torch.no_grad():
        q1t, q2t = critic_t(o2, actor_t(o2))
        y = args.reward_scale * R + disc * (1 - done) * torch.min(q1t, q2t)
    q1, q2 = critic(o, a)
    critic_opt.zero_grad(set_to_none=True)
    (F.mse_loss(q1, y) + F.mse_loss(q2, y)).backward()
    critic_opt.step()
    actor_opt.zero_grad(set_to_none=True)
    (-critic.q1(torch.cat([o, actor(o)], 1)).mean()).backward()
    actor_opt.step()
    with torch.no_grad():
        torch._foreach_lerp_(target, online, args.tau)


def greedy_score():
    """One greedy episode on its own env: (throughput [bit/Hz], crashed, slots)."""
    o, _ = greedy_env.reset()
    comm = np.full(1, airis.COMM)
    for _ in range(greedy_env.max_episode_slots):
        with torch.no_grad():
            u = actor(torch.from_numpy(o)).numpy()
        o, _, term, _, infos = greedy_env.step({"option": comm, "muav": u[:, :3], "auav": u[:, 3:]})
        if term[0]:
            ep = infos["airis_episode"]
            return float(ep["throughput"][0]), bool(ep["crashed"][0]), int(ep["n_tau"][0])
    raise RuntimeError("a greedy episode ran past max_episode_slots")


level = args.sigma * rng.uniform(0.2, 1.0, (N, 1)).astype(np.float32)  # each env's own noise
comm = np.full(N, airis.COMM)
obs, _ = envs.reset(seed=args.seed)
after_end = np.zeros(N, bool)  # NEXT_STEP: this step resets these envs; not a transition
curve, train_tp = [], []
episodes, next_eval, owed, step, start = 0, args.eval_every, 0.0, 0, time.time()
best = (-np.inf, None)
first_hit = None
print(f"airis {airis.__version__}, {envs.unwrapped.backend}, torch {torch.__version__} "
      f"({torch.get_num_threads()} threads), {N} envs", flush=True)
while time.time() - start < 60 * args.minutes and step < args.steps:
    if step < args.learning_starts:
        u = rng.uniform(-1, 1, (N, ACT_M + ACT_A)).astype(np.float32)
    else:
        with torch.no_grad():
            u = actor(torch.from_numpy(obs)).numpy()
        u = np.clip(u + level * rng.standard_normal(u.shape, np.float32), -1, 1)
    prev = obs.copy()  # `obs` is the env's buffer: the step rewrites it
    obs, rew, term, trunc, infos = envs.step({"option": comm, "muav": u[:, :ACT_M], "auav": u[:, ACT_M:]})
    add_transitions(prev, u, rew, obs, term, ~after_end)
    after_end = term | trunc
    step += N
    if term.any():
        train_tp += infos["airis_episode"]["throughput"][term].tolist()
        episodes += int(term.sum())
    if step > args.learning_starts:
        owed += args.utd * N
        while owed >= 1:
            update()
            owed -= 1
    if episodes >= next_eval:
        next_eval += args.eval_every
        tp, crashed, slots = greedy_score()
        wall = time.time() - start
        curve.append(dict(episodes=episodes, env_steps=step, wall_s=round(wall, 1), greedy=tp,
                          crashed=int(crashed), slots=slots,
                          train_mean_last_50=float(np.mean(train_tp[-50:]))))
        if not crashed and tp > best[0]:
            best = (tp, {k: v.clone() for k, v in actor.state_dict().items()})
        if first_hit is None and not crashed and args.stop_at is not None and tp >= args.stop_at:
            first_hit = wall
        print(f"episode {episodes:>5}  env steps {step:>7}  greedy {tp:7.1f} bit/Hz "
              f"({slots} slots{', crashed' if crashed else ''})  training episodes (last 50) "
              f"{curve[-1]['train_mean_last_50']:7.1f}  {wall:6.0f} s", flush=True)
        if first_hit is not None:
            break

wall = time.time() - start
final = greedy_score()
print(f"done: {step} env steps, {episodes} episodes, {wall:.0f} s; greedy: final {final[0]:.1f} bit/Hz"
      f"{' (crashed)' if final[1] else ''}, best {best[0]:.1f} bit/Hz (crash-free)", flush=True)
if args.csv:
    os.makedirs(os.path.dirname(os.path.abspath(args.csv)), exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(curve[0]) if curve else ["episodes"])
        w.writeheader()
        w.writerows(curve)
if args.plot and curve:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = np.array([c["wall_s"] for c in curve]) / 60
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, [c["greedy"] for c in curve], ".-", label="greedy episode")
    ax.plot(t, [c["train_mean_last_50"] for c in curve], label="training episodes (mean of 50, with noise)")
    ax.axhline(2000, color="grey", ls=":", label="2000 bit/Hz")
    ax.set_xlabel("wall time [min]")
    ax.set_ylabel("throughput [bit/Hz]")
    ax.set_title(f"CT-MADDPG (PyTorch) on airis.VecEnv, P1, {N} envs, seed {args.seed}")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    os.makedirs(os.path.dirname(os.path.abspath(args.plot)), exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.plot, dpi=120)
    print(f"wrote {args.plot}")
