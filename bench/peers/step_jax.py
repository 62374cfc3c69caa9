"""JAX port of one airis slot for N environments (jit, float32, CPU by default).

The same slot as `step_numpy.py` and `src/env/slot.rs` (MODEL.md §2–§5): sanitising, the
executed option, COMM with border clipping, energy, P1's safety rule, the closed-form or explicit
b-bit IRS rate, validity, rewards r and r_omega, CHARGE, the multi-slot TERM return, done,
episode metrics, terminal observation, same-step auto-reset and the observation. Written the way
JAX wants it: every branch is computed for every env and selected with `jnp.where` (static
shapes: JAX cannot skip the explicit IRS sum for the envs that do not execute COMM, as airis and
the NumPy port do).

Every output of the slot is carried from step to step (observation, final observation, rewards,
rate, done, valid, option, episode metrics), so XLA cannot drop any of it as dead code.

`run_full`: `lax.scan` over K slots with the random policy inside the scan (jax.random, the
default threefry PRNG, six uniforms per env and slot as src/policy/random.rs draws).
`run_steps`: the same scan over pre-drawn uniforms (K, N, 6), so the timing excludes the PRNG;
the option/action mapping of the random policy is still inside (a few selects).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

try:
    from .model import CHARGE, COMM, TERM, OBS_DIM, EPISODE_FIELDS, Model, SlotPhysics, f32, TAU, sin_cos_small
except ImportError:  # pragma: no cover
    from model import CHARGE, COMM, TERM, OBS_DIM, EPISODE_FIELDS, Model, SlotPhysics, f32, TAU, sin_cos_small

_INT_FIELDS = ("n_tau", "charges", "crashed", "cross_border", "invalid", "nonfinite")


class State(NamedTuple):
    xm: jax.Array
    ym: jax.Array
    xa: jax.Array
    ya: jax.Array
    em: jax.Array
    ea: jax.Array
    slot: jax.Array
    prev: jax.Array
    returning: jax.Array
    landed_m: jax.Array
    landed_a: jax.Array
    throughput: jax.Array
    charges: jax.Array
    cross: jax.Array
    invalid: jax.Array
    nonfinite: jax.Array


class Out(NamedTuple):
    obs: jax.Array
    final_obs: jax.Array
    reward: jax.Array
    reward_option: jax.Array
    rate: jax.Array
    done: jax.Array
    valid: jax.Array
    option: jax.Array
    episode: tuple  # in EPISODE_FIELDS order


class Params(NamedTuple):
    e_mmax: jax.Array
    e_amax: jax.Array
    tour: jax.Array      # (K, 2)
    obs0: jax.Array      # (N, 12): observe(initial state), a function of the capacities only


class JaxPort(SlotPhysics):
    """Pure functions of the slot for a Model; `step(params, state, out, option, action)`."""

    xp = jnp

    def __init__(self, model: Model):
        self.m = model
        self.c = {k: (f32(v) if isinstance(v, (float, np.floating)) else v)
                  for k, v in model.c.items()}
        self.k = model.tour.shape[0]

    # -- physics (src/physics.rs) --------------------------------------------------------------
    def irs_power(self, a, cz):
        c = self.c
        kx, kz = c["irs_kx"], c["irs_kz"]
        levels = f32(1 << c["irs_bits"])
        delta = TAU / levels
        m1h = f32(0.5) * np.arange(kx, dtype=f32)
        m2h = f32(-0.5) * np.arange(kz, dtype=f32)
        zc = m2h[None, :] * cz[:, None]
        t = zc[:, :, None] - m1h[None, None, :] * a[:, None, None]    # (N, kz, kx)
        f = (t - jnp.floor(t)) * levels
        r = delta * (jnp.floor(f + f32(0.5)) - f)
        s, co = sin_cos_small(r)
        # Accumulator m1 mod 8, then pairwise (physics.rs `irs_array_power`).
        acc = lambda v: jnp.stack([v[:, :, j::8].sum(axis=(1, 2)) if j < kx else
                                   jnp.zeros(v.shape[0], v.dtype) for j in range(8)], 0)
        pw = lambda v: ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]))
        re, im = pw(acc(co)), pw(acc(s))
        return re * re + im * im

    # -- state, observation ---------------------------------------------------------------------
    def params(self, n, e_mmax=None, e_amax=None) -> Params:
        mm = np.full(n, self.m.e_mmax, f32) if e_mmax is None else np.asarray(e_mmax, f32)
        am = np.full(n, self.m.e_amax, f32) if e_amax is None else np.asarray(e_amax, f32)
        p = Params(jnp.asarray(mm), jnp.asarray(am), jnp.asarray(self.m.tour), None)
        return p._replace(obs0=self.observe(p, self.initial(p)))

    def initial(self, p: Params) -> State:
        c = self.c
        n = p.e_mmax.shape[0]
        # Distinct buffers per field (they are donated to the jitted scans).
        full = lambda v, dt: jnp.full(n, v, dt)
        return State(full(c["station_x"], jnp.float32), full(c["station_y"], jnp.float32),
                     full(c["station_x"], jnp.float32), full(c["station_y"], jnp.float32),
                     jnp.array(p.e_mmax, copy=True), jnp.array(p.e_amax, copy=True),
                     full(0, jnp.int32), full(COMM, jnp.int32), full(False, bool),
                     full(False, bool), full(False, bool), full(0, jnp.float32),
                     full(0, jnp.int32), full(0, jnp.int32), full(0, jnp.int32),
                     full(0, jnp.int32))

    def observe(self, p: Params, s: State):
        c = self.c
        gi = (s.slot // c["n_u"]) % self.k
        g = p.tour[gi]
        h = f32(0.01)
        return jnp.stack([
            s.xm * h, s.ym * h, jnp.full_like(s.xm, c["h_m"] * h),
            s.xa * h, s.ya * h, jnp.full_like(s.xm, c["h_a"] * h),
            g[:, 0] * h, g[:, 1] * h,
            s.em / p.e_mmax, s.ea / p.e_amax,
            self.leftover(s.xm, s.ym, s.em) / p.e_mmax,
            self.leftover(s.xa, s.ya, s.ea) / p.e_amax,
        ], axis=1)

    def empty_out(self, p: Params, s: State) -> Out:
        n = p.e_mmax.shape[0]
        ep = tuple(jnp.zeros(n, jnp.int32 if f in _INT_FIELDS else jnp.float32)
                   for f in EPISODE_FIELDS)
        z = lambda dt: jnp.zeros(n, dt)
        return Out(self.observe(p, s), jnp.zeros((n, OBS_DIM), jnp.float32), z(jnp.float32),
                   z(jnp.float32), z(jnp.float32), z(bool), z(bool), z(jnp.int32), ep)

    def _return_move(self, x, y, e, landed):
        c = self.c
        dx, dy = c["station_x"] - x, c["station_y"] - y
        d = jnp.sqrt(dx * dx + dy * dy)
        arrive = d <= c["step_mee"]
        cost = jnp.where(d > 0, c["dt"] * self.power(d / c["dt"]), f32(0))
        f = c["step_mee"] / d
        nx = jnp.where(arrive, c["station_x"], x + dx * f)
        ny = jnp.where(arrive, c["station_y"], y + dy * f)
        ne = jnp.where(arrive, e - cost, e - c["e_step_mee"])
        return (jnp.where(landed, x, nx), jnp.where(landed, y, ny), jnp.where(landed, e, ne),
                landed | arrive)

    # -- one slot ---------------------------------------------------------------------------------
    def step(self, p: Params, s: State, prev_out: Out, option_in, action):
        c = self.c
        dt = c["dt"]
        fin = jnp.isfinite(action)
        bad = ~fin.all(axis=1)
        a = jnp.where(fin, action, f32(0))
        nonfinite = s.nonfinite + (bad & ~s.returning)
        if c["charging"]:
            opt = jnp.where(option_in <= TERM, option_in, COMM).astype(jnp.int32)
        else:
            opt = jnp.full(option_in.shape, COMM, jnp.int32)
        opt = jnp.where(s.returning, TERM, opt)
        gi = (s.slot // c["n_u"]) % self.k
        g = p.tour[gi]
        gx, gy = g[:, 0], g[:, 1]

        # COMM
        v_m = jnp.minimum(jnp.maximum(a[:, 0], f32(0)), c["v_max"])
        az_m = a[:, 1] - TAU * jnp.floor(a[:, 1] / TAU + f32(0.5))
        p_t = jnp.minimum(jnp.maximum(a[:, 2], f32(0)), c["p_tmax"])
        v_a = jnp.minimum(jnp.maximum(a[:, 3], f32(0)), c["v_max"])
        az_a = a[:, 4] - TAU * jnp.floor(a[:, 4] / TAU + f32(0.5))
        x1 = s.xm + v_m * dt * jnp.cos(az_m)
        y1 = s.ym + v_m * dt * jnp.sin(az_m)
        x2 = s.xa + v_a * dt * jnp.cos(az_a)
        y2 = s.ya + v_a * dt * jnp.sin(az_a)
        x_min, x_max, y_min, y_max = c["x_min"], c["x_max"], c["y_min"], c["y_max"]
        out_m = (x1 < x_min) | (x1 > x_max) | (y1 < y_min) | (y1 > y_max)
        out_a = (x2 < x_min) | (x2 > x_max) | (y2 < y_min) | (y2 > y_max)
        nxm = jnp.minimum(jnp.maximum(x1, x_min), x_max)
        nym = jnp.minimum(jnp.maximum(y1, y_min), y_max)
        nxa = jnp.minimum(jnp.maximum(x2, x_min), x_max)
        nya = jnp.minimum(jnp.maximum(y2, y_min), y_max)
        nem = s.em - dt * (self.power(v_m) + p_t)
        nea = s.ea - dt * self.power(v_a)
        comm = opt == COMM
        if not c["charging"]:
            unsafe = (self.leftover(nxm, nym, nem) <= 0) | (self.leftover(nxa, nya, nea) <= 0)
            opt = jnp.where(comm & unsafe, TERM, opt)
            comm = comm & ~unsafe
        rate = self.rate(p_t, nxm, nym, nxa, nya, gx, gy)
        side = (nym - nya) * (gy - nya)
        side_ok = (side >= 0) if c["charging"] else (side > 0)
        dgx, dgy = nxm - gx, nym - gy
        valid = comm & side_ok & (dgx * dgx + dgy * dgy <= c["l_min"] * c["l_min"])
        r_th = jnp.where(valid, jnp.power(rate, c["kappa_th"]), f32(0))
        crossings = out_m.astype(jnp.int32) + out_a.astype(jnp.int32)
        reward = jnp.where(comm, r_th + c["kappa_cb"] * crossings.astype(jnp.float32), f32(0))
        cross = s.cross + jnp.where(comm, crossings, 0)
        invalid = s.invalid + (comm & ~valid)
        throughput = jnp.where(valid, s.throughput + dt * rate, s.throughput)

        # CHARGE
        charge = opt == CHARGE
        dx, dy = s.xa - s.xm, s.ya - s.ym
        d_h = jnp.sqrt(dx * dx + dy * dy)
        charges = s.charges + (charge & (s.prev != CHARGE))
        meet = d_h <= f32(2.0) * c["step_mee"]
        move_cost = dt * self.power(d_h / (f32(2.0) * dt))
        mx, my = f32(0.5) * (s.xm + s.xa), f32(0.5) * (s.ym + s.ya)
        f = c["step_mee"] / d_h
        h_xm = jnp.where(meet, mx, s.xm + dx * f)
        h_ym = jnp.where(meet, my, s.ym + dy * f)
        h_xa = jnp.where(meet, mx, s.xa - dx * f)
        h_ya = jnp.where(meet, my, s.ya - dy * f)
        h_em = jnp.where(meet, s.em - move_cost - c["charge_cost"], s.em - c["e_step_mee"])
        h_ea = jnp.where(meet, jnp.minimum(s.ea - move_cost + c["harvest"], p.e_amax),
                         s.ea - c["e_step_mee"])

        # TERM (from the pre-slot state)
        term = opt == TERM
        t_xm, t_ym, t_em, t_lm = self._return_move(s.xm, s.ym, s.em, s.landed_m)
        t_xa, t_ya, t_ea, t_la = self._return_move(s.xa, s.ya, s.ea, s.landed_a)
        landed_m = jnp.where(term, t_lm, s.landed_m)
        landed_a = jnp.where(term, t_la, s.landed_a)
        returning = s.returning | term

        sel = lambda cv, hv, tv: jnp.where(comm, cv, jnp.where(charge, hv, tv))
        xm, ym = sel(nxm, h_xm, t_xm), sel(nym, h_ym, t_ym)
        xa, ya = sel(nxa, h_xa, t_xa), sel(nya, h_ya, t_ya)
        em, ea = sel(nem, h_em, t_em), sel(nea, h_ea, t_ea)

        reward_option = reward + jnp.where(s.prev == COMM, jnp.where(opt != COMM, c["kappa_dc"],
                                                                     f32(0)), f32(0))
        crashed = (em <= 0) | (ea <= 0)
        reward_option = reward_option + jnp.where(crashed, c["kappa_po"], f32(0))
        done = crashed | (landed_m & landed_a)
        end = State(xm, ym, xa, ya, em, ea, s.slot + 1, opt, returning, landed_m, landed_a,
                    throughput, charges, cross, invalid, nonfinite)
        obs_end = self.observe(p, end)

        # Done: terminal observation, metrics, auto-reset (same step).
        ep_new = dict(n_tau=end.slot, charges=charges, crashed=crashed.astype(jnp.int32),
                      cross_border=cross, invalid=invalid, nonfinite=nonfinite, e_m=em, e_a=ea,
                      throughput=throughput, e_mmax=p.e_mmax, e_amax=p.e_amax)
        episode = tuple(jnp.where(done, ep_new[f].astype(old.dtype), old)
                        for f, old in zip(EPISODE_FIELDS, prev_out.episode))
        final_obs = jnp.where(done[:, None], obs_end, prev_out.final_obs)
        init = self.initial(p)
        new = State(*(jnp.where(done, i, e) for i, e in zip(init, end)))
        # The first observation of a new episode, observe(initial), depends on the env's
        # capacities only: computed once in params(), selected where done.
        obs = jnp.where(done[:, None], p.obs0, obs_end)
        out = Out(obs, final_obs, reward, reward_option, jnp.where(comm, rate, f32(0)), done,
                  valid, opt, episode)
        return new, out

    def policy(self, em, u):
        """src/policy/random.rs from uniforms u (N, 6) in [0, 1)."""
        c = self.c
        pick = u[:, 0]
        if c["charging"]:
            three = jnp.minimum((pick * f32(3.0)).astype(jnp.int32), 2)
            two = jnp.where(pick < f32(0.5), CHARGE, COMM)
            opt = jnp.where(em <= c["e_th"], three, two).astype(jnp.int32)
        else:
            opt = jnp.full(u.shape[0], COMM, jnp.int32)
        sv = f32(2.0) * u[:, 1:] - f32(1.0)
        act = jnp.stack([(sv[:, 0] + f32(1.0)) * f32(0.5) * c["v_max"], f32(math.pi) * sv[:, 1],
                         (sv[:, 2] + f32(1.0)) * f32(0.5) * c["p_tmax"],
                         (sv[:, 3] + f32(1.0)) * f32(0.5) * c["v_max"], f32(math.pi) * sv[:, 4]],
                        axis=1)
        return opt, act

    # -- scans --------------------------------------------------------------------------------
    def make_run_full(self, k: int):
        """jit(scan over k slots, random policy drawn in JAX inside the scan)."""
        def run(p, s, out, key):
            def body(carry, _):
                s, out, key = carry
                key, sub = jax.random.split(key)
                u = jax.random.uniform(sub, (s.em.shape[0], 6), jnp.float32)
                opt, act = self.policy(s.em, u)
                s, out = self.step(p, s, out, opt, act)
                return (s, out, key), None
            (s, out, key), _ = jax.lax.scan(body, (s, out, key), None, length=k)
            return s, out, key
        return jax.jit(run, donate_argnums=(1, 2))

    def make_run_steps(self):
        """jit(scan over pre-drawn uniforms us (K, N, 6)): the step without the PRNG."""
        def run(p, s, out, us):
            def body(carry, u):
                s, out = carry
                opt, act = self.policy(s.em, u)
                return self.step(p, s, out, opt, act), None
            (s, out), _ = jax.lax.scan(body, (s, out), us)
            return s, out
        return jax.jit(run, donate_argnums=(1, 2))


if __name__ == "__main__":  # smoke run: python bench/peers/step_jax.py [N] [K]
    import sys
    import time
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 4096
    k = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    port = JaxPort(Model.from_sets())
    p = port.params(n)
    s = port.initial(p)
    out = port.empty_out(p, s)
    run = port.make_run_full(k)
    key = jax.random.key(0)
    s, out, key = run(p, s, out, key)
    jax.block_until_ready(out)
    t = time.perf_counter()
    s, out, key = run(p, s, out, key)
    jax.block_until_ready(out)
    dt = time.perf_counter() - t
    print(f"jax port: {n * k / dt:.3e} env-steps/s (random in scan + step), N={n}")
