//! Scenario distributions (`[env_dist]`, MODEL.md §1.7): one concept for training, evaluation,
//! sweeps and `VecEnv`. [`ScenarioDist`] is the validated support; [`ScenarioDist::draw`] turns
//! one environment's random stream into a concrete scenario (its [`EnvParams`] and GN layout),
//! valid by construction. Training redraws at every reset ([`Redraw`], run by the episode runner);
//! evaluation draws once per environment ([`ScenarioDist::spec`]), so env i of a benchmark is
//! always the same scenario.
//!
//! As gymnax keeps `EnvParams` apart from the state, a draw only replaces an environment's
//! params and its row of the layout table (one row per environment); the physics never changes.

use super::{BatchSpec, EnvParams, LayoutTable};
use crate::config::Config;
use crate::rng::Pcg32;
use crate::scenario::{Layout, Scenario};
use serde::{Deserialize, Serialize};

/// Salt of the scenario streams, so they never coincide with a policy's `Pcg32::for_env(seed, i)`.
const STREAM_SALT: u64 = 0x5ce4_a210_d157_0001;

/// Where a drawn layout came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LayoutSource {
    /// The base scenario's own layout (`[scenario]`).
    Base,
    /// `Layout::random(k, seed)`.
    Seed(u64),
}

/// One drawn scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Drawn {
    pub e_mmax: f32,
    pub e_amax: f32,
    pub source: LayoutSource,
    pub layout: Layout,
}

impl Drawn {
    /// The scenario's params, its layout in row `layout_id` of the table.
    pub fn params(&self, layout_id: u32) -> EnvParams {
        EnvParams {
            e_mmax: self.e_mmax,
            e_amax: self.e_amax,
            layout_id,
            _pad: 0,
        }
    }

    /// The base config with this scenario's batteries, K and explicit layout: what
    /// `airis bound` and a per-point config see.
    pub fn config(&self, base: &Config) -> Config {
        let mut c = base.clone();
        c.env_dist.enabled = false;
        c.scenario.e_mmax = self.e_mmax as f64;
        c.scenario.e_amax = self.e_amax as f64;
        c.scenario.k = self.layout.points.len() as u32;
        c.scenario.gn_layout = self
            .layout
            .points
            .iter()
            .map(|p| [p[0] as f64, p[1] as f64])
            .collect();
        c
    }
}

/// The support of a validated `[env_dist]`.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioDist {
    layout_seeds: [u64; 2],
    k: [u32; 2],
    canonical: f32,
    e_mmax: [f32; 2],
    e_amax: [f32; 2],
    batteries: Vec<[f32; 2]>,
    sequential: bool,
    base: Layout,
    station: [f32; 2],
}

/// Uniform in [lo, hi] from one draw.
fn between(rng: &mut Pcg32, r: [f32; 2]) -> f32 {
    r[0] + (r[1] - r[0]) * rng.uniform()
}

/// Uniform in 0..n (n ≥ 1) from two draws (64 bits, so the bias is below 2⁻³²).
fn below(rng: &mut Pcg32, n: u64) -> u64 {
    let x = ((rng.draw() as u64) << 32) | rng.draw() as u64;
    ((x as u128 * n as u128) >> 64) as u64
}

impl ScenarioDist {
    /// The distribution of a validated config, or `None` when `env_dist.enabled` is false.
    pub fn of(cfg: &Config) -> Option<ScenarioDist> {
        let d = &cfg.env_dist;
        if !d.enabled {
            return None;
        }
        let f = |r: [f64; 2]| [r[0] as f32, r[1] as f32];
        Some(ScenarioDist {
            layout_seeds: d.layout_seeds,
            k: d.k,
            canonical: d.canonical as f32,
            e_mmax: f(d.e_mmax),
            e_amax: f(d.e_amax),
            batteries: d.batteries.iter().map(|p| f(*p)).collect(),
            sequential: d.sequential,
            base: Layout::from_config(cfg),
            station: [
                cfg.scenario.station[0] as f32,
                cfg.scenario.station[1] as f32,
            ],
        })
    }

    /// The same distribution with `canonical` as the share of draws on the base layout (the
    /// validation set's `train.eval_canonical`). Every draw takes the same words whatever the
    /// share, so the layouts and batteries of the other draws do not move.
    pub fn with_canonical(mut self, canonical: f32) -> ScenarioDist {
        self.canonical = canonical;
        self
    }

    /// The largest battery (E_Mmax or E_Amax, J) any draw can give: what bounds an episode's
    /// length over the distribution ([`crate::env::episode::max_episode_slots_at`]).
    pub fn battery_max(&self) -> f32 {
        if self.batteries.is_empty() {
            self.e_mmax[1].max(self.e_amax[1])
        } else {
            self.batteries
                .iter()
                .fold(0.0f32, |m, p| m.max(p[0]).max(p[1]))
        }
    }

    /// Environment `env`'s scenario stream under `seed`.
    pub fn stream(seed: u64, env: usize) -> Pcg32 {
        Pcg32::for_env(seed ^ STREAM_SALT, env as u64)
    }

    /// Env `env`'s next scenario from its stream. Every draw takes the same number of words
    /// from the stream, whatever is drawn, so the streams stay aligned across choices.
    pub fn draw(&self, env: usize, episode: u64, rng: &mut Pcg32) -> Drawn {
        let use_base = rng.uniform() < self.canonical;
        let k = self.k[0] + below(rng, (self.k[1] - self.k[0]) as u64 + 1) as u32;
        let span = self.layout_seeds[1] - self.layout_seeds[0];
        let pick = below(rng, span);
        let (mm, ma) = (between(rng, self.e_mmax), between(rng, self.e_amax));
        let pair = below(rng, self.batteries.len().max(1) as u64) as usize;
        // `sequential`: env i's e-th episode takes entry i + e·N of the enumeration (N = 1 in
        // evaluation, where each env flies one episode).
        let nth = env as u64 + episode;
        let seed = self.layout_seeds[0] + if self.sequential { nth % span } else { pick };
        let (e_mmax, e_amax) = if self.batteries.is_empty() {
            (mm, ma)
        } else {
            let i = if self.sequential {
                (nth % self.batteries.len() as u64) as usize
            } else {
                pair
            };
            (self.batteries[i][0], self.batteries[i][1])
        };
        let (source, layout) = if use_base {
            (LayoutSource::Base, self.base.clone())
        } else {
            (
                LayoutSource::Seed(seed),
                Layout::random(k as usize, seed, self.station),
            )
        };
        Drawn {
            e_mmax,
            e_amax,
            source,
            layout,
        }
    }

    /// A batch of `n` environments, env i flying the first draw of its stream under `seed`
    /// (one row of the layout table each), and those draws.
    pub fn spec(&self, cfg: &Config, n: usize, seed: u64) -> (BatchSpec, Vec<Drawn>) {
        let drawn: Vec<Drawn> = (0..n)
            .map(|i| self.draw(i, 0, &mut Self::stream(seed, i)))
            .collect();
        let layouts: Vec<Layout> = drawn.iter().map(|d| d.layout.clone()).collect();
        let spec = BatchSpec {
            scenario: Scenario::from_config(cfg),
            layouts: LayoutTable::new(&layouts),
            params: drawn
                .iter()
                .enumerate()
                .map(|(i, d)| d.params(i as u32))
                .collect(),
            seed,
        };
        (spec, drawn)
    }
}

/// The redraw at every reset of a training batch: each environment's stream and how many
/// episodes it has finished (both saved in checkpoints, so a resumed run draws what the
/// uninterrupted one would).
#[derive(Clone, Debug)]
pub struct Redraw {
    pub dist: ScenarioDist,
    pub streams: Vec<Pcg32>,
    pub episodes: Vec<u64>,
}

/// What a checkpoint keeps of a [`Redraw`] and of the scenarios being flown.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RedrawState {
    pub streams: Vec<(u32, u32)>,
    pub episodes: Vec<u64>,
    pub params: Vec<EnvParams>,
    /// Each env's GN tour (in link order).
    pub points: Vec<Vec<[f32; 2]>>,
}

impl Redraw {
    /// The redraw of a batch built with [`ScenarioDist::spec`] under the same `seed` (its streams
    /// continue after the first draw).
    pub fn new(dist: ScenarioDist, n: usize, seed: u64) -> Redraw {
        let streams = (0..n)
            .map(|i| {
                let mut s = ScenarioDist::stream(seed, i);
                dist.draw(i, 0, &mut s);
                s
            })
            .collect();
        Redraw {
            dist,
            streams,
            episodes: vec![0; n],
        }
    }

    /// Env `i`'s next scenario (its episode count advanced).
    pub fn next(&mut self, i: usize) -> Drawn {
        self.episodes[i] += 1;
        let n = self.streams.len() as u64;
        // In sequential order env i's e-th episode is entry i + e·N.
        let nth = self.episodes[i] * n;
        self.dist.draw(i, nth, &mut self.streams[i])
    }

    /// The checkpoint of the redraw and of the batch's current scenarios.
    pub fn save(&self, spec: &BatchSpec) -> RedrawState {
        RedrawState {
            streams: self.streams.iter().map(|s| (s.state, s.inc)).collect(),
            episodes: self.episodes.clone(),
            params: spec.params.clone(),
            points: (0..spec.num_envs())
                .map(|i| spec.layouts.tour(spec.params[i].layout_id).to_vec())
                .collect(),
        }
    }

    /// Continues from a checkpoint: the streams, and every env's scenario set on `env`.
    pub fn restore(
        &mut self,
        saved: &RedrawState,
        env: &mut dyn super::StepBackend,
    ) -> anyhow::Result<()> {
        let n = self.streams.len();
        anyhow::ensure!(
            saved.streams.len() == n && saved.params.len() == n && saved.points.len() == n,
            "the checkpoint's scenarios are for {} environments, not {n}",
            saved.streams.len()
        );
        for (s, &(state, inc)) in self.streams.iter_mut().zip(&saved.streams) {
            *s = Pcg32 { state, inc };
        }
        self.episodes.clone_from(&saved.episodes);
        for i in 0..n {
            // The saved tour is set as it is: no nearest-neighbour pass to recompute it.
            let tour = saved.points[i].clone();
            let layout = Layout {
                points: tour.clone(),
                tour,
            };
            env.set_scenario(i, saved.params[i], &layout)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist(sets: &[&str]) -> (Config, ScenarioDist) {
        let mut all = vec!["env_dist.enabled=true".to_string()];
        all.extend(sets.iter().map(|s| s.to_string()));
        let cfg = Config::load(None, &all).unwrap();
        let d = ScenarioDist::of(&cfg).unwrap();
        (cfg, d)
    }

    #[test]
    fn draws_stay_inside_the_support_and_cover_it() {
        let (_, d) = dist(&["env_dist.k=[6,14]", "env_dist.layout_seeds=[100,200]"]);
        let mut seen_k = [false; 15];
        let (mut lo, mut hi) = (f32::MAX, 0.0f32);
        for i in 0..400 {
            let x = d.draw(i, 0, &mut ScenarioDist::stream(3, i));
            let k = x.layout.points.len();
            assert!((6..=14).contains(&k), "{k}");
            seen_k[k] = true;
            assert!((30000.0..=45000.0).contains(&x.e_mmax));
            assert!((5000.0..=15000.0).contains(&x.e_amax));
            match x.source {
                LayoutSource::Seed(s) => assert!((100..200).contains(&s), "{s}"),
                LayoutSource::Base => panic!("canonical = 0 drew the base"),
            }
            lo = lo.min(x.e_mmax);
            hi = hi.max(x.e_mmax);
        }
        assert!(seen_k[6..=14].iter().all(|s| *s), "{seen_k:?}");
        assert!(lo < 31000.0 && hi > 44000.0, "{lo} {hi}");
    }

    #[test]
    fn the_same_stream_draws_the_same_scenarios() {
        let (cfg, d) = dist(&["env_dist.k=[6,14]"]);
        let (a, da) = d.spec(&cfg, 16, 7);
        let (b, db) = d.spec(&cfg, 16, 7);
        assert_eq!(da, db);
        assert_eq!(a.params, b.params);
        let (_, dc) = d.spec(&cfg, 16, 8);
        assert_ne!(da, dc, "another seed draws other scenarios");
        // The redraw continues each env's stream after its first draw.
        let mut r = Redraw::new(d.clone(), 16, 7);
        let mut s = ScenarioDist::stream(7, 5);
        d.draw(5, 0, &mut s);
        assert_eq!(r.next(5), d.draw(5, 16, &mut s));
    }

    #[test]
    fn canonical_one_is_the_base_layout_and_lists_replace_the_ranges() {
        let (cfg, d) = dist(&[
            "env_dist.canonical=1.0",
            "env_dist.batteries=[[30000,15000],[45000,5000]]",
            "env_dist.sequential=true",
        ]);
        let (spec, drawn) = d.spec(&cfg, 4, 0);
        let base = Layout::from_config(&cfg);
        for (i, x) in drawn.iter().enumerate() {
            assert_eq!(x.source, LayoutSource::Base);
            assert_eq!(x.layout, base);
            let want = [[30000.0, 15000.0], [45000.0, 5000.0]][i % 2];
            assert_eq!([x.e_mmax, x.e_amax], want);
            assert_eq!(spec.params[i].layout_id, i as u32);
        }
    }

    /// `train.eval_canonical`: a larger share of the validation set on the base layout moves no
    /// other draw, and the batteries of every draw stay the training distribution's.
    #[test]
    fn a_larger_canonical_share_keeps_the_other_draws() {
        let (cfg, d) = dist(&["env_dist.canonical=0.1"]);
        let (_, few) = d.spec(&cfg, 200, 9);
        let (_, many) = d.clone().with_canonical(0.5).spec(&cfg, 200, 9);
        let base = |v: &[Drawn]| v.iter().filter(|x| x.source == LayoutSource::Base).count();
        let (nf, nm) = (base(&few), base(&many));
        assert!(
            (5..=40).contains(&nf) && (70..=130).contains(&nm),
            "{nf} {nm}"
        );
        for (a, b) in few.iter().zip(&many) {
            assert_eq!([a.e_mmax, a.e_amax], [b.e_mmax, b.e_amax]);
            match (a.source, b.source) {
                (LayoutSource::Base, s) => assert_eq!(s, LayoutSource::Base),
                (_, LayoutSource::Base) => {}
                _ => assert_eq!(a, b),
            }
        }
        let (_, all) = d.with_canonical(1.0).spec(&cfg, 50, 9);
        assert_eq!(base(&all), 50);
    }

    #[test]
    fn sequential_takes_the_layout_seeds_in_turn() {
        let (cfg, d) = dist(&["env_dist.sequential=true", "env_dist.layout_seeds=[50,53]"]);
        let (_, drawn) = d.spec(&cfg, 5, 0);
        let seeds: Vec<_> = drawn.iter().map(|x| x.source).collect();
        let want = [50, 51, 52, 50, 51].map(LayoutSource::Seed);
        assert_eq!(seeds, want);
    }
}
