//! The job list of a sweep: its grid layouts, one [`Job`] per grid point in a fixed order, the
//! config of each point, and `--shard i/n` (which jobs a shard owns).

use super::spec::{ScenarioKind, SweepAlgo, SweepSpec};
use crate::config::Config;
use crate::scenario::Layout;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// A GN layout of the grid: the base config's, or K seeded random points.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayoutId {
    Base,
    Random { k: u32, seed: u64 },
}

impl LayoutId {
    /// `"base"` or `"s<seed>"` (the `layout` column).
    pub fn tag(self) -> String {
        match self {
            LayoutId::Base => "base".into(),
            LayoutId::Random { seed, .. } => format!("s{seed}"),
        }
    }
}

/// One job of the sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    pub index: usize,
    pub algorithm: SweepAlgo,
    pub scenario: ScenarioKind,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub layout: LayoutId,
    /// Number of GNs of the layout.
    pub k: u32,
    /// Write this job's trajectory.
    pub trajectory: bool,
}

impl Job {
    /// A file-name-safe unique key, e.g. `heuristic_P2_em35000_ea15000_k10_base`.
    pub fn key(&self) -> String {
        format!(
            "{}_{}_em{}_ea{}_k{}_{}",
            self.algorithm,
            self.scenario.name(),
            self.e_mmax,
            self.e_amax,
            self.k,
            self.layout.tag()
        )
    }
}

/// The grid's layouts, in job order.
pub fn layouts(spec: &SweepSpec) -> Vec<LayoutId> {
    if spec.k.is_empty() {
        return vec![LayoutId::Base];
    }
    spec.k
        .iter()
        .flat_map(|&k| {
            spec.layout_seeds
                .iter()
                .map(move |&seed| LayoutId::Random { k, seed })
        })
        .collect()
}

/// Every job of the sweep, in order.
pub fn jobs(spec: &SweepSpec) -> Vec<Job> {
    let mut out = Vec::new();
    let lays = layouts(spec);
    for algo in &spec.algorithms {
        for &scenario in &spec.scenarios {
            for (li, &layout) in lays.iter().enumerate() {
                for e in &spec.energy {
                    out.push(Job {
                        index: out.len(),
                        algorithm: *algo,
                        scenario,
                        e_mmax: e[0],
                        e_amax: e[1],
                        layout,
                        k: match layout {
                            LayoutId::Base => spec.base.scenario.k,
                            LayoutId::Random { k, .. } => k,
                        },
                        trajectory: li == 0 && spec.trajectories.contains(e),
                    });
                }
            }
        }
    }
    out
}

/// The full config of a job's grid point.
pub fn point_config(spec: &SweepSpec, job: &Job) -> Result<Config> {
    let mut cfg = spec.base.clone();
    cfg.scenario.charging = job.scenario.charging();
    cfg.scenario.e_mmax = job.e_mmax;
    cfg.scenario.e_amax = job.e_amax;
    if let LayoutId::Random { k, seed } = job.layout {
        cfg.scenario.k = k;
        cfg.scenario.gn_layout = vec![];
        cfg.scenario.gn_seed = seed;
    }
    cfg.validate()
        .with_context(|| format!("{}: grid point {}", spec.source, job.key()))?;
    Ok(cfg)
}

/// `--shard i/n`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let bad = || format!("--shard {s:?}: expected i/n with 0 ≤ i < n, e.g. 0/8");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };
    pub fn owns(&self, job: usize) -> bool {
        job % self.count == self.index
    }
}

/// The layout a job flies (the base config's, or its seeded random one).
pub(super) fn job_layout(spec: &SweepSpec, job: &Job) -> Result<Layout> {
    Ok(Layout::from_config(&point_config(spec, job)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn shard_parses_and_partitions() {
        assert_eq!(
            "3/8".parse::<Shard>().unwrap(),
            Shard { index: 3, count: 8 }
        );
        assert!("8/8".parse::<Shard>().is_err());
        assert!("1".parse::<Shard>().is_err());
        assert!("0/0".parse::<Shard>().is_err());
        let s: Vec<Shard> = (0..3).map(|i| Shard { index: i, count: 3 }).collect();
        for job in 0..20 {
            assert_eq!(s.iter().filter(|sh| sh.owns(job)).count(), 1);
        }
    }

    #[test]
    fn jobs_cover_the_grid_in_order() {
        let spec = SweepSpec::parse(
            "[sweep]\nalgorithms = [\"heuristic\", \"random\"]\nscenarios = [\"P1\", \"P2\"]\n\
             [grid]\nenergy = [[30000, 15000], [35000, 15000]]\nk = [2, 4]\nlayout_seeds = [1, 2, 3]\n\
             trajectories = [[35000, 15000]]\n",
            "t.toml",
            Path::new("."),
        )
        .unwrap();
        let js = jobs(&spec);
        assert_eq!(js.len(), 2 * 2 * 6 * 2);
        assert!(js.iter().enumerate().all(|(i, j)| j.index == i));
        // Trajectories only for the first layout of the named energy point.
        let traced: Vec<&Job> = js.iter().filter(|j| j.trajectory).collect();
        assert_eq!(traced.len(), 4);
        assert!(traced
            .iter()
            .all(|j| j.e_mmax == 35000.0 && j.layout == LayoutId::Random { k: 2, seed: 1 }));
        let keys: std::collections::BTreeSet<String> = js.iter().map(|j| j.key()).collect();
        assert_eq!(keys.len(), js.len(), "keys are unique");
        let cfg = point_config(&spec, &js[5]).unwrap();
        assert!(cfg.scenario.gn_layout.is_empty());
    }
}
