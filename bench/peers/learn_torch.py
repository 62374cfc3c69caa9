"""The PyTorch peer of airis's learner: one CT-MADDPG update of the same networks, timed.

Same work as `airis bench-learn --algo ct-maddpg` (src/learn/update_bench.rs, src/learn/ddpg.rs):
two tanh actors 12 → H → H → 3 and 12 → H → H → 2, one critic with a split first layer
W_o·o + W_M·a_M + W_A·a_A (bias on W_o only) → H → 1, target copies of all three; per update a
minibatch sampled from a replay of max(4B, 4096) rows, the critic's TD step (MSE to
r + γ^k (1 − done) Q'(o', μ'(o'))), the actors' step on −Q(o, μ(o)) with the critic's weights
frozen (dfdx does not tape them either), Adam on both, and soft updates (τ) of the three targets.
Written the fast way PyTorch allows on a CPU: tensors resident, `torch._foreach_lerp_` for the
soft updates, `zero_grad(set_to_none=True)`, fused Adam where available (foreach otherwise).

    python bench/peers/learn_torch.py --batch 128 1024 4096 --threads 2 [--json]
"""

import argparse
import json
import statistics
import time

import torch
import torch.nn as nn

OBS = 12


class Actor(nn.Module):
    def __init__(self, h, out):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(OBS, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, out), nn.Tanh())

    def forward(self, o):
        return self.net(o)


class Critic(nn.Module):
    def __init__(self, h):
        super().__init__()
        self.lo, self.lm, self.la = nn.Linear(OBS, h), nn.Linear(3, h, bias=False), nn.Linear(2, h, bias=False)
        self.tail = nn.Sequential(nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 1))

    def forward(self, o, am, aa):
        return self.tail(self.lo(o) + self.lm(am) + self.la(aa))


def adam(params, lr):
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


class CtMaddpg:
    def __init__(self, h, gamma=0.95, tau=0.01, lr=1e-3):
        self.m, self.a, self.q = Actor(h, 3), Actor(h, 2), Critic(h)
        self.m_t, self.a_t, self.q_t = Actor(h, 3), Actor(h, 2), Critic(h)
        for t, o in ((self.m_t, self.m), (self.a_t, self.a), (self.q_t, self.q)):
            t.load_state_dict(o.state_dict())
            t.requires_grad_(False)
        self.opt_q = adam(self.q.parameters(), lr)
        self.opt_pi = adam([*self.m.parameters(), *self.a.parameters()], lr)
        self.tau, self.gamma = tau, gamma
        self.online = [*self.m.parameters(), *self.a.parameters(), *self.q.parameters()]
        self.target = [*self.m_t.parameters(), *self.a_t.parameters(), *self.q_t.parameters()]

    def update(self, rows):
        o, am, aa, r, done, o2, disc = rows
        with torch.no_grad():
            y = r + disc * (1 - done) * self.q_t(o2, self.m_t(o2), self.a_t(o2))
        loss_q = torch.nn.functional.mse_loss(self.q(o, am, aa), y)
        self.opt_q.zero_grad(set_to_none=True)
        loss_q.backward()
        self.opt_q.step()
        self.q.requires_grad_(False)
        loss_pi = -self.q(o, self.m(o), self.a(o)).mean()
        self.opt_pi.zero_grad(set_to_none=True)
        loss_pi.backward()
        self.opt_pi.step()
        self.q.requires_grad_(True)
        with torch.no_grad():
            torch._foreach_lerp_(self.target, self.online, self.tau)
        return loss_q, loss_pi


class Replay:
    """Rows resident as one tensor; a minibatch is one index_select."""

    def __init__(self, rows, gen):
        self.data = torch.rand(rows, OBS + 3 + 2 + 1 + 1 + OBS + 1, generator=gen) * 2 - 1
        self.data[:, OBS + 6] = (self.data[:, OBS + 6] > 0).float()  # done flags
        self.gen = gen

    def sample(self, b):
        i = torch.randint(0, self.data.shape[0], (b,), generator=self.gen)
        x = self.data.index_select(0, i)
        c = [OBS, 3, 2, 1, 1, OBS, 1]
        return torch.split(x, c, dim=1)


def time_updates(h, b, threads, repeats=5, updates=None):
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    agent, replay = CtMaddpg(h), Replay(max(4 * b, 4096), gen)
    for _ in range(3):
        agent.update(replay.sample(b))
    if updates is None:
        t = time.perf_counter()
        agent.update(replay.sample(b))
        agent.update(replay.sample(b))
        per = (time.perf_counter() - t) / 2
        updates = int(min(2000, max(3, 2.0 / per)))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(updates):
            agent.update(replay.sample(b))
        times.append((time.perf_counter() - t) * 1e3 / updates)
    return {"peer": f"pytorch {torch.__version__}", "hidden": h, "batch": b, "threads": threads,
            "updates": updates, "repeats": repeats, "ms_per_update": statistics.median(times)}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--batch", type=int, nargs="+", default=[128, 1024, 4096])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--updates", type=int)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    for b in a.batch:
        r = time_updates(a.hidden, b, a.threads, a.repeats, a.updates)
        print(json.dumps(r) if a.json else f"pytorch h{a.hidden} b{b} threads {a.threads}: {r['ms_per_update']:.3f} ms per update")


if __name__ == "__main__":
    main()
