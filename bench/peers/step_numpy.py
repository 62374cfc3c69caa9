"""NumPy port of one airis slot for N environments (struct of arrays, float32).

The same work as `src/env/slot.rs` / `src/env/lanes.rs` (MODEL.md §2–§5): action sanitising
(non-finite -> 0, counted), the executed option (P1: COMM until the safety rule; P2: an option
>= 3 is COMM; returning -> TERM), COMM motion with border clipping and crossings, propulsion and
transmit energy, P1's safety rule (a COMM slot after which a UAV could not return runs as TERM),
the PLoS rate in closed form or with the explicit b-bit IRS element sum, validity, rewards r and
r_omega (r_dc, power-off), CHARGE (meet at the midpoint and transfer, or approach), the
multi-slot TERM return with landing, done, the episode metrics, the terminal observation,
same-step auto-reset and the 12-number observation. Each expression follows the kernel's order
of operations; elementary functions are NumPy's (airis uses its own polynomials,
`src/fastmath.rs`), except the IRS terms' small-angle sin/cos, where the polynomial is the
algorithm (MODEL.md §2.2: the term phase lies in [-Δ/2, Δ/2]).

Vectorised the NumPy way: branch-free over all envs where most envs take the branch (COMM,
CHARGE), on index subsets where few do (TERM, reset) or where the work is large (the explicit
IRS sum only for envs that execute COMM, as airis skips it for the others).
"""

from __future__ import annotations

import math

import numpy as np

try:  # run as a script from bench/peers or imported as a package module
    from .model import CHARGE, COMM, TERM, OBS_DIM, EPISODE_FIELDS, Model, SlotPhysics, f32, TAU, sin_cos_small
except ImportError:  # pragma: no cover
    from model import CHARGE, COMM, TERM, OBS_DIM, EPISODE_FIELDS, Model, SlotPhysics, f32, TAU, sin_cos_small

class Physics(SlotPhysics):
    """SlotPhysics over NumPy, with the explicit IRS sum in env chunks."""

    xp = np

    def __init__(self, model: Model, irs_chunk: int = 1024):
        self.c = model.c
        self.irs_chunk = irs_chunk
        c = self.c
        self.dh_ma = c["h_m"] - c["h_a"]
        kx, kz = c["irs_kx"], c["irs_kz"]
        self.m1h = (f32(0.5) * np.arange(kx, dtype=f32))        # 0.5 m1
        self.m2h = (f32(-0.5) * np.arange(kz, dtype=f32))       # -0.5 m2
        if c["irs_bits"] > 0:
            self.levels = f32(1 << c["irs_bits"])
            self.delta = TAU / self.levels

    def irs_power(self, a, cz):
        """|Σ exp(j(β + φ_q))|² over the K_x × K_z IRS, per env (physics.rs `irs_array_power`):
        term phase Δ(⌊f + ½⌋ − f), f = frac(−β/2π)·2^b; eight accumulators m1 mod 8, summed
        pairwise. Done in chunks of envs so the (chunk, K_z, K_x) temporaries stay in cache."""
        c = self.c
        kx = c["irs_kx"]
        out = np.empty_like(a)
        for lo in range(0, a.shape[0], self.irs_chunk):
            aa, cc = a[lo:lo + self.irs_chunk], cz[lo:lo + self.irs_chunk]
            zc = self.m2h[None, :] * cc[:, None]                     # (M, kz)
            t = zc[:, :, None] - self.m1h[None, None, :] * aa[:, None, None]
            f = (t - np.floor(t)) * self.levels
            r = self.delta * (np.floor(f + f32(0.5)) - f)
            s, co = sin_cos_small(r)
            if kx == 8:
                re, im = co.sum(axis=1), s.sum(axis=1)               # (M, 8): accumulator m1
            else:
                re = np.stack([co[:, :, j::8].sum(axis=(1, 2)) for j in range(min(8, kx))], 1)
                im = np.stack([s[:, :, j::8].sum(axis=(1, 2)) for j in range(min(8, kx))], 1)
                if kx < 8:
                    pad = np.zeros((re.shape[0], 8 - kx), f32)
                    re, im = np.concatenate([re, pad], 1), np.concatenate([im, pad], 1)
            pw = lambda v: ((v[:, 0] + v[:, 1]) + (v[:, 2] + v[:, 3])) + \
                ((v[:, 4] + v[:, 5]) + (v[:, 6] + v[:, 7]))
            re, im = pw(re), pw(im)
            out[lo:lo + self.irs_chunk] = re * re + im * im
        return out


class NumpyEnv:
    """N environments; `step(option, action)` with physical actions (N, 5) float32
    (v_M, az_M, p_t, v_A, az_A) and options (N,) int; outputs in preallocated arrays."""

    def __init__(self, model: Model, n: int, e_mmax=None, e_amax=None, irs_chunk: int = 1024):
        self.m = model
        self.c = model.c
        self.ph = Physics(model, irs_chunk)
        self.n = n
        self.e_mmax = np.full(n, model.e_mmax, f32) if e_mmax is None else np.asarray(e_mmax, f32)
        self.e_amax = np.full(n, model.e_amax, f32) if e_amax is None else np.asarray(e_amax, f32)
        self.tour = model.tour
        self.k = self.tour.shape[0]
        self.obs = np.zeros((n, OBS_DIM), f32)
        self.final_obs = np.zeros((n, OBS_DIM), f32)
        self.reward = np.zeros(n, f32)
        self.reward_option = np.zeros(n, f32)
        self.rate = np.zeros(n, f32)
        self.done = np.zeros(n, bool)
        self.valid = np.zeros(n, bool)
        self.option = np.zeros(n, np.int32)
        self.episode = {f: np.zeros(n, np.int32 if f in
                                    ("n_tau", "charges", "crashed", "cross_border", "invalid",
                                     "nonfinite") else f32) for f in EPISODE_FIELDS}
        self.reset()

    # -- state -------------------------------------------------------------------------------
    def reset(self):
        c, n = self.c, self.n
        self.xm = np.full(n, c["station_x"], f32)
        self.ym = np.full(n, c["station_y"], f32)
        self.xa = self.xm.copy()
        self.ya = self.ym.copy()
        self.em = self.e_mmax.copy()
        self.ea = self.e_amax.copy()
        self.slot = np.zeros(n, np.int32)
        self.prev = np.full(n, COMM, np.int32)
        self.returning = np.zeros(n, bool)
        self.landed_m = np.zeros(n, bool)
        self.landed_a = np.zeros(n, bool)
        self.throughput = np.zeros(n, f32)
        self.charges = np.zeros(n, np.int32)
        self.cross = np.zeros(n, np.int32)
        self.invalid = np.zeros(n, np.int32)
        self.nonfinite = np.zeros(n, np.int32)
        self._observe_into(self.obs, slice(None))
        return self.obs

    def _observe_into(self, dst, idx):
        """Observation (MODEL.md §4.3) of envs idx; the linked GN is that of slot n (already
        incremented), E_l the conditional leftover energies."""
        c, ph = self.c, self.ph
        xm, ym, xa, ya = self.xm[idx], self.ym[idx], self.xa[idx], self.ya[idx]
        em, ea, mm, am = self.em[idx], self.ea[idx], self.e_mmax[idx], self.e_amax[idx]
        g = self.tour[(self.slot[idx] // c["n_u"]) % self.k]
        o = np.empty((xm.shape[0], OBS_DIM), f32)
        h = f32(0.01)
        o[:, 0], o[:, 1], o[:, 2] = xm * h, ym * h, c["h_m"] * h
        o[:, 3], o[:, 4], o[:, 5] = xa * h, ya * h, c["h_a"] * h
        o[:, 6], o[:, 7] = g[:, 0] * h, g[:, 1] * h
        o[:, 8], o[:, 9] = em / mm, ea / am
        o[:, 10] = ph.leftover(xm, ym, em) / mm
        o[:, 11] = ph.leftover(xa, ya, ea) / am
        dst[idx] = o

    def _return_move(self, x, y, e, landed):
        """A UAV's TERM step toward l_C: min(v_mee δ, remaining) metres (slot.rs `return_move`)."""
        c, ph = self.c, self.ph
        dx, dy = c["station_x"] - x, c["station_y"] - y
        d = np.sqrt(dx * dx + dy * dy)
        arrive = d <= c["step_mee"]
        cost = np.where(d > 0, c["dt"] * ph.power(d / c["dt"]), f32(0))
        f = c["step_mee"] / d
        nx = np.where(arrive, c["station_x"], x + dx * f)
        ny = np.where(arrive, c["station_y"], y + dy * f)
        ne = np.where(arrive, e - cost, e - c["e_step_mee"])
        return (np.where(landed, x, nx), np.where(landed, y, ny), np.where(landed, e, ne),
                landed | arrive)

    # -- one slot ------------------------------------------------------------------------------
    def step(self, option_in: np.ndarray, action: np.ndarray):
        # Unselected branches may hold 0·inf (e.g. f = step/d_h at d_h = 0); np.where drops them.
        with np.errstate(divide="ignore", invalid="ignore"):
            return self._step(option_in, action)

    def _step(self, option_in, action):
        c, ph = self.c, self.ph
        xm, ym, xa, ya, em, ea = self.xm, self.ym, self.xa, self.ya, self.em, self.ea
        prev = self.prev
        returning = self.returning

        # Sanitise: a non-finite component becomes 0, counted once per slot while not returning.
        fin = np.isfinite(action)
        bad = ~fin.all(axis=1)
        a = np.where(fin, action, f32(0))
        self.nonfinite += bad & ~returning
        if c["charging"]:
            opt = np.where(option_in <= TERM, option_in, COMM).astype(np.int32)
        else:
            opt = np.full(self.n, COMM, np.int32)  # P1 ignores the option
        opt[returning] = TERM

        gi = (self.slot // c["n_u"]) % self.k
        gx, gy = self.tour[gi, 0], self.tour[gi, 1]

        # ---- COMM (computed for every env, selected below) ----
        v_m = np.minimum(np.maximum(a[:, 0], f32(0)), c["v_max"])
        az_m = a[:, 1] - TAU * np.floor(a[:, 1] / TAU + f32(0.5))
        p_t = np.minimum(np.maximum(a[:, 2], f32(0)), c["p_tmax"])
        v_a = np.minimum(np.maximum(a[:, 3], f32(0)), c["v_max"])
        az_a = a[:, 4] - TAU * np.floor(a[:, 4] / TAU + f32(0.5))
        dt = c["dt"]
        x1 = xm + v_m * dt * np.cos(az_m)
        y1 = ym + v_m * dt * np.sin(az_m)
        x2 = xa + v_a * dt * np.cos(az_a)
        y2 = ya + v_a * dt * np.sin(az_a)
        x_min, x_max, y_min, y_max = c["x_min"], c["x_max"], c["y_min"], c["y_max"]
        out_m = (x1 < x_min) | (x1 > x_max) | (y1 < y_min) | (y1 > y_max)
        out_a = (x2 < x_min) | (x2 > x_max) | (y2 < y_min) | (y2 > y_max)
        nxm = np.minimum(np.maximum(x1, x_min), x_max)
        nym = np.minimum(np.maximum(y1, y_min), y_max)
        nxa = np.minimum(np.maximum(x2, x_min), x_max)
        nya = np.minimum(np.maximum(y2, y_min), y_max)
        nem = em - dt * (ph.power(v_m) + p_t)
        nea = ea - dt * ph.power(v_a)
        comm = opt == COMM
        if not c["charging"]:
            # P1 safety: a COMM slot after which a UAV could no longer return runs as TERM.
            unsafe = (ph.leftover(nxm, nym, nem) <= 0) | (ph.leftover(nxa, nya, nea) <= 0)
            opt[comm & unsafe] = TERM
            comm &= ~unsafe
        if c["irs_explicit"]:
            # The element sum dominates: only for envs that execute COMM (as lanes.rs).
            rate = np.zeros(self.n, f32)
            sel = np.flatnonzero(comm)
            rate[sel] = ph.rate(p_t[sel], nxm[sel], nym[sel], nxa[sel], nya[sel], gx[sel],
                                gy[sel])
        else:
            rate = ph.rate(p_t, nxm, nym, nxa, nya, gx, gy)
        side = (nym - nya) * (gy - nya)
        side_ok = (side >= 0) if c["charging"] else (side > 0)
        dgx, dgy = nxm - gx, nym - gy
        valid = comm & side_ok & (dgx * dgx + dgy * dgy <= c["l_min"] * c["l_min"])
        r_th = np.where(valid, np.power(rate, c["kappa_th"]), f32(0))  # 0^κ = 0
        crossings = out_m.astype(np.int32) + out_a
        reward = np.where(comm, r_th + c["kappa_cb"] * crossings.astype(f32), f32(0))
        self.cross += np.where(comm, crossings, 0)
        self.invalid += comm & ~valid
        self.throughput = np.where(valid, self.throughput + dt * rate, self.throughput)

        # ---- CHARGE (fixed policy; computed for every env, selected below) ----
        charge = opt == CHARGE
        dx, dy = xa - xm, ya - ym
        d_h = np.sqrt(dx * dx + dy * dy)
        self.charges += charge & (prev != CHARGE)
        meet = d_h <= f32(2.0) * c["step_mee"]
        move_cost = dt * ph.power(d_h / (f32(2.0) * dt))
        mx, my = f32(0.5) * (xm + xa), f32(0.5) * (ym + ya)
        f = c["step_mee"] / d_h
        h_xm = np.where(meet, mx, xm + dx * f)
        h_ym = np.where(meet, my, ym + dy * f)
        h_xa = np.where(meet, mx, xa - dx * f)
        h_ya = np.where(meet, my, ya - dy * f)
        h_em = np.where(meet, em - move_cost - c["charge_cost"], em - c["e_step_mee"])
        h_ea = np.where(meet, np.minimum(ea - move_cost + c["harvest"], self.e_amax),
                        ea - c["e_step_mee"])

        # ---- select COMM / CHARGE; TERM (few envs) on its index subset ----
        e_xm = np.where(comm, nxm, h_xm)
        e_ym = np.where(comm, nym, h_ym)
        e_xa = np.where(comm, nxa, h_xa)
        e_ya = np.where(comm, nya, h_ya)
        e_em = np.where(comm, nem, h_em)
        e_ea = np.where(comm, nea, h_ea)
        ti = np.flatnonzero(opt == TERM)
        if ti.size:
            returning[ti] = True
            # From the pre-slot state: a refused P1 COMM slot applied nothing.
            e_xm[ti], e_ym[ti], e_em[ti], self.landed_m[ti] = self._return_move(
                xm[ti], ym[ti], em[ti], self.landed_m[ti])
            e_xa[ti], e_ya[ti], e_ea[ti], self.landed_a[ti] = self._return_move(
                xa[ti], ya[ti], ea[ti], self.landed_a[ti])

        reward_option = reward + np.where((prev == COMM) & (opt != COMM), c["kappa_dc"], f32(0))
        crashed = (e_em <= 0) | (e_ea <= 0)
        reward_option = reward_option + np.where(crashed, c["kappa_po"], f32(0))
        done = crashed | (self.landed_m & self.landed_a)

        self.xm, self.ym, self.xa, self.ya, self.em, self.ea = e_xm, e_ym, e_xa, e_ya, e_em, e_ea
        self.slot += 1
        self.prev = opt

        self.reward[:] = reward
        self.reward_option[:] = reward_option
        self.rate[:] = np.where(comm, rate, f32(0))
        self.done[:] = done
        self.valid[:] = valid
        self.option[:] = opt
        # Observation of the end state for every env; done envs then get their terminal
        # observation, metrics and reset, and the first observation of the next episode.
        self._observe_into(self.obs, slice(None))
        di = np.flatnonzero(done)
        if di.size:
            self.final_obs[di] = self.obs[di]
            ep = self.episode
            ep["n_tau"][di] = self.slot[di]
            ep["charges"][di] = self.charges[di]
            ep["crashed"][di] = crashed[di]
            ep["cross_border"][di] = self.cross[di]
            ep["invalid"][di] = self.invalid[di]
            ep["nonfinite"][di] = self.nonfinite[di]
            ep["e_m"][di] = self.em[di]
            ep["e_a"][di] = self.ea[di]
            ep["throughput"][di] = self.throughput[di]
            ep["e_mmax"][di] = self.e_mmax[di]
            ep["e_amax"][di] = self.e_amax[di]
            self.xm[di], self.ym[di] = c["station_x"], c["station_y"]
            self.xa[di], self.ya[di] = c["station_x"], c["station_y"]
            self.em[di], self.ea[di] = self.e_mmax[di], self.e_amax[di]
            self.slot[di] = 0
            self.prev[di] = COMM
            self.returning[di] = self.landed_m[di] = self.landed_a[di] = False
            self.throughput[di] = 0
            for acc in (self.charges, self.cross, self.invalid, self.nonfinite):
                acc[di] = 0
            self._observe_into(self.obs, di)
        return self.obs, self.reward, self.done


def random_policy(c: dict, em: np.ndarray, u: np.ndarray):
    """src/policy/random.rs on arrays: u (N, 6) uniform in [0, 1): u[:, 0] picks the option
    (TERM only once E_M <= E_th; P1 always COMM), u[:, 1:] the actor outputs in [-1, 1),
    mapped to physical units as MODEL.md §4.4."""
    pick = u[:, 0]
    if c["charging"]:
        three = np.minimum((pick * f32(3.0)).astype(np.int32), 2)  # CHARGE, COMM, TERM
        two = np.where(pick < f32(0.5), CHARGE, COMM)
        opt = np.where(em <= c["e_th"], three, two).astype(np.int32)
    else:
        opt = np.full(u.shape[0], COMM, np.int32)
    s = f32(2.0) * u[:, 1:] - f32(1.0)
    act = np.empty((u.shape[0], 5), f32)
    act[:, 0] = (s[:, 0] + f32(1.0)) * f32(0.5) * c["v_max"]
    act[:, 1] = f32(math.pi) * s[:, 1]
    act[:, 2] = (s[:, 2] + f32(1.0)) * f32(0.5) * c["p_tmax"]
    act[:, 3] = (s[:, 3] + f32(1.0)) * f32(0.5) * c["v_max"]
    act[:, 4] = f32(math.pi) * s[:, 4]
    return opt, act


if __name__ == "__main__":  # a quick smoke run: python bench/peers/step_numpy.py [N] [steps]
    import sys
    import time
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 4096
    k = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    model = Model.from_sets()
    env = NumpyEnv(model, n)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(k):
        o, a = random_policy(model.c, env.em, rng.random((n, 6), dtype=f32))
        env.step(o, a)
    dt = time.perf_counter() - t
    print(f"numpy port: {n * k / dt:.3e} env-steps/s (random + step), N={n}")
