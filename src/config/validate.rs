//! Semantic checks of a merged config, as a table: one rule per key, run in table order, the
//! first failure reported with the key, the value and the source that last set the key.
//!
//! The order is the config's field order, except where a cross-key rule must win over a
//! single-key one (noted at the rule), so that each refused input keeps its message.

use super::{
    err, fmt_pair, ActionHead, BackendKind, Config, ConfigError, Features, Stage, DEFAULT_NAME,
    MAX_GNS,
};
use std::fmt;

/// Why a rule refuses a value: the value as the message shows it, and the reason.
pub(super) struct Bad {
    value: String,
    reason: String,
    /// One element of a list is at fault: the key becomes `key[i]`.
    index: Option<usize>,
    /// A second key the rule reads: when the rule's own key still has its embedded default,
    /// that key's source is blamed instead (the user touched the other one).
    or_blame: Option<&'static str>,
}

pub(super) type Checked = Result<(), Bad>;

/// A key and its rule.
pub(super) type Rule = (&'static str, fn(&Config) -> Checked);

/// Refuses `value` with `reason` unless `ok`.
fn ensure(ok: bool, value: impl fmt::Display, reason: impl Into<String>) -> Checked {
    if ok {
        return Ok(());
    }
    Err(Bad {
        value: value.to_string(),
        reason: reason.into(),
        index: None,
        or_blame: None,
    })
}

fn finite(v: f64) -> Checked {
    ensure(v.is_finite(), v, "must be a finite number")
}

fn positive(v: f64) -> Checked {
    finite(v)?;
    ensure(v > 0.0, v, "must be > 0")
}

/// Every element ≥ 0; the smallest is the one shown.
fn non_negative(vs: &[f64]) -> Checked {
    let min = vs.iter().copied().fold(f64::INFINITY, f64::min);
    finite(min)?;
    ensure(min >= 0.0, min, "must not be negative")
}

/// A factor in (0, 1] (discounts, soft-update rates, decays).
fn unit_open(v: f64) -> Checked {
    ensure(v > 0.0 && v <= 1.0, v, "must be in (0, 1]")
}

/// A probability or correlation in [0, 1].
fn unit(v: f64) -> Checked {
    ensure((0.0..=1.0).contains(&v), v, "must be in [0, 1]")
}

/// `train.eval_canonical`: a share in [0, 1], or negative for the training distribution's.
fn eval_canonical(v: f64) -> Checked {
    ensure(
        v.is_finite() && v <= 1.0,
        v,
        "must be in [0, 1] (or negative: env_dist.canonical)",
    )
}

/// A count of at least one (GNs, antennas, slots).
fn count(v: u32) -> Checked {
    ensure(v >= 1, v, "must be ≥ 1")
}

fn int_in(v: u32, lo: u32, hi: u32) -> Checked {
    ensure((lo..=hi).contains(&v), v, format!("must be in {lo}..={hi}"))
}

/// A string-valued choice among `names`.
fn choice(value: &str, names: &[&str]) -> Checked {
    let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
    ensure(
        names.contains(&value),
        format!("{value:?}"),
        format!("must be {}", quoted.join(" or ")),
    )
}

/// An interval [min, max] of the area.
fn range(r: [f64; 2]) -> Checked {
    ensure(
        r.iter().all(|v| v.is_finite()),
        fmt_pair(r),
        "must be a finite number",
    )?;
    ensure(
        r[0] < r[1],
        fmt_pair(r),
        "must be [min, max] with min < max",
    )
}

/// Whether the point `p` lies in the (closed) area.
fn inside(c: &Config, p: [f64; 2]) -> bool {
    let s = &c.scenario;
    p[0].is_finite()
        && p[1].is_finite()
        && (s.x_range[0]..=s.x_range[1]).contains(&p[0])
        && (s.y_range[0]..=s.y_range[1]).contains(&p[1])
}

/// An explicit layout has K points inside the area; an empty one means "draw K points".
fn gn_layout(c: &Config) -> Checked {
    let s = &c.scenario;
    if s.gn_layout.is_empty() {
        return Ok(());
    }
    ensure(
        s.gn_layout.len() == s.k as usize,
        format!("[{} points]", s.gn_layout.len()),
        format!(
            "layout length must equal scenario.k = {} (scenario.gn_layout = [] draws K points \
             from scenario.gn_seed)",
            s.k
        ),
    )
    .map_err(|b| Bad {
        or_blame: Some("scenario.k"),
        ..b
    })?;
    for (i, p) in s.gn_layout.iter().enumerate() {
        ensure(
            inside(c, *p),
            fmt_pair(*p),
            "ground node lies outside the area",
        )
        .map_err(|b| Bad {
            index: Some(i),
            ..b
        })?;
    }
    Ok(())
}

/// Warm-up waits for D_Ω to hold `train.warmup` rows, which a smaller buffer never does.
fn warmup_fits(c: &Config) -> Checked {
    let t = &c.train;
    ensure(
        t.warmup <= t.buffer,
        t.warmup,
        format!(
            "warm-up waits for D_Ω to hold this many transitions, but train.buffer = {} holds \
             fewer: it would never end",
            t.buffer
        ),
    )
}

/// Every stage parses, the episodes never decrease, and the config each stage runs with (the
/// sets of all stages up to it, on this config) is valid.
fn stages_apply(c: &Config) -> Checked {
    staged_configs(c).map(|_| ())
}

/// The config each of `c`'s stages runs with, in order: the sets of all stages up to it on
/// `c` without its stages. A stage that does not parse, goes back in episodes or gives a
/// refused config is the [`Bad`] at its index.
fn staged_configs(c: &Config) -> Result<Vec<Config>, Bad> {
    let at = |i: usize, value: &str, reason: String| Bad {
        value: format!("{value:?}"),
        reason,
        index: Some(i),
        or_blame: None,
    };
    let mut base = c.clone();
    base.train.stages.clear();
    let base = base.to_toml();
    let (mut sets, mut last, mut out) = (Vec::new(), 0, Vec::new());
    for (i, entry) in c.train.stages.iter().enumerate() {
        let stage = Stage::parse(entry).map_err(|r| at(i, entry, r))?;
        if stage.at < last {
            return Err(at(
                i,
                entry,
                format!("episode {} comes after a stage at episode {last}", stage.at),
            ));
        }
        last = stage.at;
        sets.push(stage.set);
        let staged = Config::load_text(Some(("the config before the stages", &base)), &sets)
            .map_err(|e| at(i, entry, format!("the stage's config is refused: {e}")))?;
        out.push(staged);
    }
    Ok(out)
}

/// A half-open seed range [lo, hi) that holds at least one seed.
fn seed_range(r: [u64; 2]) -> Checked {
    ensure(
        r[0] < r[1],
        format!("[{}, {}]", r[0], r[1]),
        "must be [lo, hi) with lo < hi (an empty range holds no seed)",
    )
}

/// A battery range [lo, hi] (J) with 0 < lo ≤ hi.
fn battery_range(r: [f64; 2]) -> Checked {
    ensure(
        r.iter().all(|v| v.is_finite()) && r[0] > 0.0 && r[0] <= r[1],
        fmt_pair(r),
        "must be [lo, hi] (J) with 0 < lo ≤ hi",
    )
}

/// Every [E_Mmax, E_Amax] pair of the list is positive.
fn battery_pairs(c: &Config) -> Checked {
    for (i, p) in c.env_dist.batteries.iter().enumerate() {
        ensure(
            p.iter().all(|v| v.is_finite() && *v > 0.0),
            fmt_pair(*p),
            "each [E_Mmax, E_Amax] must be finite and > 0 (J)",
        )
        .and_then(|_| at_most_max_battery(c, p))
        .map_err(|b| Bad {
            index: Some(i),
            ..b
        })?;
    }
    Ok(())
}

/// Every battery of `v` is at most [`crate::scenario::max_battery`] of the config's propulsion
/// and slot (skipped while those are not valid numbers: their own rules report them).
fn at_most_max_battery(c: &Config, v: &[f64]) -> Checked {
    let limit = crate::scenario::max_battery(c);
    if !limit.is_finite() || limit <= 0.0 {
        return Ok(());
    }
    let value = if v.len() == 1 {
        format!("{}", v[0])
    } else {
        fmt_pair([v[0], v[1]])
    };
    ensure(
        v.iter().all(|e| *e <= limit),
        value,
        format!(
            "at most {limit:.4e} J: the f32 charge must resolve the cheapest slot's drain \
             (scenario.slot · P(v_eco)) to 1 %, or a flying slot would not lose charge"
        ),
    )
}

/// K in lo..=hi within 1..=[`MAX_GNS`].
fn k_range(r: [u32; 2]) -> Checked {
    ensure(
        r[0] >= 1 && r[0] <= r[1] && r[1] <= MAX_GNS as u32,
        format!("[{}, {}]", r[0], r[1]),
        format!("must be [lo, hi] with 1 ≤ lo ≤ hi ≤ {MAX_GNS}"),
    )
}

/// A training distribution never draws a held-out layout; a held-out one draws nothing else.
fn layout_seeds_vs_heldout(c: &Config) -> Checked {
    let d = &c.env_dist;
    let ([lo, hi], [hlo, hhi]) = (d.layout_seeds, d.heldout_seeds);
    let shown = format!("[{lo}, {hi}]");
    if d.heldout {
        ensure(
            hlo <= lo && hi <= hhi,
            shown,
            format!(
                "a held-out distribution (env_dist.heldout = true) draws only from \
                 env_dist.heldout_seeds = [{hlo}, {hhi}]"
            ),
        )
    } else {
        ensure(
            hi <= hlo || hhi <= lo,
            shown,
            format!(
                "overlaps env_dist.heldout_seeds = [{hlo}, {hhi}], the layouts reserved for \
                 evaluation: a training distribution never draws them"
            ),
        )
    }
}

impl Config {
    /// What `airis train` refuses beyond the rules: a held-out distribution, and a distribution
    /// under features whose energies are fractions of one battery (the TERM mask and the
    /// energy prices would read every env's fraction with the base's capacity).
    pub fn check_trainable(&self, origin: &str) -> Result<(), ConfigError> {
        self.check_eval_canonical(origin)?;
        self.check_learner_fits(origin, crate::env::available_memory())?;
        let d = &self.env_dist;
        if !d.enabled {
            return Ok(());
        }
        if d.heldout {
            return Err(err(
                origin,
                "env_dist.heldout",
                true,
                "a held-out distribution is for evaluation: training never draws its layouts",
            ));
        }
        if !Features::parse(&self.train.features).is_some_and(|f| f.in_joules()) {
            return Err(err(
                origin,
                "train.features",
                format!("{:?}", self.train.features),
                "a scenario distribution (env_dist.enabled = true) needs train.features = \
                 \"scenario\", \"scenario_clock\" or \"scenario_frame\": their energies are \
                 in joules, which the TERM mask and the energy prices read for every env's own \
                 battery",
            ));
        }
        Ok(())
    }

    /// The learner's host memory, estimated before any of it is allocated, against `avail`
    /// bytes: the two replay buffers (`train.buffer` rows each, allocated up front), the largest
    /// minibatch of the run, its stages' included (the networks' activations and gradients:
    /// [`LEARNER_FLOATS_PER_ROW_AND_UNIT`] floats per row and hidden unit), and the evaluation
    /// batch of `train.eval_envs` envs. Refused by the key of the largest part, as `--envs`
    /// is for a batch of environments: without it `train.buffer = 4000000000` aborted the
    /// process on a 608 GB allocation and a large `train.batch` met the OOM killer.
    pub(crate) fn check_learner_fits(
        &self,
        origin: &str,
        avail: Option<u128>,
    ) -> Result<(), ConfigError> {
        use crate::learn::replay::{da, dw};
        let Some(avail) = avail else { return Ok(()) };
        let t = &self.train;
        let batch = staged_configs(self)
            .unwrap_or_default()
            .iter()
            .map(|c| c.train.batch)
            .fold(t.batch, u32::max);
        let f32s = std::mem::size_of::<f32>() as u128;
        let parts = [
            (
                "train.buffer",
                t.buffer as u128,
                t.buffer as u128 * (da::WIDTH + dw::WIDTH) as u128 * f32s,
            ),
            (
                "train.batch",
                batch as u128,
                batch as u128 * LEARNER_FLOATS_PER_ROW_AND_UNIT * t.hidden as u128 * f32s,
            ),
            (
                "train.eval_envs",
                t.eval_envs as u128,
                crate::env::batch_bytes(t.eval_envs as usize, false),
            ),
        ];
        let need: u128 = parts.iter().map(|p| p.2).sum();
        if need <= avail {
            return Ok(());
        }
        let (key, value, _) = parts.iter().max_by_key(|p| p.2).expect("three parts");
        let gib = |b: u128| b as f64 / (1u64 << 30) as f64;
        Err(err(
            origin,
            key,
            value,
            format!(
                "the learner needs at least {need} bytes ({:.1} GiB) of host memory (replay \
                 buffers {} B, minibatch {} B, evaluation batch {} B); {avail} bytes ({:.1} GiB) \
                 are available",
                gib(need),
                parts[0].2,
                parts[1].2,
                parts[2].2,
                gib(avail)
            ),
        ))
    }

    /// `train.eval_canonical` set (≥ 0) in the config or one of its stages shapes a validation
    /// set of distribution draws, so it needs `env_dist` and `train.eval_envs` > 1 where it
    /// holds; anywhere else it would be silently ignored.
    fn check_eval_canonical(&self, origin: &str) -> Result<(), ConfigError> {
        let staged = staged_configs(self).map_err(|b| {
            let key = format!("train.stages[{}]", b.index.unwrap_or(0));
            err(origin, &key, b.value, b.reason)
        })?;
        let stages = std::iter::once(None).chain(self.train.stages.iter().map(Some));
        for (c, stage) in std::iter::once(self).chain(&staged).zip(stages) {
            let t = &c.train;
            if t.eval_canonical < 0.0 || (c.env_dist.enabled && t.eval_envs > 1) {
                continue;
            }
            let at = stage.map_or(String::new(), |s| format!(" (from the stage {s:?} on)"));
            return Err(err(
                origin,
                "train.eval_canonical",
                t.eval_canonical,
                format!(
                    "sets the share of the validation set on the canonical layout, so it needs \
                     env_dist.enabled = true and train.eval_envs > 1; here env_dist.enabled = \
                     {} and train.eval_envs = {}{at}",
                    c.env_dist.enabled, t.eval_envs
                ),
            ));
        }
        Ok(())
    }
}

/// Host floats that one minibatch row takes in an update, per hidden unit: about 14 measured
/// (MADDPOC at width 256, the peak resident size between B = 2048 and 16384), with room.
const LEARNER_FLOATS_PER_ROW_AND_UNIT: u128 = 32;

/// Keys without a rule: any value of the right type is meaningful.
#[cfg(test)]
pub(super) const FREE: &[&str] = &[
    "scenario.charging",
    "scenario.gn_seed",
    "scenario.return_guard",
    "irs.explicit",
    "train.m_d",
    "train.xi_reg",
    "train.demo_episodes",
    "train.pretrain_updates",
    "train.dagger",
    "train.twin_critic",
    "train.critic_layer_norm",
    "train.eval_every",
    "env_dist.enabled",
    "env_dist.sequential",
    "env_dist.heldout",
];

#[rustfmt::skip]
pub(super) const RULES: &[Rule] = &[
    ("scenario.e_mmax", |c| positive(c.scenario.e_mmax).and_then(|_| at_most_max_battery(c, &[c.scenario.e_mmax]))),
    ("scenario.e_amax", |c| positive(c.scenario.e_amax).and_then(|_| at_most_max_battery(c, &[c.scenario.e_amax]))),
    ("scenario.e_th", |c| finite(c.scenario.e_th).and(ensure(c.scenario.e_th >= 0.0, c.scenario.e_th, "must be ≥ 0"))),
    ("scenario.x_range", |c| range(c.scenario.x_range)),
    ("scenario.y_range", |c| range(c.scenario.y_range)),
    ("scenario.station", |c| ensure(inside(c, c.scenario.station), fmt_pair(c.scenario.station), "station lies outside the area (scenario.x_range × scenario.y_range)")),
    ("scenario.h_m", |c| positive(c.scenario.h_m).and(ensure(c.scenario.h_m > c.scenario.h_a, c.scenario.h_m, format!("must be greater than scenario.h_a = {}", c.scenario.h_a)))),
    ("scenario.h_a", |c| positive(c.scenario.h_a)),
    ("scenario.slot", |c| positive(c.scenario.slot)),
    ("scenario.n_u", |c| count(c.scenario.n_u)),
    ("scenario.k", |c| count(c.scenario.k).and(ensure(c.scenario.k <= MAX_GNS as u32, c.scenario.k, format!("at most {MAX_GNS} ground nodes are supported")))),
    ("scenario.gn_layout", gn_layout),
    ("channel.f_c", |c| positive(c.channel.f_c)),
    ("channel.c", |c| positive(c.channel.c)),
    ("channel.sigma2", |c| positive(c.channel.sigma2)),
    ("channel.eta_a", |c| positive(c.channel.eta_a)),
    ("channel.eta_b", |c| positive(c.channel.eta_b)),
    ("channel.eta_los", |c| finite(c.channel.eta_los)),
    ("channel.eta_nlos", |c| finite(c.channel.eta_nlos)),
    ("channel.s_m", |c| count(c.channel.s_m)),
    ("channel.s_a", |c| count(c.channel.s_a)),
    ("irs.kx", |c| int_in(c.irs.kx, 1, 64)),
    ("irs.kz", |c| int_in(c.irs.kz, 1, 64)),
    ("irs.phase_bits", |c| ensure(c.irs.phase_bits <= 8, c.irs.phase_bits, "must be in 0..=8 (0 = continuous phases)")),
    ("power.p_tmax", |c| positive(c.power.p_tmax)),
    ("power.p_c", |c| positive(c.power.p_c)),
    ("power.alpha_c", |c| positive(c.power.alpha_c).and(ensure(c.power.alpha_c <= 1.0, c.power.alpha_c, "conversion efficiency must be ≤ 1"))),
    ("power.v_max", |c| positive(c.power.v_max)),
    ("power.l_min", |c| positive(c.power.l_min)),
    ("propulsion.omega", |c| positive(c.propulsion.omega)),
    ("propulsion.r", |c| positive(c.propulsion.r)),
    ("propulsion.rho", |c| positive(c.propulsion.rho)),
    ("propulsion.s", |c| positive(c.propulsion.s)),
    ("propulsion.a", |c| positive(c.propulsion.a)),
    ("propulsion.v0", |c| positive(c.propulsion.v0)),
    ("propulsion.d0", |c| positive(c.propulsion.d0)),
    ("propulsion.p0", |c| positive(c.propulsion.p0)),
    ("propulsion.pi", |c| positive(c.propulsion.pi)),
    ("reward.kappa_th", |c| finite(c.reward.kappa_th)),
    ("reward.kappa_cb", |c| finite(c.reward.kappa_cb)),
    ("reward.kappa_dc", |c| finite(c.reward.kappa_dc)),
    ("reward.kappa_po", |c| finite(c.reward.kappa_po)),
    ("train.gamma", |c| unit_open(c.train.gamma)),
    ("train.tau", |c| unit_open(c.train.tau)),
    ("train.lr_actor", |c| non_negative(&[c.train.lr_actor])),
    ("train.lr_critic", |c| non_negative(&[c.train.lr_critic])),
    ("train.lr_option", |c| non_negative(&[c.train.lr_option])),
    // Before train.buffer: a buffer smaller than the warm-up is reported as the warm-up's
    // problem, which is what the user has to resolve either way.
    ("train.warmup", warmup_fits),
    ("train.batch", |c| ensure(c.train.batch >= 1, c.train.batch, "must be at least 1")),
    ("train.buffer", |c| ensure(c.train.buffer >= 1, c.train.buffer, "must be at least 1")),
    ("train.hidden", |c| ensure([64, 128, 256].contains(&c.train.hidden), c.train.hidden, "must be 64, 128 or 256")),
    ("train.sigma0_m", |c| non_negative(&c.train.sigma0_m)),
    ("train.sigma0_a", |c| non_negative(&c.train.sigma0_a)),
    ("train.m_f", |c| positive(c.train.m_f)),
    ("train.decay", |c| unit_open(c.train.decay)),
    ("train.q_m", |c| non_negative(&[c.train.q_m])),
    ("train.option_eps", |c| unit(c.train.option_eps)),
    ("train.utd", |c| non_negative(&[c.train.utd])),
    ("train.n_step", |c| int_in(c.train.n_step, 1, 64)),
    ("train.warmup_hold", |c| ensure(c.train.warmup_hold >= 1.0, c.train.warmup_hold, "must be at least 1 (slots)")),
    ("train.noise", |c| choice(&c.train.noise, &["schedule", "per_env"])),
    ("train.noise_range", |c| ensure(c.train.noise_range[0] >= 0.0 && c.train.noise_range[1] >= c.train.noise_range[0], fmt_pair(c.train.noise_range), "must be [lo, hi] with 0 ≤ lo ≤ hi")),
    ("train.action_head", |c| choice(&c.train.action_head, ActionHead::NAMES)),
    ("train.features", |c| choice(&c.train.features, Features::NAMES)),
    ("train.energy_price", |c| non_negative(&[c.train.energy_price])),
    ("train.comm_energy_price", |c| non_negative(&c.train.comm_energy_price)),
    ("train.joint_noise", |c| unit(c.train.joint_noise)),
    ("train.reward_scale", |c| ensure(c.train.reward_scale > 0.0, c.train.reward_scale, "must be positive")),
    ("train.bc_weight", |c| non_negative(&[c.train.bc_weight])),
    ("train.demo_margin", |c| non_negative(&[c.train.demo_margin])),
    ("train.checkpoint_secs", |c| non_negative(&[c.train.checkpoint_secs])),
    ("train.eval_envs", |c| count(c.train.eval_envs)),
    ("train.eval_canonical", |c| eval_canonical(c.train.eval_canonical)),
    ("run.backend", |c| choice(&c.run.backend, BackendKind::NAMES)),
    ("env_dist.heldout_seeds", |c| seed_range(c.env_dist.heldout_seeds)),
    ("env_dist.layout_seeds", |c| seed_range(c.env_dist.layout_seeds).and_then(|_| layout_seeds_vs_heldout(c))),
    ("env_dist.k", |c| k_range(c.env_dist.k)),
    ("env_dist.canonical", |c| unit(c.env_dist.canonical)),
    ("env_dist.e_mmax", |c| battery_range(c.env_dist.e_mmax).and_then(|_| at_most_max_battery(c, &c.env_dist.e_mmax))),
    ("env_dist.e_amax", |c| battery_range(c.env_dist.e_amax).and_then(|_| at_most_max_battery(c, &c.env_dist.e_amax))),
    ("env_dist.batteries", battery_pairs),
    // Last (after run.*): a stage's config is checked by all the rules above.
    ("train.stages", stages_apply),
];

impl Config {
    /// Runs [`RULES`] in order; `origin` maps a dotted key to the source that set it.
    pub(super) fn validate_with(&self, origin: &dyn Fn(&str) -> String) -> Result<(), ConfigError> {
        for (key, check) in RULES {
            let Err(bad) = check(self) else { continue };
            let mut source = origin(key);
            if let Some(other) = bad.or_blame {
                if source == DEFAULT_NAME {
                    source = origin(other);
                }
            }
            let key = match bad.index {
                Some(i) => format!("{key}[{i}]"),
                None => key.to_string(),
            };
            return Err(err(&source, &key, bad.value, bad.reason));
        }
        Ok(())
    }
}
