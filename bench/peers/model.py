"""The constants one airis slot needs, derived from a config exactly as `src/scenario.rs` does
(in f64, rounded once to f32), shared by the NumPy and the JAX port.

`load_config(sets)` reads the embedded default `configs/paper.toml` and applies dotted-key
overrides like `VecEnv(set=...)`; `Model.from_toml(env.config_toml)` takes the resolved config of
a live `airis.VecEnv`, so a check compares against exactly the config airis runs.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[2]
CHARGE, COMM, TERM = 0, 1, 2
OBS_DIM, ACT_DIM = 12, 5
# Episode metrics written for finished envs (MODEL.md §5), as airis.EPISODE_FIELDS.
EPISODE_FIELDS = ("n_tau", "charges", "crashed", "cross_border", "invalid", "nonfinite",
                  "e_m", "e_a", "throughput", "e_mmax", "e_amax")


def load_config(sets: Optional[Mapping[str, Any]] = None, path: Optional[Path] = None) -> dict:
    cfg = tomllib.loads((path or REPO / "configs" / "paper.toml").read_text())
    for key, val in (sets or {}).items():
        sec, name = key.split(".", 1)
        if sec not in cfg or name not in cfg[sec]:
            raise KeyError(f"unknown config key {key!r}")
        cfg[sec][name] = val
    return cfg


def _propulsion_f64(pr: dict, v: float) -> float:
    # The literal P(v) of MODEL.md §2.4 (scenario.rs `propulsion_f64`), for derived constants.
    u_tip2 = (pr["omega"] * pr["r"]) ** 2
    v02 = pr["v0"] * pr["v0"]
    v2 = v * v
    return (pr["p0"] * (1.0 + 3.0 * v2 / u_tip2)
            + pr["pi"] * math.sqrt(math.sqrt(1.0 + v2 * v2 / (4.0 * v02 * v02)) - v2 / (2.0 * v02))
            + 0.5 * pr["d0"] * pr["rho"] * pr["s"] * pr["a"] * v2 * v)


def _golden(f, lo: float, hi: float, iters: int, maximise: bool) -> float:
    g = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(iters):
        a = hi - g * (hi - lo)
        b = lo + g * (hi - lo)
        if (f(a) < f(b)) if maximise else (f(a) > f(b)):
            lo = a
        else:
            hi = b
    return 0.5 * (lo + hi)


def _v_mee(pr: dict, vmax: float) -> float:
    # argmax v/P(v): grid of 2000 then golden section, as scenario.rs `max_endurance_speed`.
    f = lambda v: v / _propulsion_f64(pr, v)
    n = 2000
    best = 0
    for i in range(n + 1):
        if f(vmax * i / n) > f(vmax * best / n):
            best = i
    h = vmax / n
    return _golden(f, max(best - 1.0, 0.0) * h, min((best + 1) * h, vmax), 100, True)


def _path_loss_db_f64(ch: dict, d: float, dh: float) -> float:
    theta = math.degrees(math.asin(max(-1.0, min(1.0, dh / d))))
    gamma = 1.0 / (1.0 + ch["eta_a"] * math.exp(-ch["eta_b"] * (theta - ch["eta_a"])))
    return (20.0 * math.log10(4.0 * math.pi * ch["f_c"] * d / ch["c"])
            + gamma * ch["eta_los"] + (1.0 - gamma) * ch["eta_nlos"])


def _tour(points: np.ndarray, station: np.ndarray) -> np.ndarray:
    # Nearest-neighbour tour from the station, ties to the earlier point (scenario.rs Layout::new).
    left = [tuple(map(float, p)) for p in points]
    cur = (float(station[0]), float(station[1]))
    tour = []
    while left:
        d = [math.hypot(p[0] - cur[0], p[1] - cur[1]) for p in left]
        i = int(np.argmin(d))  # first minimum
        cur = left.pop(i)
        tour.append(cur)
    return np.array(tour, dtype=np.float32)


@dataclass(frozen=True)
class Model:
    """f32 constants of `struct Scenario` plus the tour and per-env capacities' defaults."""

    c: dict          # name -> np.float32 (or int for counts)
    tour: np.ndarray  # (K, 2) float32, link order
    e_mmax: float
    e_amax: float

    @staticmethod
    def from_config(cfg: dict) -> "Model":
        s, ch, pw, pr, irs, rw = (cfg[k] for k in
                                  ("scenario", "channel", "power", "propulsion", "irs", "reward"))
        f32 = np.float32
        lam = ch["c"] / ch["f_c"]
        l10 = math.log2(10.0) / 10.0
        s_r = float(irs["kx"] * irs["kz"])
        d_ma = s["h_m"] - s["h_a"]
        p_r = pw["p_c"] * ch["s_m"] * ch["s_a"] * 10.0 ** (-_path_loss_db_f64(ch, d_ma, d_ma) / 10.0)
        v_mee = _v_mee(pr, pw["v_max"])
        v02 = pr["v0"] * pr["v0"]
        if not s["gn_layout"]:
            # Random layouts come from Rust's StdRng (scenario.rs); not reproduced here.
            raise ValueError("the peers need an explicit scenario.gn_layout")
        pts = np.array(s["gn_layout"], dtype=np.float32)
        station = np.array(s["station"], dtype=np.float32)
        c = dict(
            x_min=f32(s["x_range"][0]), x_max=f32(s["x_range"][1]),
            y_min=f32(s["y_range"][0]), y_max=f32(s["y_range"][1]),
            station_x=station[0], station_y=station[1],
            h_m=f32(s["h_m"]), h_a=f32(s["h_a"]), dt=f32(s["slot"]), n_u=int(s["n_u"]),
            charging=bool(s["charging"]),
            v_max=f32(pw["v_max"]), p_tmax=f32(pw["p_tmax"]), l_min=f32(pw["l_min"]),
            e_th=f32(s["e_th"]),
            fspl_k=f32((lam / (4.0 * math.pi)) ** 2),
            ex_a=f32(-ch["eta_nlos"] * l10),
            ex_b=f32(-(ch["eta_los"] - ch["eta_nlos"]) * l10),
            g_a=f32(math.log2(ch["eta_a"]) + ch["eta_b"] * ch["eta_a"] * math.log2(math.e)),
            g_b=f32(ch["eta_b"] * math.log2(math.e)),
            snr_closed=f32(s_r * s_r * ch["s_m"] / ch["sigma2"]),
            s_m_over_sigma2=f32(ch["s_m"] / ch["sigma2"]),
            harvest=f32(pw["alpha_c"] * p_r * s["slot"]),
            charge_cost=f32(pw["p_c"] * s["slot"]),
            p_p0=f32(pr["p0"]), p_pi=f32(pr["pi"]),
            p_c1=f32(3.0 * pr["p0"] / (pr["omega"] * pr["r"]) ** 2),
            p_c2=f32(1.0 / (4.0 * v02 * v02)),
            p_c3=f32(1.0 / (2.0 * v02)),
            p_c4=f32(0.5 * pr["d0"] * pr["rho"] * pr["s"] * pr["a"]),
            v_mee=f32(v_mee), step_mee=f32(v_mee * s["slot"]),
            e_step_mee=f32(s["slot"] * _propulsion_f64(pr, v_mee)),
            kappa_th=f32(rw["kappa_th"]), kappa_cb=f32(rw["kappa_cb"]),
            kappa_dc=f32(rw["kappa_dc"]), kappa_po=f32(rw["kappa_po"]),
            irs_explicit=bool(irs["explicit"] or irs["phase_bits"] > 0),
            irs_bits=int(irs["phase_bits"]), irs_kx=int(irs["kx"]), irs_kz=int(irs["kz"]),
        )
        return Model(c=c, tour=_tour(pts, station), e_mmax=float(s["e_mmax"]),
                     e_amax=float(s["e_amax"]))

    @staticmethod
    def from_sets(sets: Optional[Mapping[str, Any]] = None) -> "Model":
        return Model.from_config(load_config(sets))

    @staticmethod
    def from_toml(text: str) -> "Model":
        return Model.from_config(tomllib.loads(text))

    def with_irs_bits(self, bits: int) -> "Model":
        """The same model with b-bit explicit IRS phases (airis `--irs-bits b`)."""
        c = dict(self.c, irs_bits=int(bits), irs_explicit=bool(bits > 0 or self.c["irs_explicit"]))
        return Model(c=c, tour=self.tour, e_mmax=self.e_mmax, e_amax=self.e_amax)


# -- the slot's pure physics, written once for both ports ----------------------------------------
f32 = np.float32
DEG_PER_RAD = f32(180.0) / f32(math.pi)  # f32 arithmetic, as physics.rs
TAU = f32(2.0 * math.pi)


def sin_cos_small(r):
    """(sin r, cos r) for |r| <= π/2: the polynomials of fastmath.rs `sin_cos_small`."""
    z = r * r
    s = f32(2.601939e-6)
    s = s * z - f32(1.9807437e-4)
    s = s * z + f32(8.3330254e-3)
    s = s * z - f32(1.6666657e-1)
    s = (s * z) * r + r
    c = f32(-2.6051752e-7)
    c = c * z + f32(2.4760177e-5)
    c = c * z - f32(1.3888362e-3)
    c = c * z + f32(4.1666636e-2)
    c = c * z - f32(0.5)
    c = c * z + f32(1.0)
    return s, c


class SlotPhysics:
    """The pure functions of src/physics.rs on float32 arrays, over an array module `xp`
    (numpy for the NumPy port, jax.numpy for the JAX port). `c` is the Model's constants; a
    subclass supplies `irs_power`, the explicit IRS sum, vectorised the way its library wants."""

    xp = np

    def power(self, v):
        # P(v) = p0 + c1 v² + pi / sqrt(sqrt(1 + c2 v⁴) + c3 v²) + c4 v³ (cancellation-free form)
        c = self.c
        v2 = v * v
        induced = f32(1.0) / (self.xp.sqrt(f32(1.0) + c["p_c2"] * v2 * v2) + c["p_c3"] * v2)
        return c["p_p0"] + c["p_c1"] * v2 + c["p_pi"] * self.xp.sqrt(induced) + c["p_c4"] * v2 * v

    def return_energy(self, d):
        c = self.c
        full = self.xp.floor(d / c["step_mee"])
        rem = d - full * c["step_mee"]
        last = self.xp.where(rem > 0, c["dt"] * self.power(rem / c["dt"]), f32(0))
        return full * c["e_step_mee"] + last

    def leftover(self, x, y, e):
        c = self.c
        dx, dy = x - c["station_x"], y - c["station_y"]
        return e - self.return_energy(self.xp.sqrt(dx * dx + dy * dy))

    def path_gain(self, d, dh):
        c = self.c
        theta = DEG_PER_RAD * self.xp.arcsin(dh / d)
        gamma = f32(1.0) / (f32(1.0) + self.xp.exp2(c["g_a"] - c["g_b"] * theta))
        return c["fspl_k"] / (d * d) * self.xp.exp2(c["ex_a"] + gamma * c["ex_b"])

    def rate(self, p_t, xm, ym, xa, ya, gx, gy):
        xp, c = self.xp, self.c
        dh = c["h_m"] - c["h_a"]
        mx, my = xm - xa, ym - ya
        gxr, gyr = gx - xa, gy - ya
        d_ma = xp.sqrt(mx * mx + my * my + dh * dh)
        d_ag = xp.sqrt(gxr * gxr + gyr * gyr + c["h_a"] * c["h_a"])
        gain = self.path_gain(d_ma, dh) * self.path_gain(d_ag, c["h_a"])
        if not c["irs_explicit"]:
            return xp.log2(f32(1.0) + p_t * gain * c["snr_closed"])
        if c["irs_bits"] == 0:  # explicit with continuous phases: |Σ|² = S_R² without summing
            sr = f32(c["irs_kx"] * c["irs_kz"])
            arr = xp.full_like(p_t, sr * sr)
        else:
            a = gxr / d_ag - mx / d_ma
            cz = -c["h_a"] / d_ag - dh / d_ma
            arr = self.irs_power(a, cz)
        return xp.log2(f32(1.0) + p_t * gain * (c["s_m_over_sigma2"] * arr))
