//! Configuration: TOML files layered over the embedded default (`configs/paper.toml`), plus
//! `--set section.key=value` overrides, validated with messages that name the source, the key and
//! the value.
//!
//! The embedded default doubles as the schema: a key that it does not have is unknown, and a
//! value must have the type of the default's value (an integer is accepted where a float is
//! expected). Semantic checks (positive energies, H_M > H_A, …) run on the merged result and
//! name the source that last set the offending key. The layering itself is in `config/layering.rs`.

mod layering;

pub use layering::layer_checked;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The default configuration (the paper's charging scenario), embedded in the binary.
pub const DEFAULT_TOML: &str = include_str!("../configs/paper.toml");
pub const DEFAULT_NAME: &str = "configs/paper.toml (embedded default)";

/// Upper bound on K per layout (the GPU layout table has fixed-size rows).
pub const MAX_GNS: usize = 32;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub scenario: ScenarioCfg,
    pub channel: ChannelCfg,
    pub irs: IrsCfg,
    pub power: PowerCfg,
    pub propulsion: PropulsionCfg,
    pub reward: RewardCfg,
    pub train: TrainCfg,
    pub run: RunCfg,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ScenarioCfg {
    pub charging: bool,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub e_th: f64,
    pub x_range: [f64; 2],
    pub y_range: [f64; 2],
    pub station: [f64; 2],
    pub h_m: f64,
    pub h_a: f64,
    pub slot: f64,
    pub n_u: u32,
    pub k: u32,
    pub gn_layout: Vec<[f64; 2]>,
    pub gn_seed: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ChannelCfg {
    pub f_c: f64,
    pub c: f64,
    pub sigma2: f64,
    pub eta_a: f64,
    pub eta_b: f64,
    pub eta_los: f64,
    pub eta_nlos: f64,
    pub s_m: u32,
    pub s_a: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IrsCfg {
    pub kx: u32,
    pub kz: u32,
    pub explicit: bool,
    pub phase_bits: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PowerCfg {
    pub p_tmax: f64,
    pub p_c: f64,
    pub alpha_c: f64,
    pub v_max: f64,
    pub l_min: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PropulsionCfg {
    pub omega: f64,
    pub r: f64,
    pub rho: f64,
    pub s: f64,
    pub a: f64,
    pub v0: f64,
    pub d0: f64,
    pub p0: f64,
    pub pi: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RewardCfg {
    pub kappa_th: f64,
    pub kappa_cb: f64,
    pub kappa_dc: f64,
    pub kappa_po: f64,
}

/// Learning hyper-parameters (MODEL.md §6; `src/learn`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainCfg {
    pub gamma: f64,
    pub tau: f64,
    pub lr_actor: f64,
    pub lr_critic: f64,
    pub lr_option: f64,
    pub batch: u32,
    pub buffer: u32,
    pub hidden: u32,
    pub sigma0_m: [f64; 3],
    pub sigma0_a: [f64; 2],
    pub m_d: u32,
    pub m_f: f64,
    pub decay: f64,
    pub warmup: u32,
    pub q_m: f64,
    pub xi_reg: f64,
    pub option_eps: f64,
    /// Gradient updates per environment step (the update-to-data ratio; the paper's single
    /// environment with one update per slot is 1).
    pub utd: f64,
    /// n of the n-step returns in D_A and D_Ω (1: the paper's one-step targets).
    pub n_step: u32,
    /// Mean number of warm-up slots between random option draws (1: a new random option every
    /// slot); COMM in between, so warm-up episodes cover the whole tour.
    pub warmup_hold: f64,
    /// Exploration noise: "schedule" (one σ for all, the paper's decay) or "per_env" (a fixed
    /// level per environment, drawn from `noise_range` × σ0 at each episode start).
    pub noise: String,
    pub noise_range: [f64; 2],
    /// How actor outputs become actions: "polar" (the paper's speed and heading), "xy" (each
    /// UAV's velocity as a Cartesian vector, its norm clipped to v_max) or "gn_frame" (that vector
    /// in the linked GN's frame at the MUAV: away from the GN and across; see learn::action_head).
    pub action_head: String,
    /// What the learners see: "paper" (the observation as it is), "offset" (the constant height
    /// entries carry the AUAV's offset from the MUAV at 10 m per unit) or "gn_offset" (that offset
    /// in the linked GN's frame; see learn::features).
    pub features: String,
    /// Price of the MUAV's energy in the learners' rewards: λ per joule spent in a slot is
    /// subtracted from r and r_ω (0: the paper's rewards). A Lagrangian price on the budget that
    /// ends the episode, so a CHARGE (p_c·δ = 2500 J) is no longer free to a discounted learner.
    pub energy_price: f64,
    /// Further prices [λ_M, λ_A] per joule of the MUAV's and the AUAV's energy, in the agents'
    /// reward r only (COMM slots). They price flight: hovering (168 W) against cruising at
    /// v_eco (126 W) is worth the slots it saves at the episode's end, which a discounted
    /// critic does not see. r_ω, and with it the choice of CHARGE and TERM, keeps `energy_price`.
    pub comm_energy_price: [f64; 2],
    /// Correlation ρ ∈ [0, 1] of the MUAV's and the AUAV's motion noise, pairwise per component
    /// (0: independent, the paper). Flying together is then explored as often as apart.
    pub joint_noise: f64,
    pub reward_scale: f64,
    pub demo_episodes: u32,
    pub bc_weight: f64,
    pub demo_margin: f64,
    pub pretrain_updates: u32,
    pub dagger: bool,
    pub eval_every: u32,
    pub checkpoint_secs: f64,
}

impl TrainCfg {
    /// Whether any of the teacher-aided recipe's labelled aids is on (demonstrations, BC, the
    /// margin loss, pretraining, DAgger). Pure RL has them all off.
    pub fn aids_on(&self) -> bool {
        self.demo_episodes > 0
            || self.bc_weight != 0.0
            || self.demo_margin != 0.0
            || self.pretrain_updates > 0
            || self.dagger
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunCfg {
    pub backend: String,
}

crate::named_enum! {
    /// Where environments are stepped (`--backend`, `run.backend`).
    pub enum BackendKind: "backend" {
        /// The CPU backend (SIMD, rayon).
        Cpu = "cpu",
        /// The wgpu backend on any adapter, lavapipe included; fails without one.
        Gpu = "gpu",
        /// A real (non-CPU) GPU when one exists and works, else the CPU.
        Auto = "auto",
    }
}

crate::named_enum! {
    /// `train.action_head`: how actor outputs become actions (see learn::action_head).
    pub enum ActionHead: "action head" {
        /// The paper's speed and heading.
        Polar = "polar",
        /// Each UAV's velocity as a Cartesian vector, its norm clipped to v_max.
        Xy = "xy",
        /// That vector in the linked GN's frame at the MUAV.
        GnFrame = "gn_frame",
    }
}

crate::named_enum! {
    /// `train.features`: what the learners see of the observation (see learn::features).
    pub enum Features: "features" {
        /// The observation as it is.
        Paper = "paper",
        /// The constant height entries carry the AUAV's offset from the MUAV.
        Offset = "offset",
        /// That offset in the linked GN's frame.
        GnOffset = "gn_offset",
    }
}

/// A refused configuration: where it came from, which key, which value, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    pub source: String,
    pub key: String,
    pub value: String,
    pub reason: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.source, self.reason)
        } else {
            write!(
                f,
                "{}: {} = {}: {}",
                self.source, self.key, self.value, self.reason
            )
        }
    }
}

impl std::error::Error for ConfigError {}

fn err(
    source: &str,
    key: &str,
    value: impl fmt::Display,
    reason: impl Into<String>,
) -> ConfigError {
    ConfigError {
        source: source.to_string(),
        key: key.to_string(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

impl Config {
    /// Semantic checks; `origin` maps a dotted key to the source that set it.
    fn validate_with(&self, origin: &dyn Fn(&str) -> String) -> Result<(), ConfigError> {
        let positive: [(&str, f64); 25] = [
            ("scenario.e_mmax", self.scenario.e_mmax),
            ("scenario.e_amax", self.scenario.e_amax),
            ("scenario.h_m", self.scenario.h_m),
            ("scenario.h_a", self.scenario.h_a),
            ("scenario.slot", self.scenario.slot),
            ("channel.f_c", self.channel.f_c),
            ("channel.c", self.channel.c),
            ("channel.sigma2", self.channel.sigma2),
            ("channel.eta_a", self.channel.eta_a),
            ("channel.eta_b", self.channel.eta_b),
            ("power.p_tmax", self.power.p_tmax),
            ("power.p_c", self.power.p_c),
            ("power.alpha_c", self.power.alpha_c),
            ("power.v_max", self.power.v_max),
            ("power.l_min", self.power.l_min),
            ("propulsion.omega", self.propulsion.omega),
            ("propulsion.r", self.propulsion.r),
            ("propulsion.rho", self.propulsion.rho),
            ("propulsion.s", self.propulsion.s),
            ("propulsion.a", self.propulsion.a),
            ("propulsion.v0", self.propulsion.v0),
            ("propulsion.d0", self.propulsion.d0),
            ("propulsion.p0", self.propulsion.p0),
            ("propulsion.pi", self.propulsion.pi),
            ("scenario.e_th", self.scenario.e_th.max(f64::MIN_POSITIVE)),
        ];
        for (key, v) in positive {
            if !v.is_finite() {
                return Err(err(&origin(key), key, v, "must be a finite number"));
            }
            if v <= 0.0 {
                return Err(err(&origin(key), key, v, "must be > 0"));
            }
        }
        let finite: [(&str, f64); 9] = [
            ("scenario.e_th", self.scenario.e_th),
            ("channel.eta_los", self.channel.eta_los),
            ("channel.eta_nlos", self.channel.eta_nlos),
            ("reward.kappa_th", self.reward.kappa_th),
            ("reward.kappa_cb", self.reward.kappa_cb),
            ("reward.kappa_dc", self.reward.kappa_dc),
            ("reward.kappa_po", self.reward.kappa_po),
            (
                "scenario.x_range",
                self.scenario.x_range[0] + self.scenario.x_range[1],
            ),
            (
                "scenario.y_range",
                self.scenario.y_range[0] + self.scenario.y_range[1],
            ),
        ];
        for (key, v) in finite {
            if !v.is_finite() {
                return Err(err(&origin(key), key, v, "must be a finite number"));
            }
        }
        let s = &self.scenario;
        if s.e_th < 0.0 {
            return Err(err(
                &origin("scenario.e_th"),
                "scenario.e_th",
                s.e_th,
                "must be ≥ 0",
            ));
        }
        if s.h_m <= s.h_a {
            return Err(err(
                &origin("scenario.h_m"),
                "scenario.h_m",
                s.h_m,
                format!("must be greater than scenario.h_a = {}", s.h_a),
            ));
        }
        for (key, r) in [
            ("scenario.x_range", s.x_range),
            ("scenario.y_range", s.y_range),
        ] {
            if r[0] >= r[1] {
                return Err(err(
                    &origin(key),
                    key,
                    fmt_pair(r),
                    "must be [min, max] with min < max",
                ));
            }
        }
        if s.k == 0 {
            return Err(err(&origin("scenario.k"), "scenario.k", 0, "must be ≥ 1"));
        }
        if s.k > MAX_GNS as u32 {
            return Err(err(
                &origin("scenario.k"),
                "scenario.k",
                s.k,
                format!("at most {} ground nodes are supported", MAX_GNS),
            ));
        }
        if s.n_u == 0 {
            return Err(err(
                &origin("scenario.n_u"),
                "scenario.n_u",
                0,
                "must be ≥ 1",
            ));
        }
        let inside = |p: [f64; 2]| {
            p[0].is_finite()
                && p[1].is_finite()
                && p[0] >= s.x_range[0]
                && p[0] <= s.x_range[1]
                && p[1] >= s.y_range[0]
                && p[1] <= s.y_range[1]
        };
        if !inside(s.station) {
            return Err(err(
                &origin("scenario.station"),
                "scenario.station",
                fmt_pair(s.station),
                "station lies outside the area (scenario.x_range × scenario.y_range)",
            ));
        }
        if !s.gn_layout.is_empty() {
            if s.gn_layout.len() != s.k as usize {
                // Blame whichever of the two keys the user touched last.
                let src = match (origin("scenario.k"), origin("scenario.gn_layout")) {
                    (k, l) if l == DEFAULT_NAME => k,
                    (_, l) => l,
                };
                return Err(err(
                    &src,
                    "scenario.gn_layout",
                    format!("[{} points]", s.gn_layout.len()),
                    format!("layout length must equal scenario.k = {}", s.k),
                ));
            }
            for (i, p) in s.gn_layout.iter().enumerate() {
                if !inside(*p) {
                    return Err(err(
                        &origin("scenario.gn_layout"),
                        &format!("scenario.gn_layout[{i}]"),
                        fmt_pair(*p),
                        "ground node lies outside the area",
                    ));
                }
            }
        }
        let ch = &self.channel;
        for (key, v) in [("channel.s_m", ch.s_m), ("channel.s_a", ch.s_a)] {
            if v == 0 {
                return Err(err(&origin(key), key, v, "must be ≥ 1"));
            }
        }
        for (key, v) in [("irs.kx", self.irs.kx), ("irs.kz", self.irs.kz)] {
            if v == 0 || v > 64 {
                return Err(err(&origin(key), key, v, "must be in 1..=64"));
            }
        }
        if self.irs.phase_bits > 8 {
            return Err(err(
                &origin("irs.phase_bits"),
                "irs.phase_bits",
                self.irs.phase_bits,
                "must be in 0..=8 (0 = continuous phases)",
            ));
        }
        if self.power.alpha_c > 1.0 {
            return Err(err(
                &origin("power.alpha_c"),
                "power.alpha_c",
                self.power.alpha_c,
                "conversion efficiency must be ≤ 1",
            ));
        }
        let t = &self.train;
        let unit: [(&str, f64); 3] = [
            ("train.gamma", t.gamma),
            ("train.tau", t.tau),
            ("train.decay", t.decay),
        ];
        for (key, v) in unit {
            if !(v > 0.0 && v <= 1.0) {
                return Err(err(&origin(key), key, v, "must be in (0, 1]"));
            }
        }
        if t.warmup > t.buffer {
            return Err(err(
                &origin("train.warmup"),
                "train.warmup",
                t.warmup,
                format!(
                    "warm-up waits for D_Ω to hold this many transitions, but train.buffer = {} holds fewer: it would never end",
                    t.buffer
                ),
            ));
        }
        if t.n_step == 0 || t.n_step > 64 {
            return Err(err(
                &origin("train.n_step"),
                "train.n_step",
                t.n_step,
                "must be in 1..=64",
            ));
        }
        if t.warmup_hold.is_nan() || t.warmup_hold < 1.0 {
            return Err(err(
                &origin("train.warmup_hold"),
                "train.warmup_hold",
                t.warmup_hold,
                "must be at least 1 (slots)",
            ));
        }
        // The string-valued choices: (key, value, the names it accepts).
        let choices: [(&str, &str, &[&str]); 4] = [
            ("train.noise", &t.noise, &["schedule", "per_env"]),
            ("train.action_head", &t.action_head, ActionHead::NAMES),
            ("train.features", &t.features, Features::NAMES),
            ("run.backend", &self.run.backend, BackendKind::NAMES),
        ];
        for (key, value, names) in choices {
            if !names.contains(&value) {
                let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
                return Err(err(
                    &origin(key),
                    key,
                    format!("{value:?}"),
                    format!("must be {}", quoted.join(" or ")),
                ));
            }
        }
        let [lo, hi] = t.noise_range;
        if !(lo >= 0.0 && hi >= lo) {
            return Err(err(
                &origin("train.noise_range"),
                "train.noise_range",
                fmt_pair(t.noise_range),
                "must be [lo, hi] with 0 ≤ lo ≤ hi",
            ));
        }
        for (key, v) in [
            ("train.option_eps", t.option_eps),
            ("train.joint_noise", t.joint_noise),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(err(&origin(key), key, v, "must be in [0, 1]"));
            }
        }
        if t.reward_scale <= 0.0 {
            return Err(err(
                &origin("train.reward_scale"),
                "train.reward_scale",
                t.reward_scale,
                "must be positive",
            ));
        }
        if ![64, 128, 256].contains(&t.hidden) {
            return Err(err(
                &origin("train.hidden"),
                "train.hidden",
                t.hidden,
                "must be 64, 128 or 256",
            ));
        }
        for (key, v) in [("train.batch", t.batch), ("train.buffer", t.buffer)] {
            if v == 0 {
                return Err(err(&origin(key), key, v, "must be at least 1"));
            }
        }
        let nonneg: [(&str, f64); 13] = [
            ("train.lr_actor", t.lr_actor),
            ("train.lr_critic", t.lr_critic),
            ("train.lr_option", t.lr_option),
            ("train.m_f", t.m_f - f64::MIN_POSITIVE),
            ("train.q_m", t.q_m),
            ("train.utd", t.utd),
            ("train.energy_price", t.energy_price),
            (
                "train.comm_energy_price",
                t.comm_energy_price[0].min(t.comm_energy_price[1]),
            ),
            ("train.bc_weight", t.bc_weight),
            ("train.demo_margin", t.demo_margin),
            ("train.checkpoint_secs", t.checkpoint_secs),
            (
                "train.sigma0_m",
                t.sigma0_m.iter().cloned().fold(f64::INFINITY, f64::min),
            ),
            (
                "train.sigma0_a",
                t.sigma0_a.iter().cloned().fold(f64::INFINITY, f64::min),
            ),
        ];
        for (key, v) in nonneg {
            if v < 0.0 {
                return Err(err(&origin(key), key, v, "must not be negative"));
            }
        }
        Ok(())
    }

    /// Re-validates a config built in code (e.g. a sweep point).
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_with(&|_| "config".to_string())
    }

    /// The config as TOML text (written next to results so a run can be reproduced).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }
}

fn fmt_pair(p: [f64; 2]) -> String {
    format!("[{}, {}]", p[0], p[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(s: &str) -> Result<Config, ConfigError> {
        Config::load(None, &[s.to_string()])
    }

    #[test]
    fn embedded_default_is_the_paper() {
        let c = Config::default_paper();
        assert_eq!(c.scenario.e_mmax, 35000.0);
        assert_eq!(c.scenario.gn_layout.len(), 10);
        assert!(c.scenario.charging);
    }

    #[test]
    fn set_overrides_and_widens_integers() {
        let c = set("scenario.e_mmax=40000").unwrap();
        assert_eq!(c.scenario.e_mmax, 40000.0);
        let c = set("run.backend=cpu").unwrap();
        assert_eq!(c.run.backend, "cpu");
    }

    /// Regression (pure-RL issue, defect 6): warm-up waits for D_Ω to hold `train.warmup` rows,
    /// which a smaller buffer never does, so the run stayed random forever.
    #[test]
    fn warmup_longer_than_the_buffer_is_refused() {
        let e = Config::load(
            None,
            &["train.buffer=1000".into(), "train.warmup=1001".into()],
        )
        .unwrap_err();
        assert_eq!((e.key.as_str(), e.value.as_str()), ("train.warmup", "1001"));
        assert!(e.reason.contains("never end"), "{e}");
        assert!(e.to_string().contains("--set train.warmup=1001"), "{e}");
        assert!(Config::load(None, &["train.warmup=30000".into()]).is_ok());
        for bad in [
            "train.n_step=0",
            "train.warmup_hold=0.5",
            "train.noise=\"pink\"",
            "train.action_head=\"spherical\"",
            "train.features=\"all\"",
            "train.noise_range=[0.5, 0.1]",
            "train.energy_price=-1",
            "train.utd=-1",
        ] {
            let e = set(bad).unwrap_err();
            assert!(bad.starts_with(&e.key), "{bad}: {e}");
        }
    }

    #[test]
    fn unknown_key_is_named() {
        let e = set("scenario.e_max=1").unwrap_err();
        assert_eq!(e.key, "scenario.e_max");
        assert!(e.reason.contains("unknown"), "{e}");
        assert!(e.to_string().contains("--set scenario.e_max=1"));
    }

    #[test]
    fn wrong_type_is_named() {
        let e = set("scenario.k=\"ten\"").unwrap_err();
        assert_eq!(e.key, "scenario.k");
        assert!(e.reason.contains("wrong type"), "{e}");
        let e = set("scenario.charging=3").unwrap_err();
        assert_eq!(e.key, "scenario.charging");
    }

    #[test]
    fn impossible_values_are_refused() {
        for (s, key) in [
            ("scenario.e_mmax=-1", "scenario.e_mmax"),
            ("scenario.e_amax=0", "scenario.e_amax"),
            ("power.p_tmax=0", "power.p_tmax"),
            ("scenario.h_m=90", "scenario.h_m"),
            ("scenario.k=0", "scenario.k"),
            ("scenario.station=[-120.0, 0.0]", "scenario.station"),
            ("scenario.e_mmax=nan", "scenario.e_mmax"),
            ("scenario.e_mmax=inf", "scenario.e_mmax"),
            ("scenario.k=9", "scenario.gn_layout"),
            (
                "scenario.gn_layout=[[0.0, 0.0], [150.0, 0.0]]",
                "scenario.gn_layout",
            ),
            ("run.backend=tpu", "run.backend"),
        ] {
            let e = set(s).unwrap_err();
            assert!(e.key.starts_with(key), "{s}: got key {} ({e})", e.key);
            assert!(e.source.contains(s), "{s}: source {}", e.source);
        }
    }

    #[test]
    fn random_layout_needs_no_points() {
        let c = Config::load(
            None,
            &["scenario.gn_layout=[]".into(), "scenario.k=4".into()],
        )
        .unwrap();
        assert!(c.scenario.gn_layout.is_empty());
        assert_eq!(c.scenario.k, 4);
    }
}
