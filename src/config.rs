//! Configuration: TOML files layered over the embedded default (`configs/paper.toml`), plus
//! `--set section.key=value` overrides, validated with messages that name the source, the key and
//! the value.
//!
//! The embedded default doubles as the schema: a key that it does not have is unknown, and a
//! value must have the type of the default's value (an integer is accepted where a float is
//! expected). Semantic checks (positive energies, H_M > H_A, …) run on the merged result and
//! name the source that last set the offending key. The layering itself is in `config/layering.rs`,
//! the table of checks (one rule per key) in `config/validate.rs`.

mod layering;
mod validate;

pub use layering::layer_checked;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The default configuration (the paper's charging scenario), embedded in the binary.
pub const DEFAULT_TOML: &str = include_str!("../configs/paper.toml");
/// How messages name the embedded default as a source.
pub const DEFAULT_NAME: &str = "configs/paper.toml (embedded default)";

/// Upper bound on K per layout (the GPU layout table has fixed-size rows).
pub const MAX_GNS: usize = 32;

/// The whole configuration; one section per TOML table. Every field is documented with its
/// unit, meaning, paper symbol and the embedded default (`configs/paper.toml`); the model behind
/// them is `docs/MODEL.md` (section numbers below refer to it).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// `[scenario]`: area, altitudes, slots, batteries and ground nodes (MODEL.md §1.1, §1.3).
    pub scenario: ScenarioCfg,
    /// `[channel]`: carrier, noise, path-loss fit and antenna counts (MODEL.md §2.1).
    pub channel: ChannelCfg,
    /// `[irs]`: the IRS array and its phase shifters (MODEL.md §2.2).
    pub irs: IrsCfg,
    /// `[power]`: transmit and charging powers, speed limit, coverage radius.
    pub power: PowerCfg,
    /// `[propulsion]`: the rotary-wing power model of both UAVs (MODEL.md §2.4).
    pub propulsion: PropulsionCfg,
    /// `[reward]`: the reward constants κ (MODEL.md §4).
    pub reward: RewardCfg,
    /// `[train]`: learning hyper-parameters (MODEL.md §6).
    pub train: TrainCfg,
    /// `[run]`: where the environments run.
    pub run: RunCfg,
    /// `[env_dist]`: a distribution of scenarios, one drawn for each environment at every reset
    /// (MODEL.md §1.7). Off by default: every environment flies `[scenario]`.
    pub env_dist: EnvDistCfg,
}

/// A distribution of scenarios around `[scenario]` (the base): each environment draws its GN
/// layout, K and batteries from its own random stream at every reset (MODEL.md §1.7).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EnvDistCfg {
    /// Draw scenarios (true) or fly `[scenario]` in every environment (false). Default false.
    pub enabled: bool,
    /// Random layouts come from `scenario.gn_seed` values in [lo, hi) (half-open), drawn
    /// uniformly, or taken in turn with `sequential`. Default [0, 1000000).
    pub layout_seeds: [u64; 2],
    /// K, drawn uniformly in lo..=hi (1..=32). Default [10, 10].
    pub k: [u32; 2],
    /// Probability of the base layout (`scenario.gn_layout`, or its seeded layout) instead of a
    /// random one; it keeps the base's K. Default 0.
    pub canonical: f64,
    /// E_Mmax range [lo, hi] (J), drawn uniformly. Default [30000, 45000] (Table 4's).
    pub e_mmax: [f64; 2],
    /// E_Amax range [lo, hi] (J), drawn uniformly. Default [5000, 15000] (Table 4's).
    pub e_amax: [f64; 2],
    /// A list of [E_Mmax, E_Amax] pairs (J); when not empty it replaces both ranges, one pair
    /// drawn uniformly (or taken in turn with `sequential`). Default [].
    pub batteries: Vec<[f64; 2]>,
    /// Environment i takes layout seed lo + i (mod the range) and pair i (mod the list) instead
    /// of random ones: a fixed, enumerated benchmark. Default false.
    pub sequential: bool,
    /// Layout seeds reserved for evaluation, [lo, hi): a training distribution may not draw from
    /// them, and a held-out one (`heldout`) only draws from them. Default [1000000, 2000000).
    pub heldout_seeds: [u64; 2],
    /// This distribution is a held-out benchmark: its layout seeds lie in `heldout_seeds`, and
    /// `airis train` refuses it. Default false.
    pub heldout: bool,
}

/// Scenario geometry, time and energy (paper Table 3; MODEL.md §1.1, §1.3).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ScenarioCfg {
    /// P2 (true: the MUAV may charge the AUAV; options CHARGE, COMM, TERM) or P1 (false: COMM
    /// only, the episode ends by the safety rule of MODEL.md §3.5). Default true.
    pub charging: bool,
    /// E_Mmax: MUAV battery capacity (J); the MUAV starts full. Default 35000.
    pub e_mmax: f64,
    /// E_Amax: AUAV battery capacity (J); the AUAV starts full. Default 15000.
    pub e_amax: f64,
    /// E_th: MUAV energy (J) at or below which TERM may be chosen (the learners' TERM mask and
    /// the random policy). Default 5000, 2 p_c δ (two transfer slots).
    pub e_th: f64,
    /// Area along x, [min, max] (m); crossing it is the cross-border penalty. Default [−100, 100].
    pub x_range: [f64; 2],
    /// Area along y, [min, max] (m). Default [−100, 100].
    pub y_range: [f64; 2],
    /// l_C: charging station, take-off and landing point (x, y) (m); inside the area.
    /// Default (−75, 0).
    pub station: [f64; 2],
    /// H_M: MUAV altitude (m), above H_A. Default 100.
    pub h_m: f64,
    /// H_A: AUAV (IRS) altitude (m). Default 98.
    pub h_a: f64,
    /// δ: slot length (s). Default 0.5.
    pub slot: f64,
    /// N_u: link switch period (slots); each GN of the tour is linked for N_u slots. Default 30.
    pub n_u: u32,
    /// K: number of ground nodes, 1..=32 ([`MAX_GNS`]). Default 10.
    pub k: u32,
    /// GN positions [[x, y], …] (m), exactly K points inside the area; empty: K points drawn
    /// uniformly in [−90, 90]² from `gn_seed`. Default: the canonical 10-point layout (§1.3).
    pub gn_layout: Vec<[f64; 2]>,
    /// Seed of a random layout (only read when `gn_layout` is empty). Default 0.
    pub gn_seed: u64,
    /// The return guard in P2 too (MODEL.md §3.5): a COMM or CHARGE slot after which either
    /// UAV could no longer fly home is not executed and the return starts instead, so no episode
    /// crashes. P1 always has it (the paper's rule); P2 has it only when asked, as a departure
    /// from the paper (false reproduces it). Default false.
    pub return_guard: bool,
}

/// Radio channel (paper Table 3; MODEL.md §2.1–§2.3).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ChannelCfg {
    /// f_c: carrier frequency (Hz); λ = c / f_c. Default 1e9 (λ = 0.3 m).
    pub f_c: f64,
    /// c: speed of light [m/s]. Default 3e8.
    pub c: f64,
    /// σ²: receiver noise power (W). Default 1e-13.
    pub sigma2: f64,
    /// η_a: PLoS (Al-Hourani) fit constant, for an elevation angle in degrees. Default 12.08.
    pub eta_a: f64,
    /// η_b: PLoS fit constant [1/degree]. Default 0.11.
    pub eta_b: f64,
    /// η_LoS: excess path loss of a line-of-sight link (dB). Default 1.6.
    pub eta_los: f64,
    /// η_NLoS: excess path loss of a non-line-of-sight link (dB). Default 23.
    pub eta_nlos: f64,
    /// S_M: MUAV antennas (its MRT array gain). Default 128.
    pub s_m: u32,
    /// S_A: AUAV energy-receiving antennas (the charging link's gain). Default 128.
    pub s_a: u32,
}

/// The IRS on the AUAV (MODEL.md §2.2).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IrsCfg {
    /// K_x: IRS elements along x, 1..=64; S_R = K_x K_z. Default 8.
    pub kx: u32,
    /// K_z: IRS elements along z, 1..=64. Default 16.
    pub kz: u32,
    /// Sum the element phasors one by one instead of using the closed form S_R² (the same value
    /// with continuous phases; b-bit phases always take this path). Default false.
    pub explicit: bool,
    /// b: phase-shifter resolution in bits, 0..=8; b ≥ 1 quantises the ideal phases to 2^b
    /// levels and implies `explicit`; 0: continuous phases. Default 0.
    pub phase_bits: u32,
}

/// Powers and motion limits (paper Table 3).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PowerCfg {
    /// p_tmax: maximum MUAV transmit power (W); p_t ∈ [0, p_tmax]. Default 10.
    pub p_tmax: f64,
    /// p_c: charging transmit power (W); the MUAV pays p_c δ per transfer slot. Default 5000.
    pub p_c: f64,
    /// α_c: RF-to-DC conversion efficiency of the AUAV's harvester, in (0, 1]. Default 0.9.
    pub alpha_c: f64,
    /// v_max: maximum horizontal speed of either UAV [m/s]. Default 20.
    pub v_max: f64,
    /// l_min: coverage radius (m); a slot is valid only with the MUAV this close (horizontally)
    /// to the linked GN. Default 25.
    pub l_min: f64,
}

/// Rotary-wing propulsion power P(v) of both UAVs (paper Table 1; MODEL.md §2.4).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PropulsionCfg {
    /// Ω: blade angular velocity [rad/s]. Default 300.
    pub omega: f64,
    /// R: rotor radius (m). Default 0.4.
    pub r: f64,
    /// ρ: air density [kg/m³]. Default 1.225.
    pub rho: f64,
    /// s: rotor solidity (dimensionless). Default 0.05.
    pub s: f64,
    /// A: rotor disc area \[m²\]. Default 0.503.
    pub a: f64,
    /// v0: mean rotor induced velocity in hover [m/s]. Default 4.03.
    pub v0: f64,
    /// d0: fuselage drag ratio (dimensionless). Default 0.6.
    pub d0: f64,
    /// P0: blade profile power in hover (W). Default 79.86.
    pub p0: f64,
    /// Pi: induced power in hover (W). Default 88.63.
    pub pi: f64,
}

/// Reward constants (paper Table 3; MODEL.md §4.1, §4.2).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RewardCfg {
    /// κ_th: throughput reward exponent, r_th = R^κ_th on valid COMM slots. Default 1.2.
    pub kappa_th: f64,
    /// κ_cb: cross-border penalty per UAV that tried to leave the area in a COMM slot.
    /// Default −5.
    pub kappa_cb: f64,
    /// κ_dc: option-reward penalty for leaving COMM (a slot after COMM that is not COMM).
    /// Default −5.
    pub kappa_dc: f64,
    /// κ_po: option-reward penalty for a power-off (a battery at or below 0). Default −1000.
    pub kappa_po: f64,
}

/// Learning hyper-parameters (paper Table 3, lower half; MODEL.md §6; `src/learn`). Keys marked
/// "not in the paper" are neutral at their defaults unless said otherwise.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainCfg {
    /// γ: discount factor, in (0, 1]. Default 0.95.
    pub gamma: f64,
    /// τ: soft target update, target ← (1 − τ) target + τ online, in (0, 1]. Default 0.001.
    pub tau: f64,
    /// Adam learning rate of the actors (and OC's Gaussian policy). Default 1e-3.
    pub lr_actor: f64,
    /// Adam learning rate of the critic. Default 1e-3.
    pub lr_critic: f64,
    /// Adam learning rate of the option level, Q_Ω and β. Default 1e-3.
    pub lr_option: f64,
    /// Minibatch size (rows). Default 128.
    pub batch: u32,
    /// Capacity of each of the buffers D_A and D_Ω (rows). Default 30000.
    pub buffer: u32,
    /// Width of the two hidden ReLU layers of every network: 64, 128 or 256 (not in the paper,
    /// whose figure is empty). Default 256.
    pub hidden: u32,
    /// σ0 of the MUAV: initial exploration noise of (v, az, p_t) in actor units.
    /// Default [0.15, 0.3, 0.15].
    pub sigma0_m: [f64; 3],
    /// σ0 of the AUAV: initial exploration noise of (v, az) in actor units. Default [0.15, 0.3].
    pub sigma0_a: [f64; 2],
    /// M_d: episode from which σ decays [episodes finished by all environments since the
    /// policy started acting; warm-up episodes do not count]. Default 1000.
    pub m_d: u32,
    /// M_f: decay period (episodes), σ = σ0 · decay^((e − M_d) / M_f); > 0. Default 2.
    pub m_f: f64,
    /// The σ decay factor per M_f episodes, in (0, 1]. Default 0.99.
    pub decay: f64,
    /// Warm-up: random options and actions until D_Ω holds this many rows; at most `buffer`.
    /// Default 30000 (the paper's "until D_Ω is full").
    pub warmup: u32,
    /// q_m: the TERM mask constant subtracted from Q_Ω(TERM) while E_M > E_th; accepted but not
    /// read (TERM is left out of the argmax instead, i.e. q_m → ∞; MODEL.md §6.5). Default 1e6.
    pub q_m: f64,
    /// ξ_reg: regulariser added to the advantage in the β loss. Default 0 (paper).
    pub xi_reg: f64,
    /// ε of an ε-greedy choice among the allowed options while exploring, scaled like σ, in
    /// [0, 1] (not in the paper). Default 0.
    pub option_eps: f64,
    /// Gradient updates per environment step (the update-to-data ratio; the paper's single
    /// environment with one update per slot is 1). Default 1.
    pub utd: f64,
    /// n of the n-step returns in D_A and D_Ω, 1..=64 (1: the paper's one-step targets).
    /// Default 1.
    pub n_step: u32,
    /// Mean number of warm-up slots between random option draws, ≥ 1 (1: a new random option
    /// every slot, the paper); COMM in between, so warm-up episodes cover the whole tour.
    /// Default 10 (the one knob not neutral at its default).
    pub warmup_hold: f64,
    /// Exploration noise: "schedule" (one σ for all, the paper's decay) or "per_env" (a fixed
    /// level per environment, drawn from `noise_range` × σ0 at each episode start).
    /// Default "schedule".
    pub noise: String,
    /// "per_env" noise: each environment's level is drawn uniformly in [lo, hi] (a multiple of
    /// σ0), 0 ≤ lo ≤ hi. Default [0.2, 1.0].
    pub noise_range: [f64; 2],
    /// How actor outputs become actions: "polar" (the paper's speed and heading), "xy" (each
    /// UAV's velocity as a Cartesian vector, its norm clipped to v_max) or "gn_frame" (that vector
    /// in the linked GN's frame at the MUAV: away from the GN and across; see
    /// [`crate::learn::action_head`]). Default "polar".
    pub action_head: String,
    /// What the learners see: "paper" (the observation as it is), "offset" (the constant height
    /// entries carry the AUAV's offset from the MUAV at 10 m per unit) or "gn_offset" (that offset
    /// in the linked GN's frame; see [`crate::learn::features`]). Default "paper".
    pub features: String,
    /// Price λ [reward per J] of the MUAV's energy in the learners' rewards: λ per joule spent in
    /// a slot is subtracted from r and r_ω (0: the paper's rewards). A Lagrangian price on the
    /// budget that ends the episode, so a CHARGE (p_c·δ = 2500 J) is no longer free to a
    /// discounted learner. Default 0.
    pub energy_price: f64,
    /// Further prices [λ_M, λ_A] [reward per J] of the MUAV's and the AUAV's energy, in the
    /// agents' reward r only (COMM slots). They price flight: hovering (168 W) against cruising
    /// at v_eco (126 W) is worth the slots it saves at the episode's end, which a discounted
    /// critic does not see. r_ω, and with it the choice of CHARGE and TERM, keeps
    /// `energy_price`. Default [0, 0].
    pub comm_energy_price: [f64; 2],
    /// Correlation ρ ∈ [0, 1] of the MUAV's and the AUAV's motion noise, pairwise per component
    /// (0: independent, the paper). Flying together is then explored as often as apart.
    /// Default 0.
    pub joint_noise: f64,
    /// Clipped double Q (TD3; not in the paper): a second intra-option critic, and the TD target
    /// from the smaller of the two target critics. Default false.
    pub twin_critic: bool,
    /// LayerNorm (no affine) on every hidden layer of the intra-option critics, before the ReLU
    /// (FastTD3, PQN; not in the paper). Default false.
    pub critic_layer_norm: bool,
    /// Factor applied to every reward inside the learning targets, > 0 (not in the paper; the
    /// reported metrics are unscaled). Default 1.
    pub reward_scale: f64,
    /// Aid (not in the paper): teacher episodes pre-loaded into D_A and D_Ω as protected
    /// demonstrations. Default 0.
    pub demo_episodes: u32,
    /// Aid: weight of the actors' behaviour-cloning loss toward the teacher's actions.
    /// Default 0.
    pub bc_weight: f64,
    /// Aid: weight of the DQfD large-margin loss of Q_Ω toward the teacher's option. Default 0.
    pub demo_margin: f64,
    /// Aid: gradient updates on the demonstrations alone before the first interaction.
    /// Default 0.
    pub pretrain_updates: u32,
    /// Aid: label the agent's own transitions with the teacher's choice too (DAgger).
    /// Default false.
    pub dagger: bool,
    /// Greedy evaluation every this many finished episodes (0: off); writes `eval.csv` and keeps
    /// the best policy in `DIR/best/`. Default 0.
    pub eval_every: u32,
    /// Scenarios of each periodic evaluation: 1 flies `[scenario]`; more, with `env_dist`
    /// enabled, a fixed validation set of that many draws of the training distribution (never
    /// held-out layouts), `best/` chosen by fewest crashes, then mean throughput. Default 1.
    pub eval_envs: u32,
    /// Share of those validation draws flown on the canonical layout (`[scenario]`'s), in
    /// [0, 1]; negative: the training distribution's `env_dist.canonical`. A larger share ranks
    /// policies on the paper's own scenario (a named member of the distribution) with more
    /// draws, its batteries still drawn from the training ranges; training is unchanged.
    /// Default −1.
    pub eval_canonical: f64,
    /// Checkpoint period (s) of wall time (a checkpoint is also written at the end).
    /// Default 180.
    pub checkpoint_secs: f64,
    /// A staged recipe in one run: entries `"EPISODE KEY=VALUE"`, in order, EPISODE never
    /// decreasing. Once EPISODE episodes have finished, the run goes on with KEY set to VALUE,
    /// exactly as a `train --from` fork of its checkpoint at that step would (so KEY must be one
    /// of [`FORKABLE_KEYS`]); unlike a chain of forks it stays one folder with one `best/`.
    /// Default [] (one stage).
    pub stages: Vec<String>,
}

/// Training keys a fork (`train --from`) or a stage (`train.stages`) may change: none of them
/// changes a network's or a buffer's shape, or what a stored row means.
pub const FORKABLE_KEYS: &[&str] = &[
    "train.gamma",
    "train.tau",
    "train.lr_actor",
    "train.lr_critic",
    "train.lr_option",
    "train.batch",
    "train.option_eps",
    "train.joint_noise",
    "train.utd",
    "train.noise_range",
    "train.energy_price",
    "train.comm_energy_price",
    "train.xi_reg",
    "train.eval_every",
    "train.eval_envs",
    "train.eval_canonical",
    "train.checkpoint_secs",
    "run.backend",
];

/// One entry of `train.stages`: from episode `at` on, the run has `set` (a `--set KEY=VALUE`).
#[derive(Clone, Debug, PartialEq)]
pub struct Stage {
    pub at: u64,
    pub set: String,
}

impl Stage {
    /// Parses `"EPISODE KEY=VALUE"`; the reason names what is wrong.
    pub fn parse(entry: &str) -> Result<Stage, String> {
        let form = "expected \"EPISODE KEY=VALUE\", e.g. \"1000 train.option_eps=0\"";
        let (ep, set) = entry
            .trim()
            .split_once(char::is_whitespace)
            .ok_or_else(|| form.to_string())?;
        let at: u64 = ep
            .parse()
            .map_err(|_| format!("{ep:?} is not an episode count; {form}"))?;
        if at == 0 {
            return Err(
                "the episode must be at least 1 (episode 0 is the run's own config)".into(),
            );
        }
        let set = set.trim();
        let (key, _) = set.split_once('=').ok_or_else(|| form.to_string())?;
        let key = key.trim();
        if !FORKABLE_KEYS.contains(&key) {
            return Err(format!(
                "a stage may change only a key a fork may change ({}), not {key}",
                FORKABLE_KEYS.join(", ")
            ));
        }
        Ok(Stage {
            at,
            set: set.to_string(),
        })
    }
}

impl TrainCfg {
    /// `train.stages` parsed (the config is validated, so every entry parses).
    pub fn stage_list(&self) -> Vec<Stage> {
        self.stages
            .iter()
            .map(|e| Stage::parse(e).expect("validated stage"))
            .collect()
    }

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

/// Execution settings (no model meaning).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunCfg {
    /// Where environments are stepped: "cpu", "gpu" or "auto" (a real GPU if one works, else
    /// the CPU; see [`BackendKind`]); `--backend` overrides it. Default "auto".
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
        /// For one policy over many scenarios: that offset, the next GN, energies in joules.
        Scenario = "scenario",
        /// `scenario` with the link clock (slots until the linked GN changes) in place of the
        /// AUAV's leftover energy.
        ScenarioClock = "scenario_clock",
        /// `scenario_clock` with the next GN given as its offset from the MUAV in the linked
        /// GN's frame (the `gn_frame` head's), not as a position.
        ScenarioFrame = "scenario_frame",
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

    /// The bug: `airis eval --set scenario.e_mmax=1e12` never ended (a flying slot's drain is
    /// below the f32 charge's rounding there, so the battery never empties). Every way a battery
    /// comes in is held to `scenario::max_battery` (≈ 1.06e7 J at the defaults); just below it
    /// is taken, and a UAV that drains more per slot (twice P0) moves the limit up.
    #[test]
    fn batteries_too_large_for_the_f32_charge_are_refused() {
        let default = Config::load(None, &[]).unwrap();
        let limit = crate::scenario::max_battery(&default);
        assert!((9.0e6..1.2e7).contains(&limit), "{limit}");
        for (s, key) in [
            ("scenario.e_mmax=1e12".to_string(), "scenario.e_mmax"),
            ("scenario.e_amax=2e7".to_string(), "scenario.e_amax"),
            (
                "env_dist.e_mmax=[30000.0, 1e9]".to_string(),
                "env_dist.e_mmax",
            ),
            ("env_dist.e_amax=[1e8, 1e9]".to_string(), "env_dist.e_amax"),
            (
                "env_dist.batteries=[[35000.0, 15000.0], [35000.0, 1e13]]".to_string(),
                "env_dist.batteries[1]",
            ),
        ] {
            let e = set(&s).unwrap_err();
            assert_eq!(e.key, key, "{s}: {e}");
            assert!(e.reason.contains("J: the f32 charge"), "{s}: {e}");
        }
        let below = format!("scenario.e_mmax={}", 0.99 * limit);
        set(&below).unwrap();
        // At the limit an episode stays far inside what the slot counter and the kernels'
        // fast path take (`lanes::FAST_SLOT_LIMIT`).
        let sc = crate::scenario::Scenario::from_config(&default);
        let slots = crate::env::episode::max_episode_slots_at(&sc, limit as f32);
        assert!(slots < crate::env::lanes::FAST_SLOT_LIMIT as u64, "{slots}");
        let p0 = default.propulsion.p0;
        let heavier = Config::load(
            None,
            &[
                format!("propulsion.p0={}", 2.0 * p0),
                format!("scenario.e_mmax={}", 1.2 * limit),
            ],
        );
        assert!(heavier.is_ok(), "{heavier:?}");
    }

    /// The bug: `--set train.buffer=1000000000000` (too large for its u32) was reported without
    /// a key and blamed on the embedded default.
    #[test]
    fn an_integer_too_large_for_its_field_is_named_with_its_source() {
        let e = set("train.buffer=1000000000000").unwrap_err();
        assert_eq!(e.key, "train.buffer", "{e}");
        assert!(e.source.contains("--set train.buffer="), "{e}");
        assert!(e.reason.contains("expected u32"), "{e}");
    }

    /// The bugs: `train.buffer = 4000000000` aborted `airis train` on a 608 GB allocation, and
    /// a large `train.batch` (or one a stage sets) met the OOM killer. The learner's memory is
    /// estimated first and refused by the key of its largest part.
    #[test]
    fn a_learner_too_large_for_memory_is_refused_by_its_largest_part() {
        let avail = Some(8u128 << 30);
        let default = Config::load(None, &[]).unwrap();
        default.check_learner_fits("c", avail).unwrap();
        default.check_learner_fits("c", None).unwrap(); // nothing known: nothing refused
        for (s, key, value) in [
            ("train.buffer=4000000000", "train.buffer", "4000000000"),
            ("train.batch=100000000", "train.batch", "100000000"),
            (
                "train.eval_envs=4000000000",
                "train.eval_envs",
                "4000000000",
            ),
            (
                r#"train.stages=["10 train.batch=100000000"]"#,
                "train.batch",
                "100000000",
            ),
        ] {
            let e = set(s).unwrap().check_learner_fits("c", avail).unwrap_err();
            assert_eq!((e.key.as_str(), e.value.as_str()), (key, value), "{s}: {e}");
            assert!(e.reason.contains("bytes (8.0 GiB) are available"), "{e}");
        }
    }

    /// `train.stages` entries that cannot run are refused before anything starts, the entry
    /// (`train.stages[i]`) and the value named; a valid list parses in order.
    #[test]
    fn bad_stages_are_refused_by_entry() {
        for (s, key, why) in [
            (
                r#"train.stages=["1000"]"#,
                "train.stages[0]",
                "EPISODE KEY=VALUE",
            ),
            (
                r#"train.stages=["x train.utd=1"]"#,
                "train.stages[0]",
                "episode count",
            ),
            (
                r#"train.stages=["0 train.utd=1"]"#,
                "train.stages[0]",
                "at least 1",
            ),
            (
                r#"train.stages=["10 train.hidden=64"]"#,
                "train.stages[0]",
                "not train.hidden",
            ),
            (
                r#"train.stages=["10 train.option_eps=2"]"#,
                "train.stages[0]",
                "train.option_eps",
            ),
            (
                r#"train.stages=["20 train.utd=1", "10 train.utd=2"]"#,
                "train.stages[1]",
                "after a stage at episode 20",
            ),
            (r#"train.stages=[1000]"#, "train.stages", "array of strings"),
        ] {
            let e = set(s).unwrap_err();
            assert_eq!(e.key, key, "{s}: {e}");
            assert!(e.to_string().contains(why), "{s}: {e}");
        }
        let c = set(
            r#"train.stages=["10 train.utd=1", "10 train.option_eps=0", "30 train.gamma=0.99"]"#,
        )
        .unwrap();
        let at: Vec<u64> = c.train.stage_list().iter().map(|s| s.at).collect();
        assert_eq!(at, [10, 10, 30]);
        assert_eq!(c.train.stage_list()[2].set, "train.gamma=0.99");
    }

    /// The rule table covers the schema: every key of the embedded default has exactly one rule
    /// or is listed as free, so a new key cannot go unchecked by accident.
    #[test]
    fn every_key_has_one_rule_or_is_free() {
        let schema: toml::Table = DEFAULT_TOML.parse().unwrap();
        let mut keys = Vec::new();
        for (section, table) in &schema {
            for key in table.as_table().unwrap().keys() {
                keys.push(format!("{section}.{key}"));
            }
        }
        let mut ruled: Vec<&str> = validate::RULES.iter().map(|(k, _)| *k).collect();
        ruled.extend(validate::FREE);
        ruled.sort();
        keys.sort();
        assert_eq!(ruled, keys);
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
