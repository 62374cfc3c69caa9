//! docs/MODEL.md §2–4 in f64, straight from the formulas (literal dB path loss, asin in degrees,
//! literal explicit IRS sum with `rem_euclid` and floor, literal P(v)).

use airis::config::Config;
use std::f64::consts::PI;

pub struct Ref {
    pub cfg: Config,
    pub v_mee: f64,
}

pub const CHARGE: u32 = 0;
pub const COMM: u32 = 1;
pub const TERM: u32 = 2;

impl Ref {
    pub fn new(cfg: &Config) -> Ref {
        let mut r = Ref {
            cfg: cfg.clone(),
            v_mee: 0.0,
        };
        // v_mee = argmax v / P(v), by a fine grid (independent of the crate's search).
        let (mut best, mut arg) = (0.0, 0.0);
        let n = 200_000;
        for i in 1..=n {
            let v = cfg.power.v_max * i as f64 / n as f64;
            let e = v / r.power(v);
            if e > best {
                best = e;
                arg = v;
            }
        }
        r.v_mee = arg;
        r
    }

    pub fn power(&self, v: f64) -> f64 {
        let p = &self.cfg.propulsion;
        p.p0 * (1.0 + 3.0 * v * v / (p.omega * p.omega * p.r * p.r))
            + p.pi
                * ((1.0 + v.powi(4) / (4.0 * p.v0.powi(4))).sqrt() - v * v / (2.0 * p.v0 * p.v0))
                    .sqrt()
            + 0.5 * p.d0 * p.rho * p.s * p.a * v.powi(3)
    }

    pub fn path_loss_db(&self, d: f64, dh: f64) -> f64 {
        let c = &self.cfg.channel;
        let theta = (180.0 / PI) * (dh / d).asin();
        let gamma = 1.0 / (1.0 + c.eta_a * (-c.eta_b * (theta - c.eta_a)).exp());
        20.0 * (4.0 * PI * c.f_c * d / c.c).log10() + gamma * c.eta_los + (1.0 - gamma) * c.eta_nlos
    }

    pub fn alpha(&self, d: f64, dh: f64) -> f64 {
        10f64.powf(-self.path_loss_db(d, dh) / 10.0)
    }

    /// |Σ exp(j(β + φ_q))|², literally (b = 0: continuous φ).
    pub fn irs_sum(&self, pm: [f64; 3], pa: [f64; 3], pg: [f64; 3], bits: u32) -> f64 {
        let unit = |v: [f64; 3]| {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / n, v[1] / n, v[2] / n]
        };
        let u_rm = unit([pm[0] - pa[0], pm[1] - pa[1], pm[2] - pa[2]]);
        let u_rg = unit([pg[0] - pa[0], pg[1] - pa[1], pg[2] - pa[2]]);
        let (mut re, mut im) = (0.0, 0.0);
        for m1 in 0..self.cfg.irs.kx {
            for m2 in 0..self.cfg.irs.kz {
                let beta = PI * (m1 as f64 * (u_rg[0] - u_rm[0]) + m2 as f64 * (u_rg[2] - u_rm[2]));
                let phi = (-beta).rem_euclid(2.0 * PI);
                let phi_q = if bits == 0 {
                    phi
                } else {
                    let delta = 2.0 * PI / (1u64 << bits) as f64;
                    (phi / delta + 0.5).floor() * delta
                };
                re += (beta + phi_q).cos();
                im += (beta + phi_q).sin();
            }
        }
        re * re + im * im
    }

    pub fn rate(&self, p_t: f64, m: [f64; 2], a: [f64; 2], g: [f64; 2]) -> f64 {
        let s = &self.cfg.scenario;
        let c = &self.cfg.channel;
        let pm = [m[0], m[1], s.h_m];
        let pa = [a[0], a[1], s.h_a];
        let pg = [g[0], g[1], 0.0];
        let d_ma = dist3(pm, pa);
        let d_ag = dist3(pa, pg);
        let a_mr = self.alpha(d_ma, s.h_m - s.h_a);
        let a_rg = self.alpha(d_ag, s.h_a);
        let explicit = self.cfg.irs.explicit || self.cfg.irs.phase_bits > 0;
        let arr = if explicit {
            self.irs_sum(pm, pa, pg, self.cfg.irs.phase_bits)
        } else {
            let s_r = (self.cfg.irs.kx * self.cfg.irs.kz) as f64;
            s_r * s_r
        };
        let gain = a_mr * a_rg * arr * c.s_m as f64;
        (1.0 + p_t * gain / c.sigma2).log2()
    }

    pub fn return_energy(&self, d: f64) -> f64 {
        let dt = self.cfg.scenario.slot;
        let step = self.v_mee * dt;
        let full = (d / step).floor();
        let rem = d - full * step;
        full * dt * self.power(self.v_mee)
            + if rem > 0.0 {
                dt * self.power(rem / dt)
            } else {
                0.0
            }
    }

    pub fn tour(&self) -> Vec<[f64; 2]> {
        let s = &self.cfg.scenario;
        let mut left: Vec<[f64; 2]> = s.gn_layout.clone();
        let mut cur = s.station;
        let mut out = vec![];
        while !left.is_empty() {
            let (i, _) = left
                .iter()
                .enumerate()
                .map(|(i, p)| (i, (p[0] - cur[0]).hypot(p[1] - cur[1])))
                .fold((0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
            cur = left.remove(i);
            out.push(cur);
        }
        out
    }
}

pub fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The state the replay carries from slot to slot.
#[derive(Clone, Copy, Debug)]
pub struct RState {
    pub m: [f64; 2],
    pub a: [f64; 2],
    pub em: f64,
    pub ea: f64,
    pub prev: u32,
    pub returning: bool,
    pub landed_m: bool,
    pub landed_a: bool,
}

/// What one slot produced.
#[derive(Clone, Copy, Debug)]
pub struct RSlot {
    pub option: u32,
    pub state: RState,
    pub rate: f64,
    pub valid: bool,
    pub reward: f64,
    pub reward_option: f64,
    pub crashed: bool,
    pub done: bool,
}

impl Ref {
    /// One slot from `s` (MODEL.md §3), with the linked GN `g`, requested option and the COMM
    /// actions (v_M, az_M, p_t, v_A, az_A), already finite.
    pub fn slot(&self, s: RState, g: [f64; 2], option_in: u32, act: [f64; 5]) -> RSlot {
        let sc = &self.cfg.scenario;
        let pw = &self.cfg.power;
        let rw = &self.cfg.reward;
        let dt = sc.slot;
        let lc = sc.station;
        let charging = sc.charging;
        // In P1 the option is COMM; `option_in == TERM` there means "the safety rule fired"
        // (a replay cannot re-evaluate it: the trace records the TERM slot, not the COMM
        // actions that were refused).
        let mut option = if s.returning {
            TERM
        } else if !charging && option_in != TERM {
            COMM
        } else {
            option_in
        };
        let mut n = s;
        let (mut rate, mut valid, mut reward) = (0.0, false, 0.0);
        let inside = |p: [f64; 2]| {
            p[0] >= sc.x_range[0]
                && p[0] <= sc.x_range[1]
                && p[1] >= sc.y_range[0]
                && p[1] <= sc.y_range[1]
        };
        let clip = |p: [f64; 2]| {
            [
                p[0].clamp(sc.x_range[0], sc.x_range[1]),
                p[1].clamp(sc.y_range[0], sc.y_range[1]),
            ]
        };
        let left = |p: [f64; 2], e: f64| e - self.return_energy((p[0] - lc[0]).hypot(p[1] - lc[1]));
        if option == COMM {
            let v_m = act[0].clamp(0.0, pw.v_max);
            let p_t = act[2].clamp(0.0, pw.p_tmax);
            let v_a = act[3].clamp(0.0, pw.v_max);
            let cm = [
                s.m[0] + v_m * dt * act[1].cos(),
                s.m[1] + v_m * dt * act[1].sin(),
            ];
            let ca = [
                s.a[0] + v_a * dt * act[4].cos(),
                s.a[1] + v_a * dt * act[4].sin(),
            ];
            let xi = (!inside(cm)) as u32 + (!inside(ca)) as u32;
            let (m, a) = (clip(cm), clip(ca));
            let em = s.em - dt * (self.power(v_m) + p_t);
            let ea = s.ea - dt * self.power(v_a);
            if !charging && (left(m, em) <= 0.0 || left(a, ea) <= 0.0) {
                option = TERM;
            } else {
                n.m = m;
                n.a = a;
                n.em = em;
                n.ea = ea;
                rate = self.rate(p_t, m, a, g);
                let side = (m[1] - a[1]) * (g[1] - a[1]);
                let side_ok = if charging { side >= 0.0 } else { side > 0.0 };
                valid = side_ok && (m[0] - g[0]).hypot(m[1] - g[1]) <= pw.l_min;
                reward = if valid { rate.powf(rw.kappa_th) } else { 0.0 } + rw.kappa_cb * xi as f64;
            }
        }
        if option == CHARGE {
            let d_h = (s.a[0] - s.m[0]).hypot(s.a[1] - s.m[1]);
            let step = self.v_mee * dt;
            if d_h <= 2.0 * step {
                let mid = [0.5 * (s.m[0] + s.a[0]), 0.5 * (s.m[1] + s.a[1])];
                let cost = dt * self.power(d_h / (2.0 * dt));
                let d = sc.h_m - sc.h_a;
                let p_r = pw.p_c
                    * self.cfg.channel.s_m as f64
                    * self.cfg.channel.s_a as f64
                    * self.alpha(d, d);
                n.m = mid;
                n.a = mid;
                n.em = s.em - cost - pw.p_c * dt;
                n.ea = (s.ea - cost + pw.alpha_c * p_r * dt).min(sc.e_amax_of(self));
            } else {
                let u = [(s.a[0] - s.m[0]) / d_h, (s.a[1] - s.m[1]) / d_h];
                n.m = [s.m[0] + u[0] * step, s.m[1] + u[1] * step];
                n.a = [s.a[0] - u[0] * step, s.a[1] - u[1] * step];
                let cost = dt * self.power(self.v_mee);
                n.em = s.em - cost;
                n.ea = s.ea - cost;
            }
        }
        if option == TERM {
            n.returning = true;
            let step = self.v_mee * dt;
            let mv = |p: [f64; 2], e: f64, landed: bool| -> ([f64; 2], f64, bool) {
                if landed {
                    return (p, e, true);
                }
                let d = (lc[0] - p[0]).hypot(lc[1] - p[1]);
                if d <= step {
                    let cost = if d > 0.0 {
                        dt * self.power(d / dt)
                    } else {
                        0.0
                    };
                    (lc, e - cost, true)
                } else {
                    let u = [(lc[0] - p[0]) / d, (lc[1] - p[1]) / d];
                    (
                        [p[0] + u[0] * step, p[1] + u[1] * step],
                        e - dt * self.power(self.v_mee),
                        false,
                    )
                }
            };
            (n.m, n.em, n.landed_m) = mv(s.m, s.em, s.landed_m);
            (n.a, n.ea, n.landed_a) = mv(s.a, s.ea, s.landed_a);
        }
        let mut reward_option = reward;
        if s.prev == COMM && option != COMM {
            reward_option += rw.kappa_dc;
        }
        let crashed = n.em <= 0.0 || n.ea <= 0.0;
        if crashed {
            reward_option += rw.kappa_po;
        }
        n.prev = option;
        RSlot {
            option,
            state: n,
            rate,
            valid,
            reward,
            reward_option,
            crashed,
            done: crashed || (n.landed_m && n.landed_a),
        }
    }
}

/// Per-env battery capacity lookup (the replay uses the config's).
pub trait AmaxOf {
    fn e_amax_of(&self, r: &Ref) -> f64;
}
impl AmaxOf for airis::config::ScenarioCfg {
    fn e_amax_of(&self, _r: &Ref) -> f64 {
        self.e_amax
    }
}
