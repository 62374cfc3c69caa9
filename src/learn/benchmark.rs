//! `airis eval` over many scenarios: a row per scenario (the policy's greedy episode, the heuristic
//! flown on the same scenario in the same command, and `airis bound`'s upper bound) and a summary
//! (crashes, mean and min throughput, the mean ratios to the heuristic and to the bound, a
//! crashed episode counting 0).

use super::eval::Evaluated;
use crate::backend::BackendKind;
use crate::bound::throughput_bound;
use crate::env::dist::LayoutSource;
use crate::policy::PolicyKind;
use anyhow::Result;
use serde::Serialize;
use std::fmt::Write as _;

/// One scenario of an evaluation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScenarioRow {
    pub env: usize,
    /// `base` (the config's layout) or the layout seed.
    pub layout: String,
    pub k: u32,
    pub e_mmax: f32,
    pub e_amax: f32,
    pub throughput: f32,
    pub crashed: bool,
    pub n_tau: u32,
    pub charges: u32,
    /// E_M and E_A at the end, % of the batteries (Table 4's columns).
    pub e_m_pct: f64,
    pub e_a_pct: f64,
    pub heuristic: f32,
    pub heuristic_crashed: bool,
    pub bound: f64,
    /// The return guard ended the policy's episode (`scenario.return_guard`; every P1 episode).
    pub guarded: bool,
}

impl ScenarioRow {
    /// The policy's throughput, 0 where it crashed.
    pub fn scored(&self) -> f64 {
        if self.crashed {
            0.0
        } else {
            self.throughput as f64
        }
    }
}

/// What `scenarios.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScenarioSummary {
    /// The config the scenarios came from (file, or the checkpoint's own).
    pub name: String,
    /// The learner (`airis train --algo`).
    pub algorithm: String,
    /// The scenarios were drawn from a distribution (`[env_dist]` of the config flown).
    pub distribution: bool,
    /// The policy was trained over a scenario distribution (one policy for every scenario).
    pub one_policy: bool,
    /// The scenarios were flown with `scenario.return_guard` (no crash is possible; `guarded`
    /// counts the episodes it ended).
    pub return_guard: bool,
    pub scenarios: usize,
    pub crashes: usize,
    /// Episodes of the policy that the return guard ended (`scenario.return_guard`): without the
    /// guard each would have flown on and might have crashed.
    pub guarded: usize,
    pub throughput_mean: f64,
    pub throughput_min: f64,
    pub heuristic_mean: f64,
    pub heuristic_crashes: usize,
    /// Mean over scenarios of throughput ÷ the heuristic's (a crash counts 0).
    pub ratio_heuristic_mean: f64,
    /// Mean over scenarios of throughput ÷ the bound (a crash counts 0).
    pub ratio_bound_mean: f64,
}

pub const ROWS_HEADER: &str = "env,layout,k,e_mmax,e_amax,throughput,crashed,n_tau,charges,e_m_pct,e_a_pct,heuristic,heuristic_crashed,bound,ratio_heuristic,ratio_bound,guarded";

/// The rows and summary of an evaluation `ev`, flying the heuristic on the same batch on `kind`.
pub fn compare(
    ev: &Evaluated,
    kind: BackendKind,
    name: &str,
) -> Result<(Vec<ScenarioRow>, ScenarioSummary)> {
    let (heur, _) =
        crate::rollout::run_first_episodes_on(kind, ev.spec.clone(), PolicyKind::Heuristic, false)?;
    let n = ev.spec.num_envs();
    // One bound per distinct scenario: a uniform batch has one.
    let uniform_bound = ev
        .drawn
        .is_none()
        .then(|| throughput_bound(&ev.config).throughput);
    let mut rows = Vec::with_capacity(n);
    for i in 0..n {
        let (m, h, p) = (
            &ev.result.episodes[i],
            &heur.episodes[i],
            &ev.spec.params[i],
        );
        let (layout, bound) = match &ev.drawn {
            Some(d) => (
                match d[i].source {
                    LayoutSource::Base => "base".to_string(),
                    LayoutSource::Seed(s) => s.to_string(),
                },
                throughput_bound(&d[i].config(&ev.config)).throughput,
            ),
            None => ("base".to_string(), uniform_bound.unwrap_or(0.0)),
        };
        rows.push(ScenarioRow {
            env: i,
            layout,
            k: ev.spec.layouts.k[p.layout_id as usize],
            e_mmax: p.e_mmax,
            e_amax: p.e_amax,
            throughput: m.throughput,
            crashed: m.crashed != 0,
            n_tau: m.n_tau,
            charges: m.charges,
            e_m_pct: m.e_m_pct(),
            e_a_pct: m.e_a_pct(),
            heuristic: h.throughput,
            heuristic_crashed: h.crashed != 0,
            bound,
            guarded: m.guarded != 0,
        });
    }
    let k = n.max(1) as f64;
    let ratio = |v: f64, of: f64| if of > 0.0 { v / of } else { 0.0 };
    let summary = ScenarioSummary {
        name: name.to_string(),
        algorithm: ev.algo.name().to_string(),
        distribution: ev.drawn.is_some(),
        one_policy: ev.one_policy,
        return_guard: ev.config.scenario.return_guard,
        scenarios: n,
        crashes: rows.iter().filter(|r| r.crashed).count(),
        guarded: rows.iter().filter(|r| r.guarded).count(),
        throughput_mean: rows.iter().map(ScenarioRow::scored).sum::<f64>() / k,
        throughput_min: rows
            .iter()
            .map(ScenarioRow::scored)
            .fold(f64::INFINITY, f64::min),
        heuristic_mean: rows.iter().map(|r| r.heuristic as f64).sum::<f64>() / k,
        heuristic_crashes: rows.iter().filter(|r| r.heuristic_crashed).count(),
        ratio_heuristic_mean: rows
            .iter()
            .map(|r| ratio(r.scored(), r.heuristic as f64))
            .sum::<f64>()
            / k,
        ratio_bound_mean: rows.iter().map(|r| ratio(r.scored(), r.bound)).sum::<f64>() / k,
    };
    Ok((rows, summary))
}

/// `scenarios.csv`.
pub fn rows_csv(rows: &[ScenarioRow]) -> String {
    let mut s = format!("{ROWS_HEADER}\n");
    for r in rows {
        let ratio = |of: f64| if of > 0.0 { r.scored() / of } else { 0.0 };
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{:.3},{:.3},{},{},{:.3},{:.4},{:.4},{}",
            r.env,
            r.layout,
            r.k,
            r.e_mmax,
            r.e_amax,
            r.throughput,
            r.crashed as u8,
            r.n_tau,
            r.charges,
            r.e_m_pct,
            r.e_a_pct,
            r.heuristic,
            r.heuristic_crashed as u8,
            r.bound,
            ratio(r.heuristic as f64),
            ratio(r.bound),
            r.guarded as u8,
        );
    }
    s
}
