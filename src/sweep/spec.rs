//! Sweep configs (`configs/sweep-*.toml`): which base config, which grid, which algorithms.
//!
//! Checked like the main config: the embedded [`SCHEMA`] lists every key with a value of its
//! type; a key it does not have is unknown, and a value of another type or an impossible value is
//! refused with a [`ConfigError`] naming the file, the key and the value.

use crate::config::{layer_checked, Config, ConfigError};
use crate::learn::Algo;
use crate::policy::PolicyKind;
use crate::scenario::MAX_GNS;
use std::path::{Path, PathBuf};

/// Every sweep-config key with its default (and so its type).
pub const SCHEMA: &str = r#"
[sweep]
name = "sweep"
base = ""
set = [""]
scenarios = ["P2"]
algorithms = ["heuristic"]
seed = 0

[grid]
energy = [[35000.0, 15000.0]]
k = [0]
layout_seeds = [0]
trajectories = [[35000.0, 15000.0]]

[random]
episodes = 32

[train]
episodes = 1500
envs = 16
seed = 0
eval_episodes = 1
checkpoint = "final"
set = [""]
"#;

/// What a sweep job runs (`sweep.algorithms`; results files keep its name).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SweepAlgo {
    /// A built-in policy, run in-process on one batched simulation with the other built-in jobs.
    Builtin(PolicyKind),
    /// A learner, trained and evaluated with `airis train` / `airis eval` subprocesses.
    Learned(Algo),
}

impl SweepAlgo {
    /// The algorithm a name stands for (built-in policies' names first; the two sets are apart).
    pub fn parse(s: &str) -> Option<SweepAlgo> {
        PolicyKind::parse(s)
            .map(SweepAlgo::Builtin)
            .or_else(|| Algo::parse(s).map(SweepAlgo::Learned))
    }

    /// The name configs, job keys and results files use.
    pub fn name(self) -> &'static str {
        match self {
            SweepAlgo::Builtin(p) => p.name(),
            SweepAlgo::Learned(a) => a.name(),
        }
    }
}

impl std::fmt::Display for SweepAlgo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl serde::Serialize for SweepAlgo {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for SweepAlgo {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<SweepAlgo, D::Error> {
        let s = String::deserialize(d)?;
        SweepAlgo::parse(&s)
            .ok_or_else(|| serde::de::Error::custom(format!("unknown sweep algorithm {s:?}")))
    }
}

/// P1 (non-charging) or P2 (charging).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ScenarioKind {
    P1,
    P2,
}

impl ScenarioKind {
    pub fn name(self) -> &'static str {
        match self {
            ScenarioKind::P1 => "P1",
            ScenarioKind::P2 => "P2",
        }
    }
    pub fn charging(self) -> bool {
        self == ScenarioKind::P2
    }
}

/// A parsed, validated sweep config.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepSpec {
    /// The file it came from (for messages).
    pub source: String,
    pub name: String,
    /// The base config with the sweep's overrides applied (scenario.charging, E_Mmax, E_Amax
    /// and the layout are then set per grid point).
    pub base: Config,
    /// The base config's file (`None`: the embedded default) and overrides, as given.
    pub base_file: Option<PathBuf>,
    pub base_sets: Vec<String>,
    pub scenarios: Vec<ScenarioKind>,
    pub algorithms: Vec<SweepAlgo>,
    pub seed: u64,
    pub energy: Vec<[f64; 2]>,
    /// Empty: the base config's GN layout; else K values, each with `layout_seeds` random layouts.
    pub k: Vec<u32>,
    pub layout_seeds: Vec<u64>,
    pub trajectories: Vec<[f64; 2]>,
    pub random_episodes: u32,
    pub train: TrainSpec,
    /// The sweep file's text (copied into every output directory; merge checks it matches).
    pub text: String,
}

crate::named_enum! {
    /// `train.checkpoint` of a sweep: which policy of a trained job `airis eval` scores.
    pub enum CheckpointChoice: "train.checkpoint" {
        /// The policy at the end of training.
        Final = "final",
        /// The best periodic greedy evaluation without a crash (`DIR/best/`, needs
        /// `train.eval_every > 0`); the final policy where no evaluation was crash-free.
        Best = "best",
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct TrainSpec {
    pub episodes: u64,
    pub envs: u64,
    pub seed: u64,
    pub eval_episodes: u64,
    /// Which policy `airis eval` scores (`train.checkpoint`).
    pub checkpoint: CheckpointChoice,
    pub sets: Vec<String>,
}

fn err(source: &str, key: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError {
        source: source.to_string(),
        key: key.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

/// `key` lists `item` a second time.
fn refuse_repeat(source: &str, key: &str, repeated: bool, item: &str) -> Result<(), ConfigError> {
    if repeated {
        return Err(err(source, key, format!("{item:?}"), "listed twice"));
    }
    Ok(())
}

/// `key` is an empty list of `what`s.
fn refuse_empty(source: &str, key: &str, len: usize, what: &str) -> Result<(), ConfigError> {
    if len == 0 {
        return Err(err(source, key, "[]", &format!("name at least one {what}")));
    }
    Ok(())
}

fn num(v: &toml::Value) -> f64 {
    v.as_float()
        .or_else(|| v.as_integer().map(|i| i as f64))
        .expect("type checked")
}

fn strings(v: &toml::Value) -> Vec<String> {
    v.as_array()
        .expect("type checked")
        .iter()
        .map(|s| s.as_str().expect("type checked").to_string())
        .collect()
}

fn ints(v: &toml::Value) -> Vec<u64> {
    v.as_array()
        .expect("type checked")
        .iter()
        .map(|s| s.as_integer().expect("type checked") as u64)
        .collect()
}

fn pairs(v: &toml::Value) -> Vec<[f64; 2]> {
    v.as_array()
        .expect("type checked")
        .iter()
        .map(|p| {
            let a = p.as_array().expect("type checked");
            [num(&a[0]), num(&a[1])]
        })
        .collect()
}

fn fmt_list<T: std::fmt::Debug>(v: &[T]) -> String {
    format!("{v:?}")
}

impl SweepSpec {
    /// Reads and validates a sweep config file.
    pub fn load(path: &Path) -> Result<SweepSpec, ConfigError> {
        let source = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| err(&source, "", "", &format!("cannot read file: {e}")))?;
        SweepSpec::parse(&text, &source, path.parent().unwrap_or(Path::new(".")))
    }

    /// Parses sweep-config text; `dir` resolves a relative `sweep.base`.
    pub fn parse(text: &str, source: &str, dir: &Path) -> Result<SweepSpec, ConfigError> {
        let schema: toml::Table = SCHEMA.parse().expect("schema parses");
        let user: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            err(source, "", "", &format!("not valid TOML: {}", e.message()))
        })?;
        // Defaults of list keys in the schema are type witnesses only: `given` tells them apart.
        let (tree, origin) = layer_checked(&schema, &user, source)?;
        let given = |k: &str| origin.contains_key(k);
        let g = |k: &str| -> &toml::Value {
            let (sec, key) = k.split_once('.').expect("dotted key");
            tree.get(sec)
                .and_then(|t| t.get(key))
                .expect("schema has the key")
        };
        let list = |k: &str| {
            if given(k) {
                strings(g(k))
            } else {
                vec![]
            }
        };

        let name = g("sweep.name").as_str().expect("string").to_string();
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(err(
                source,
                "sweep.name",
                format!("{name:?}"),
                "must be a non-empty name of letters, digits, '-' and '_'",
            ));
        }
        let base_raw = g("sweep.base").as_str().expect("string");
        let base_file = (!base_raw.is_empty()).then(|| {
            let p = PathBuf::from(base_raw);
            if p.is_absolute() {
                p
            } else {
                dir.join(p)
            }
        });
        let base_sets = list("sweep.set");
        let base = Config::load(base_file.as_deref(), &base_sets)?;

        let mut scenarios = Vec::new();
        for s in strings(g("sweep.scenarios")) {
            let kind = match s.as_str() {
                "P1" => ScenarioKind::P1,
                "P2" => ScenarioKind::P2,
                _ => {
                    return Err(err(
                        source,
                        "sweep.scenarios",
                        format!("{s:?}"),
                        "each scenario must be \"P1\" (non-charging) or \"P2\" (charging)",
                    ))
                }
            };
            refuse_repeat(source, "sweep.scenarios", scenarios.contains(&kind), &s)?;
            scenarios.push(kind);
        }
        refuse_empty(source, "sweep.scenarios", scenarios.len(), "scenario")?;

        let mut algorithms = Vec::new();
        for a in strings(g("sweep.algorithms")) {
            let Some(algo) = SweepAlgo::parse(&a) else {
                return Err(err(
                    source,
                    "sweep.algorithms",
                    format!("{a:?}"),
                    &format!(
                        "unknown algorithm (expected one of {}, {})",
                        PolicyKind::NAMES.join(", "),
                        Algo::NAMES.join(", ")
                    ),
                ));
            };
            refuse_repeat(source, "sweep.algorithms", algorithms.contains(&algo), &a)?;
            algorithms.push(algo);
        }
        refuse_empty(source, "sweep.algorithms", algorithms.len(), "algorithm")?;

        let energy = pairs(g("grid.energy"));
        refuse_empty(source, "grid.energy", energy.len(), "[E_Mmax, E_Amax]")?;
        for (i, p) in energy.iter().enumerate() {
            if p[0] <= 0.0 || p[1] <= 0.0 {
                return Err(err(
                    source,
                    &format!("grid.energy[{i}]"),
                    format!("[{}, {}]", p[0], p[1]),
                    "battery capacities must be > 0",
                ));
            }
            if energy[..i].contains(p) {
                return Err(err(
                    source,
                    &format!("grid.energy[{i}]"),
                    format!("[{}, {}]", p[0], p[1]),
                    "listed twice",
                ));
            }
        }
        let k: Vec<u32> = if given("grid.k") {
            ints(g("grid.k")).into_iter().map(|v| v as u32).collect()
        } else {
            vec![]
        };
        for (i, &kk) in k.iter().enumerate() {
            if kk == 0 || kk as usize > MAX_GNS {
                return Err(err(
                    source,
                    &format!("grid.k[{i}]"),
                    kk,
                    &format!("must be in 1..={MAX_GNS}"),
                ));
            }
        }
        let layout_seeds = if given("grid.layout_seeds") {
            ints(g("grid.layout_seeds"))
        } else {
            vec![]
        };
        if !k.is_empty() && layout_seeds.is_empty() {
            return Err(err(
                source,
                "grid.layout_seeds",
                "[]",
                "random layouts (grid.k) need at least one seed",
            ));
        }
        if k.is_empty() && !layout_seeds.is_empty() {
            return Err(err(
                source,
                "grid.layout_seeds",
                fmt_list(&layout_seeds),
                "seeds draw random layouts only for the K values of grid.k, which is empty",
            ));
        }
        let trajectories = if given("grid.trajectories") {
            pairs(g("grid.trajectories"))
        } else {
            vec![]
        };
        for (i, p) in trajectories.iter().enumerate() {
            if !energy.contains(p) {
                return Err(err(
                    source,
                    &format!("grid.trajectories[{i}]"),
                    format!("[{}, {}]", p[0], p[1]),
                    "not a point of grid.energy",
                ));
            }
        }
        let random_episodes = g("random.episodes").as_integer().expect("int") as u32;
        if random_episodes == 0 || random_episodes > 4096 {
            return Err(err(
                source,
                "random.episodes",
                random_episodes,
                "must be in 1..=4096",
            ));
        }
        let int = |k: &str| g(k).as_integer().expect("int") as u64;
        let train = TrainSpec {
            episodes: int("train.episodes"),
            envs: int("train.envs"),
            seed: int("train.seed"),
            eval_episodes: int("train.eval_episodes"),
            checkpoint: {
                let v = g("train.checkpoint").as_str().expect("str");
                CheckpointChoice::parse(v).ok_or_else(|| {
                    err(
                        source,
                        "train.checkpoint",
                        format!("{v:?}"),
                        "must be \"final\" or \"best\"",
                    )
                })?
            },
            sets: list("train.set"),
        };
        // What `airis train` will run with: the base config and then train.set, in that order.
        let evaluates = || -> Result<bool, ConfigError> {
            let sets = [base_sets.clone(), train.sets.clone()].concat();
            Ok(Config::load(base_file.as_deref(), &sets)?.train.eval_every > 0)
        };
        if train.checkpoint == CheckpointChoice::Best && !evaluates()? {
            return Err(err(
                source,
                "train.checkpoint",
                "\"best\"",
                "needs periodic evaluations: train.eval_every > 0 in the base config or in train.set",
            ));
        }
        for (key, v) in [
            ("train.episodes", train.episodes),
            ("train.envs", train.envs),
            ("train.eval_episodes", train.eval_episodes),
        ] {
            if v == 0 {
                return Err(err(source, key, v, "must be ≥ 1"));
            }
        }
        Ok(SweepSpec {
            source: source.to_string(),
            name,
            base,
            base_file,
            base_sets,
            scenarios,
            algorithms,
            seed: int("sweep.seed"),
            energy,
            k,
            layout_seeds,
            trajectories,
            random_episodes,
            train,
            text: text.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SweepSpec, ConfigError> {
        SweepSpec::parse(text, "t.toml", Path::new("."))
    }

    #[test]
    fn minimal_config_takes_defaults() {
        let s = parse("[sweep]\nname = \"x\"\n").unwrap();
        assert_eq!(s.scenarios, vec![ScenarioKind::P2]);
        assert_eq!(
            s.algorithms,
            vec![SweepAlgo::Builtin(PolicyKind::Heuristic)]
        );
        assert_eq!(s.energy, vec![[35000.0, 15000.0]]);
        assert!(s.k.is_empty() && s.trajectories.is_empty());
    }

    #[test]
    fn refusals_name_file_key_and_value() {
        for (text, key, value) in [
            ("[sweep]\nnmae = \"x\"", "sweep.nmae", "\"x\""),
            ("[grid]\nenergy = [[1.0, 2.0, 3.0]]", "grid.energy", ""),
            (
                "[grid]\nenergy = [[-1.0, 2.0]]",
                "grid.energy[0]",
                "[-1, 2]",
            ),
            ("[grid]\nk = [40]\nlayout_seeds = [1]", "grid.k[0]", "40"),
            ("[grid]\nk = [4]", "grid.layout_seeds", "[]"),
            (
                "[sweep]\nalgorithms = [\"dqn\"]",
                "sweep.algorithms",
                "\"dqn\"",
            ),
            ("[sweep]\nscenarios = [\"P3\"]", "sweep.scenarios", "\"P3\""),
            ("[random]\nepisodes = 0", "random.episodes", "0"),
            ("[train]\nenvs = -2", "train.envs", "-2"),
            (
                "[grid]\ntrajectories = [[1.0, 2.0]]",
                "grid.trajectories[0]",
                "[1, 2]",
            ),
            ("[bogus]\nx = 1", "bogus", ""),
        ] {
            let e = parse(text).unwrap_err();
            assert_eq!(e.source, "t.toml", "{text}");
            assert_eq!(e.key, key, "{text}: {e}");
            if !value.is_empty() {
                assert_eq!(e.value, value, "{text}: {e}");
            }
        }
    }

    #[test]
    fn base_overrides_are_checked_by_the_main_config() {
        let e = parse("[sweep]\nset = [\"scenario.e_max=1\"]").unwrap_err();
        assert_eq!(e.key, "scenario.e_max");
        assert!(e.source.contains("--set"), "{e}");
        let s = parse("[sweep]\nset = [\"scenario.n_u=20\"]").unwrap();
        assert_eq!(s.base.scenario.n_u, 20);
    }
}
