//! `airis._airis`: the Rust core of the Python package. One [`Batch`] owns a backend (CPU or
//! wgpu) of N environments and the step's output buffers; Python sees those buffers as numpy
//! arrays that view the Rust memory (no copy), created once and refreshed in place by every
//! `step`. The Gymnasium and PettingZoo classes are thin Python over this (`airis/__init__.py`).

use airis::backend::make_gpu_backend;
use airis::config::{BackendKind, Config};
use airis::env::cpu::CpuBackend;
use airis::env::episode::max_episode_slots;
use airis::env::{
    actions_from_unit, BatchSpec, EnvParams, EpisodeMetrics, LayoutTable, StepBackend, StepInput,
    StepOutput, ACT_DIM, OBS_DIM, TERM,
};
use airis::scenario::{Layout, Scenario, MAX_GNS};
use numpy::ndarray::{ArrayView1, ArrayView2, ShapeBuilder};
use numpy::{Element, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// N environments of one config, stepped as one batch.
#[pyclass(module = "airis._airis")]
struct Batch {
    // `Send + Sync`: pyo3 shares the object between threads, and the step runs with the GIL
    // released.
    backend: Box<dyn StepBackend + Send + Sync>,
    scenario: Scenario,
    e_mmax: Vec<f32>,
    e_amax: Vec<f32>,
    n: usize,
    input: StepInput,
    // Never reallocated after construction: the numpy views point into these buffers.
    out: StepOutput,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    config_toml: String,
    backend_name: String,
    max_episode_slots: u64,
}

fn value_err(msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(msg.to_string())
}

/// A per-environment value checked by the config's own rule for `key`, so that a bad E_Mmax is
/// refused with the rule the CLI applies to `--set scenario.e_mmax=…`.
fn check_with_config(
    file: Option<&PathBuf>,
    sets: &[String],
    extra: &[String],
    what: &str,
) -> PyResult<()> {
    let mut all = sets.to_vec();
    all.extend_from_slice(extra);
    Config::load(file.map(|p| p.as_path()), &all)
        .map(|_| ())
        .map_err(|e| value_err(format!("{what}: {}", reason_with_key(&e))))
}

/// A config error without its source (the per-env argument names it instead).
fn reason_with_key(e: &airis::config::ConfigError) -> String {
    if e.key.is_empty() {
        e.reason.clone()
    } else {
        format!("{} = {}: {}", e.key, e.value, e.reason)
    }
}

fn toml_points(points: &[[f64; 2]]) -> String {
    let p: Vec<String> = points
        .iter()
        .map(|q| format!("[{:?}, {:?}]", q[0], q[1]))
        .collect();
    format!("[{}]", p.join(", "))
}

/// A numpy array of `n` elements that views `ptr` (stride in elements) and keeps `owner` alive.
///
/// # Safety
/// `ptr` must point into a buffer owned by `owner` that is never reallocated or freed while
/// `owner` lives, with `n` elements at the given stride.
unsafe fn view1<'py, T: Element>(
    owner: &Bound<'py, Batch>,
    ptr: *const T,
    n: usize,
    stride: usize,
) -> Bound<'py, PyArray1<T>> {
    let v = unsafe { ArrayView1::from_shape_ptr((n,).strides((stride,)), ptr) };
    unsafe { PyArray1::borrow_from_array(&v, owner.clone().into_any()) }
}

/// As [`view1`], for an `n × OBS_DIM` row-major block.
unsafe fn view_obs<'py>(
    owner: &Bound<'py, Batch>,
    rows: &[[f32; OBS_DIM]],
) -> Bound<'py, PyArray2<f32>> {
    let v = unsafe { ArrayView2::from_shape_ptr((rows.len(), OBS_DIM), rows.as_ptr().cast()) };
    unsafe { PyArray2::borrow_from_array(&v, owner.clone().into_any()) }
}

#[pymethods]
impl Batch {
    /// `config`: a TOML path or None (the embedded default); `sets`: "section.key=value"
    /// overrides; `e_mmax`/`e_amax`: per-env batteries [J] or None (the config's);
    /// `layouts`: GN layouts, each a (K, 2) array [m], with `layout_index` (N,) naming each env's
    /// layout, or None (the config's layout for all).
    #[new]
    #[pyo3(signature = (num_envs, config=None, sets=Vec::new(), backend="cpu", seed=0, e_mmax=None, e_amax=None, layouts=None, layout_index=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        num_envs: usize,
        config: Option<PathBuf>,
        sets: Vec<String>,
        backend: &str,
        seed: u64,
        e_mmax: Option<PyReadonlyArray1<f64>>,
        e_amax: Option<PyReadonlyArray1<f64>>,
        layouts: Option<Vec<PyReadonlyArray2<f64>>>,
        layout_index: Option<PyReadonlyArray1<i64>>,
    ) -> PyResult<Batch> {
        if num_envs == 0 {
            return Err(value_err("num_envs = 0: must be at least 1"));
        }
        let cfg = Config::load(config.as_deref(), &sets).map_err(value_err)?;
        let kind: BackendKind = backend
            .parse()
            .map_err(|e: String| value_err(format!("backend: {e}")))?;
        let scenario = Scenario::from_config(&cfg);
        let station = [
            cfg.scenario.station[0] as f32,
            cfg.scenario.station[1] as f32,
        ];

        let per_env = |a: &Option<PyReadonlyArray1<f64>>, name: &str, default: f64| match a {
            None => Ok(vec![default; num_envs]),
            Some(a) => {
                let v = a.as_array();
                if v.len() != num_envs {
                    return Err(value_err(format!(
                        "{name}: shape ({},), expected ({num_envs},)",
                        v.len()
                    )));
                }
                Ok(v.to_vec())
            }
        };
        let em = per_env(&e_mmax, "e_mmax", cfg.scenario.e_mmax)?;
        let ea = per_env(&e_amax, "e_amax", cfg.scenario.e_amax)?;
        // Each distinct battery pair through the config's rules (they relate the two budgets).
        let mut pairs: BTreeMap<(u64, u64), usize> = BTreeMap::new();
        for i in 0..num_envs {
            pairs.entry((em[i].to_bits(), ea[i].to_bits())).or_insert(i);
        }
        if e_mmax.is_some() || e_amax.is_some() {
            for (&(m, a), &i) in &pairs {
                let (m, a) = (f64::from_bits(m), f64::from_bits(a));
                check_with_config(
                    config.as_ref(),
                    &sets,
                    &[
                        format!("scenario.e_mmax={m:?}"),
                        format!("scenario.e_amax={a:?}"),
                    ],
                    &format!("env {i} (e_mmax[{i}] = {m}, e_amax[{i}] = {a})"),
                )?;
            }
        }

        let (table, index) = match (&layouts, &layout_index) {
            (None, None) => (vec![Layout::from_config(&cfg)], vec![0u32; num_envs]),
            (None, Some(_)) => return Err(value_err("layout_index given without layouts")),
            (Some(ls), idx) => {
                if ls.is_empty() {
                    return Err(value_err("layouts: empty list"));
                }
                let mut table = Vec::with_capacity(ls.len());
                for (j, l) in ls.iter().enumerate() {
                    let v = l.as_array();
                    if v.ncols() != 2 || v.nrows() == 0 || v.nrows() > MAX_GNS {
                        return Err(value_err(format!(
                            "layouts[{j}]: shape ({}, {}), expected (K, 2) with 1 <= K <= {MAX_GNS}",
                            v.nrows(),
                            v.ncols()
                        )));
                    }
                    let pts: Vec<[f64; 2]> = v.rows().into_iter().map(|r| [r[0], r[1]]).collect();
                    check_with_config(
                        config.as_ref(),
                        &sets,
                        &[
                            format!("scenario.k={}", pts.len()),
                            format!("scenario.gn_layout={}", toml_points(&pts)),
                        ],
                        &format!("layouts[{j}]"),
                    )?;
                    let pts32 = pts.iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
                    table.push(Layout::new(pts32, station));
                }
                let index = match idx {
                    None if ls.len() == 1 => vec![0u32; num_envs],
                    None => {
                        return Err(value_err(format!(
                            "layouts: {} layouts given, layout_index (N,) must say which env flies which",
                            ls.len()
                        )))
                    }
                    Some(ix) => {
                        let v = ix.as_array();
                        if v.len() != num_envs {
                            return Err(value_err(format!(
                                "layout_index: shape ({},), expected ({num_envs},)",
                                v.len()
                            )));
                        }
                        let mut out = Vec::with_capacity(num_envs);
                        for (i, &x) in v.iter().enumerate() {
                            if x < 0 || x as usize >= ls.len() {
                                return Err(value_err(format!(
                                    "layout_index[{i}] = {x}: expected 0..{}",
                                    ls.len()
                                )));
                            }
                            out.push(x as u32);
                        }
                        out
                    }
                };
                (table, index)
            }
        };

        let params: Vec<EnvParams> = (0..num_envs)
            .map(|i| EnvParams {
                e_mmax: em[i] as f32,
                e_amax: ea[i] as f32,
                layout_id: index[i],
                _pad: 0,
            })
            .collect();
        let spec = BatchSpec {
            scenario,
            layouts: LayoutTable::new(&table),
            params,
            seed,
        };
        let max_slots = max_episode_slots(&spec);
        let e_mmax: Vec<f32> = spec.params.iter().map(|p| p.e_mmax).collect();
        let e_amax: Vec<f32> = spec.params.iter().map(|p| p.e_amax).collect();
        let backend =
            match make_gpu_backend(kind, &spec).map_err(|e| value_err(format!("{e:#}")))? {
                Some(g) => Box::new(g) as Box<dyn StepBackend + Send + Sync>,
                None => Box::new(CpuBackend::new(spec)),
            };
        let mut b = Batch {
            backend_name: String::new(),
            backend,
            scenario,
            e_mmax,
            e_amax,
            n: num_envs,
            input: StepInput::new(num_envs),
            out: StepOutput::new(num_envs, false),
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            config_toml: cfg.to_toml(),
            max_episode_slots: max_slots,
        };
        b.backend_name = b.backend.name();
        b.reset_all()?;
        Ok(b)
    }

    /// Every env to the start of an episode; the observation buffer holds the first
    /// observations afterwards.
    fn reset(&mut self, py: Python<'_>) -> PyResult<()> {
        py.detach(|| self.reset_all())
    }

    /// One slot of every env. `options` (N,) u32 in {0 CHARGE, 1 COMM, 2 TERM}; `muav` (N, 3)
    /// and `auav` (N, 2) f32, in [-1, 1] (`physical = False`, the actors' tanh outputs, mapped
    /// as MODEL.md §4.4) or in physical units (v [m/s], azimuth [rad], p_t [W]). Non-finite
    /// components become 0 and are counted in the episode's `nonfinite`; they never reach the
    /// state. The GIL is released while the batch steps.
    #[pyo3(signature = (options, muav, auav, physical=false))]
    fn step(
        &mut self,
        py: Python<'_>,
        options: PyReadonlyArray1<u32>,
        muav: PyReadonlyArray2<f32>,
        auav: PyReadonlyArray2<f32>,
        physical: bool,
    ) -> PyResult<()> {
        let n = self.n;
        let (o, m, a) = (options.as_array(), muav.as_array(), auav.as_array());
        if o.len() != n {
            return Err(value_err(format!(
                "option: shape ({},), expected ({n},)",
                o.len()
            )));
        }
        if m.dim() != (n, 3) {
            return Err(value_err(format!(
                "muav: shape {:?}, expected ({n}, 3)",
                m.dim()
            )));
        }
        if a.dim() != (n, 2) {
            return Err(value_err(format!(
                "auav: shape {:?}, expected ({n}, 2)",
                a.dim()
            )));
        }
        // Checked before anything is written: a refused step changes nothing.
        if let Some((i, &x)) = o.iter().enumerate().find(|(_, &x)| x > TERM) {
            return Err(value_err(format!(
                "option[{i}] = {x}: expected 0 (CHARGE), 1 (COMM) or 2 (TERM)"
            )));
        }
        let sc = &self.scenario;
        for (i, (dst, opt)) in self
            .input
            .actions
            .iter_mut()
            .zip(self.input.options.iter_mut())
            .enumerate()
        {
            *opt = o[i];
            let u: [f32; ACT_DIM] = [m[(i, 0)], m[(i, 1)], m[(i, 2)], a[(i, 0)], a[(i, 1)]];
            *dst = if physical {
                u
            } else {
                actions_from_unit(sc, u)
            };
        }
        let (backend, input, out) = (&mut self.backend, &self.input, &mut self.out);
        py.detach(|| backend.step(input, out))
            .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
        for (t, &d) in self.terminated.iter_mut().zip(&self.out.done) {
            *t = d != 0;
        }
        Ok(())
    }

    /// Zero-copy views of the step's buffers, keyed by name (created once; every step rewrites
    /// them in place). `episode_*` and `final_obs` are meaningful where `terminated` is true.
    fn views<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let d = pyo3::types::PyDict::new(slf.py());
        let b = slf.borrow();
        let n = b.n;
        let out = &b.out;
        // SAFETY: every buffer belongs to `out`/`b`, sized once for n envs and never
        // reallocated; each view holds a reference to `slf`, which owns them.
        unsafe {
            d.set_item("obs", view_obs(slf, &out.obs))?;
            d.set_item("final_obs", view_obs(slf, &out.terminal_obs))?;
            d.set_item("reward", view1(slf, out.reward.as_ptr(), n, 1))?;
            d.set_item(
                "reward_option",
                view1(slf, out.reward_option.as_ptr(), n, 1),
            )?;
            d.set_item("rate", view1(slf, out.rate.as_ptr(), n, 1))?;
            d.set_item("valid", view1(slf, out.valid.as_ptr(), n, 1))?;
            d.set_item("option", view1(slf, out.option.as_ptr(), n, 1))?;
            d.set_item("prev_option", view1(slf, out.prev_option.as_ptr(), n, 1))?;
            d.set_item("returning", view1(slf, out.returning.as_ptr(), n, 1))?;
            d.set_item("terminated", view1(slf, b.terminated.as_ptr(), n, 1))?;
            d.set_item("truncated", view1(slf, b.truncated.as_ptr(), n, 1))?;
            // One strided view per metric: every field of EpisodeMetrics is 4 bytes.
            let stride = std::mem::size_of::<EpisodeMetrics>() / 4;
            let base = out.episode.as_ptr() as *const u8;
            macro_rules! metric {
                ($($f:ident: $t:ty),*) => {$(
                    let p = base.add(std::mem::offset_of!(EpisodeMetrics, $f)) as *const $t;
                    d.set_item(concat!("episode_", stringify!($f)), view1(slf, p, n, stride))?;
                )*};
            }
            metric!(n_tau: u32, charges: u32, crashed: u32, cross_border: u32, invalid: u32,
                    nonfinite: u32, e_m: f32, e_a: f32, throughput: f32, e_mmax: f32, e_amax: f32);
        }
        Ok(d)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n
    }

    /// The resolved config as TOML (what a run should record to be reproduced).
    #[getter]
    fn config_toml(&self) -> &str {
        &self.config_toml
    }

    /// `"cpu (T threads, KERNEL)"` or `"gpu: <adapter>"`.
    #[getter]
    fn backend(&self) -> &str {
        &self.backend_name
    }

    /// Slots within which every episode ends (MODEL.md §3.8); a wrapper that runs longer has a bug.
    #[getter]
    fn max_episode_slots(&self) -> u64 {
        self.max_episode_slots
    }

    /// (v_max [m/s], p_tmax [W]): the physical ranges the unit actions map onto.
    #[getter]
    fn action_scale(&self) -> (f32, f32) {
        (self.scenario.v_max, self.scenario.p_tmax)
    }

    /// Each env's (E_Mmax, E_Amax) [J], as numpy copies.
    fn batteries<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        (
            PyArray1::from_slice(py, &self.e_mmax),
            PyArray1::from_slice(py, &self.e_amax),
        )
    }

    /// E_th [J]: the learners and the random baseline offer TERM only once E_M <= E_th
    /// (the option mask of MODEL.md §6).
    #[getter]
    fn e_th(&self) -> f32 {
        self.scenario.e_th
    }

    /// 0 in P1 (no CHARGE: every option but TERM is COMM), 1 in P2.
    #[getter]
    fn charging(&self) -> u32 {
        self.scenario.charging
    }
}

impl Batch {
    fn reset_all(&mut self) -> PyResult<()> {
        let b = &mut self.backend;
        b.reset();
        let obs = b
            .observe()
            .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
        // Copied into the existing buffer: the numpy views must keep pointing at it.
        self.out.obs.copy_from_slice(&obs);
        self.out.prev_option.fill(airis::env::COMM);
        self.out.returning.fill(false);
        self.terminated.fill(false);
        Ok(())
    }
}

#[pymodule]
fn _airis(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Batch>()?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("ACT_DIM", ACT_DIM)?;
    m.add("MAX_GNS", MAX_GNS)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
