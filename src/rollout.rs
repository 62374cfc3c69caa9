//! Policy rollouts over a batch: run every environment to the end of its first episode, keeping
//! env 0's slot-by-slot trajectory (MODEL.md §5 metrics, the paper's Table-4 row).

// Defined in env::episode (the GPU backend needs them too), still reachable from here.
pub use crate::env::episode::{max_episode_slots, RolloutResult, TrajectoryRow};
use crate::env::runner::FirstEpisodes;
use crate::env::{BatchSpec, EpisodeMetrics, StepBackend};
use crate::policy::{PolicyKind, PolicyRunner};
use anyhow::Result;
use serde::Serialize;
use std::fmt::Write as _;

pub const TRAJECTORY_HEADER: &str = "slot,option,v_m,az_m,p_t,v_a,az_a,x_m,y_m,x_a,y_a,e_m,e_a,gn_x,gn_y,rate,valid,reward,reward_option";

pub fn trajectory_csv(rows: &[TrajectoryRow]) -> String {
    let mut s = String::with_capacity(rows.len() * 160);
    s.push_str(TRAJECTORY_HEADER);
    s.push('\n');
    for r in rows {
        let a = r.trace.applied;
        let e = r.trace.end;
        // `{}` prints the shortest string that parses back to the same f32.
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.slot,
            r.option,
            a[0],
            a[1],
            a[2],
            a[3],
            a[4],
            e[0],
            e[1],
            e[2],
            e[3],
            e[4],
            e[5],
            r.gn[0],
            r.gn[1],
            r.rate,
            r.valid,
            r.reward,
            r.reward_option
        );
    }
    s
}

/// The `summary.json` of a rollout (MODEL.md §5 metrics of env 0, plus batch statistics).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Summary {
    pub n_tau: u32,
    pub charges: u32,
    pub e_m_pct: f64,
    pub e_a_pct: f64,
    pub throughput: f64,
    pub energy_efficiency: f64,
    pub crashed: bool,
    pub cross_border: u32,
    pub invalid_slots: u32,
    pub nonfinite_actions: u32,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub policy: String,
    pub backend: String,
    pub envs: usize,
    pub batch: BatchStats,
    /// Env 0's episode leg by leg, one entry per linked GN in tour order (see [`GnVisit`]).
    pub gn_visits: Vec<GnVisit>,
}

/// One leg of env 0's episode: the consecutive slots linked to one GN. Where a policy loses
/// throughput shows up leg by leg, e.g. a leg of hovering (low speeds, the AUAV's battery gone
/// before the tour's end) or of a lost formation (a large separation, few valid slots).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct GnVisit {
    /// The GN's position (m).
    pub gn: [f32; 2],
    pub first_slot: u32,
    pub slots: u32,
    /// Valid COMM slots among them.
    pub valid: u32,
    /// δ · Σ R over the valid slots (bit/Hz); the legs add up to the episode's throughput.
    pub throughput: f64,
    /// Mean applied speeds of the MUAV and the AUAV (m/s).
    pub v_m_mean: f64,
    pub v_a_mean: f64,
    /// Mean horizontal MUAV–AUAV distance at the slots' ends (m).
    pub separation_mean: f64,
}

/// Splits a trajectory into its legs (a new leg wherever the linked GN changes); `dt` is the slot
/// length δ (s).
pub fn gn_visits(rows: &[TrajectoryRow], dt: f32) -> Vec<GnVisit> {
    let mut legs: Vec<GnVisit> = Vec::new();
    for r in rows {
        if legs.last().is_none_or(|l| l.gn != r.gn) {
            legs.push(GnVisit {
                gn: r.gn,
                first_slot: r.slot,
                slots: 0,
                valid: 0,
                throughput: 0.0,
                v_m_mean: 0.0,
                v_a_mean: 0.0,
                separation_mean: 0.0,
            });
        }
        let leg = legs.last_mut().expect("pushed above");
        let (a, e) = (r.trace.applied, r.trace.end);
        leg.slots += 1;
        if r.valid == 1 {
            leg.valid += 1;
            leg.throughput += (dt * r.rate) as f64;
        }
        // Sums for now; divided by the slot count below.
        leg.v_m_mean += a[0] as f64;
        leg.v_a_mean += a[3] as f64;
        leg.separation_mean += ((e[0] - e[2]) as f64).hypot((e[1] - e[3]) as f64);
    }
    for leg in &mut legs {
        let n = leg.slots as f64;
        leg.v_m_mean /= n;
        leg.v_a_mean /= n;
        leg.separation_mean /= n;
    }
    legs
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BatchStats {
    pub throughput_mean: f64,
    pub throughput_min: f64,
    pub throughput_max: f64,
    pub crash_rate: f64,
    pub n_tau_mean: f64,
}

impl Summary {
    /// The summary of `res` (env 0's metrics and legs, every env's first episode), whose slots
    /// last `dt` seconds.
    pub fn new(res: &RolloutResult, dt: f32, policy: &str, backend: &str) -> Summary {
        let (m, all) = (&res.episodes[0], &res.episodes[..]);
        let t: Vec<f64> = all.iter().map(|e| e.throughput as f64).collect();
        let n = all.len().max(1) as f64;
        Summary {
            n_tau: m.n_tau,
            charges: m.charges,
            e_m_pct: m.e_m_pct(),
            e_a_pct: m.e_a_pct(),
            throughput: m.throughput as f64,
            energy_efficiency: m.energy_efficiency(),
            crashed: m.crashed != 0,
            cross_border: m.cross_border,
            invalid_slots: m.invalid,
            nonfinite_actions: m.nonfinite,
            e_mmax: m.e_mmax as f64,
            e_amax: m.e_amax as f64,
            policy: policy.to_string(),
            backend: backend.to_string(),
            envs: all.len(),
            batch: BatchStats {
                throughput_mean: t.iter().sum::<f64>() / n,
                throughput_min: t.iter().cloned().fold(f64::INFINITY, f64::min),
                throughput_max: t.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
                crash_rate: all.iter().filter(|e| e.crashed != 0).count() as f64 / n,
                n_tau_mean: all.iter().map(|e| e.n_tau as f64).sum::<f64>() / n,
            },
            gn_visits: gn_visits(&res.trajectory, dt),
        }
    }
}

/// The paper's Table 4 columns for one episode:
/// `| E_Mmax | E_Amax | N_τ | charges | E_M[N_τ] % | E_A[N_τ] % | throughput | EE |`.
pub fn table4_row(m: &EpisodeMetrics) -> String {
    format!(
        "| {:.0} | {:.0} | {} | {} | {:.2}% | {:.2}% | {:.0} | {:.4} |{}",
        m.e_mmax,
        m.e_amax,
        m.n_tau,
        m.charges,
        m.e_m_pct(),
        m.e_a_pct(),
        m.throughput,
        m.energy_efficiency(),
        if m.crashed != 0 { " crashed" } else { "" }
    )
}

pub const TABLE4_HEADER: &str =
    "| E_Mmax (J) | E_Amax (J) | N_tau | Charging count | E_M[N_tau] | E_A[N_tau] | Throughput (bit/Hz) | Energy efficiency (bit/Hz/J) |";

/// Runs `policy` until every environment finished one episode on the backend `kind` selects: on
/// the GPU the policy runs fused on the device ([`crate::gpu::GpuBackend::run_first_episodes`],
/// env 0's trajectory recorded on the device too), else on the host with the CPU backend.
/// Returns the result and the backend's name.
pub fn run_first_episodes_on(
    kind: crate::backend::BackendKind,
    spec: BatchSpec,
    policy: PolicyKind,
    trace_env0: bool,
) -> Result<(RolloutResult, String)> {
    match crate::backend::make_gpu_backend(kind, &spec)? {
        Some(mut g) if policy.device_code().is_some() => {
            let name = format!("{} (fused)", g.name());
            Ok((g.run_first_episodes(policy, trace_env0)?, name))
        }
        // A host-only policy steps the GPU backend from the host.
        Some(mut g) => {
            let name = g.name();
            Ok((run_first_episodes(&mut g, policy, trace_env0)?, name))
        }
        None => {
            let mut cpu = crate::env::cpu::CpuBackend::new(spec);
            let name = cpu.name();
            Ok((run_first_episodes(&mut cpu, policy, trace_env0)?, name))
        }
    }
}

/// Runs the host-side policy on any backend until every environment finished one episode.
pub fn run_first_episodes(
    backend: &mut dyn StepBackend,
    policy: PolicyKind,
    trace_env0: bool,
) -> Result<RolloutResult> {
    let mut policy = PolicyRunner::new(policy, backend.spec());
    let traced: &[usize] = if trace_env0 { &[0] } else { &[] };
    Ok(FirstEpisodes::start(backend, traced, None)?
        .run(backend, &mut policy)?
        .into_rollout())
}
