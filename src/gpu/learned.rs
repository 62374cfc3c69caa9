//! A trained policy on the device: the networks of a checkpoint (safetensors, as `airis train`
//! saves them) packed into one storage buffer, and `shaders/learned_policy.wgsl` running the
//! greedy option choice, the actors and the action head inside the fused rollout
//! ([`LearnedPolicy::step_many`], [`LearnedPolicy::run_first_episodes`]): one submission steps
//! every environment for many slots without a host round trip, whatever their GN layouts and
//! batteries. [`LearnedPolicy::probe`] runs the same decision on given observations (the parity
//! test against the dfdx forward).

use super::buffers;
use super::buffers::Kernel;
use super::fused::{FusedPass, FusedTiming, ROLLOUT_CHUNK};
use super::{shader_source, GpuBackend, WG_SIZE};
use crate::config::Config;
use crate::env::episode::RolloutResult;
use crate::env::{ACT_DIM, OBS_DIM};
use crate::learn::action_head::ActionHead;
use crate::learn::features::Features;
use crate::learn::maddpoc::mask_of;
use crate::learn::Algo;
use anyhow::{bail, ensure, Context, Result};
use bytemuck::{Pod, Zeroable};
use std::cell::OnceCell;
use std::collections::HashMap;
use std::path::Path;
use wgpu::util::DeviceExt;

/// The WGSL of the learned policy (appended to [`shader_source`]'s with its width set).
pub const LEARNED_SOURCE: &str = include_str!("../../shaders/learned_policy.wgsl");
const WIDTH_LINE: &str = "const LP_H: u32 = 128u;";

crate::wgsl_record! {
    /// `LearnedCfg` in learned_policy.wgsl (its group-1 uniform).
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct LearnedCfg {
        pub options: u32,
        pub joint: u32,
        pub mask_on: u32,
        pub mask_frac: f32,
        pub features: u32,
        pub head: u32,
        pub off_q: u32,
        pub off_beta: u32,
        pub off_m: u32,
        pub off_a: u32,
        /// 1 / joules per unit of the `scenario` features' energies (the host's f32 reciprocal,
        /// so both sides multiply by the same bits).
        pub energy_unit_inv: f32,
        pub _pad1: u32,
    }
}

/// A checkpoint's acting networks, packed for [`LearnedPolicy`].
#[derive(Clone, Debug)]
pub struct LearnedNets {
    pub algo: Algo,
    pub hidden: usize,
    pub cfg: LearnedCfg,
    /// Every network as learned_policy.wgsl reads it (`wts`).
    pub words: Vec<f32>,
}

/// One network's file, the prefix of its MLP's tensor names and its output width.
#[derive(Clone)]
struct NetFile {
    file: &'static str,
    prefix: &'static str,
    out: usize,
}

/// The networks each algorithm acts with: option nets (Q_Ω, β) when hierarchical, then the
/// actor(s). Every one is `Mlp<12, H, O>` (src/learn/nets.rs), so all five share the kernel.
fn acting_nets(algo: Algo) -> (bool, Vec<NetFile>) {
    let net = |file, prefix, out| NetFile { file, prefix, out };
    let options = || vec![net("q_omega", "", 3), net("beta", "", 3)];
    let pair = || vec![net("actor_m", "0.", 3), net("actor_a", "0.", 2)];
    match algo {
        Algo::Maddpoc | Algo::MaddpocNm => (false, [options(), pair()].concat()),
        Algo::Ddpoc => (true, [options(), vec![net("actor", "0.", 5)]].concat()),
        // OC acts greedily with its Gaussian policy's mean μ(o).
        Algo::Oc => (true, [options(), vec![net("policy", "mu.0.", 5)]].concat()),
        Algo::CtMaddpg => (false, pair()),
    }
}

/// A tensor's shape and values.
type Tensor = (Vec<usize>, Vec<f32>);

/// The f32 tensors of a safetensors file by name.
fn read_safetensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    let b = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let bad = |what: &str| anyhow::anyhow!("{}: not a safetensors file ({what})", path.display());
    let len = u64::from_le_bytes(b.get(..8).ok_or_else(|| bad("no header"))?.try_into()?);
    let data_at = 8usize
        .checked_add(len as usize)
        .filter(|e| *e <= b.len())
        .ok_or_else(|| bad("header length"))?;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&b[8..data_at]).map_err(|_| bad("header JSON"))?;
    let data = &b[data_at..];
    let mut out = HashMap::new();
    for (name, t) in header {
        if name == "__metadata__" {
            continue;
        }
        let dtype = t["dtype"].as_str().unwrap_or("?");
        ensure!(
            dtype == "F32",
            "{}: tensor {name} is {dtype}, not F32",
            path.display()
        );
        let dims = |v: &serde_json::Value| -> Option<Vec<usize>> {
            v.as_array()?
                .iter()
                .map(|d| d.as_u64().map(|d| d as usize))
                .collect()
        };
        let shape = dims(&t["shape"]).ok_or_else(|| bad("shape"))?;
        let span = dims(&t["data_offsets"]).ok_or_else(|| bad("data_offsets"))?;
        let (lo, hi) = (span[0], span[1]);
        ensure!(
            span.len() == 2 && lo <= hi && hi <= data.len(),
            "{}: tensor {name} lies outside the file",
            path.display()
        );
        ensure!(
            hi - lo == 4 * shape.iter().product::<usize>(),
            "{}: tensor {name} has {} bytes for shape {shape:?}",
            path.display(),
            hi - lo
        );
        let v = data[lo..hi]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.insert(name, (shape, v));
    }
    Ok(out)
}

/// Appends `dir/NAME.safetensors`'s MLP 12 → h → h → out to `words` as learned_policy.wgsl reads
/// it (`wts`): weights as dfdx stores them (out × in) but W2 transposed, each bias zero-padded
/// to whole vec4s.
fn pack_net(dir: &Path, net: &NetFile, h: usize, words: &mut Vec<f32>) -> Result<()> {
    let path = dir.join(format!("{}.safetensors", net.file));
    let tensors = read_safetensors(&path)?;
    let layers = [
        (format!("{}0.0", net.prefix), h, OBS_DIM),
        (format!("{}1.0", net.prefix), h, h),
        (format!("{}2", net.prefix), net.out, h),
    ];
    for (name, rows, cols) in layers {
        for (key, shape) in [
            (format!("{name}.weight"), vec![rows, cols]),
            (format!("{name}.bias"), vec![rows]),
        ] {
            let (got, v) = tensors.get(&key).with_context(|| {
                format!(
                    "{}: no tensor {key} (train.hidden = {h}; is this {}'s checkpoint?)",
                    path.display(),
                    net.file
                )
            })?;
            ensure!(
                *got == shape,
                "{}: tensor {key} has shape {got:?}, expected {shape:?} (train.hidden = {h})",
                path.display()
            );
            if key == format!("{}1.0.weight", net.prefix) {
                // W2 transposed: the shader adds layer 1's unit k into every sum by row k.
                words.extend((0..rows * cols).map(|i| v[(i % rows) * cols + i / rows]));
            } else {
                words.extend_from_slice(v);
            }
            words.resize(words.len().next_multiple_of(4), 0.0);
        }
    }
    Ok(())
}

impl LearnedNets {
    /// The acting networks of `algo` in the checkpoint folder `dir` (the one holding
    /// state.json), trained with `cfg`.
    pub fn load(dir: &Path, algo: Algo, cfg: &Config) -> Result<LearnedNets> {
        let h = cfg.train.hidden as usize;
        ensure!(
            [64, 128, 256].contains(&h),
            "train.hidden = {h} is not one of 64, 128, 256"
        );
        let features: Features =
            (cfg.train.features.parse()).map_err(|e| anyhow::anyhow!("train.features: {e}"))?;
        let head: ActionHead = (cfg.train.action_head.parse())
            .map_err(|e| anyhow::anyhow!("train.action_head: {e}"))?;
        let mask = mask_of(cfg, algo != Algo::MaddpocNm);
        let (joint, nets) = acting_nets(algo);
        let mut words = Vec::new();
        let mut offs = Vec::new();
        for n in &nets {
            offs.push((words.len() / 4) as u32);
            pack_net(dir, n, h, &mut words)?;
        }
        let options = algo.hierarchical();
        let (off_q, off_beta, actors) = if options {
            (offs[0], offs[1], &offs[2..])
        } else {
            (0, 0, &offs[..])
        };
        let cfg = LearnedCfg {
            options: options as u32,
            joint: joint as u32,
            mask_on: mask.enabled as u32,
            mask_frac: mask.frac,
            // The codes of learned_policy.wgsl.
            features: match features {
                Features::Paper => 0,
                Features::Offset => 1,
                Features::GnOffset => 2,
                Features::Scenario => 3,
                Features::ScenarioClock => 4,
                Features::ScenarioFrame => 5,
            },
            head: match head {
                ActionHead::Polar => 0,
                ActionHead::Xy => 1,
                ActionHead::GnFrame => 2,
            },
            off_q,
            off_beta,
            off_m: actors[0],
            off_a: *actors.get(1).unwrap_or(&actors[0]),
            energy_unit_inv: 1.0 / crate::learn::features::ENERGY_UNIT_J,
            _pad1: 0,
        };
        Ok(LearnedNets {
            algo,
            hidden: h,
            cfg,
            words,
        })
    }

    /// The networks and training config of a checkpoint (a training output folder or its
    /// checkpoint folder, as `airis eval --checkpoint` takes it).
    pub fn from_checkpoint(checkpoint: &Path) -> Result<(LearnedNets, Config)> {
        let (dir, st) = crate::learn::train::load_state(checkpoint)?;
        let cfg = crate::learn::train::config_from_state(&st)?;
        Ok((LearnedNets::load(&dir, st.args.algo, &cfg)?, cfg))
    }

    /// The WGSL program with this checkpoint's width.
    pub fn source(&self) -> String {
        debug_assert!(LEARNED_SOURCE.contains(WIDTH_LINE));
        let lp =
            LEARNED_SOURCE.replace(WIDTH_LINE, &format!("const LP_H: u32 = {}u;", self.hidden));
        format!("{}{lp}", shader_source())
    }
}

crate::wgsl_record! {
    /// One row of `learned_probe_kernel` (the parity test): the observation it is given, and
    /// the decision the kernel writes back into the same row.
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct Probe {
        /// In: the raw observation.
        pub obs: [f32; OBS_DIM],
        /// In: what the `scenario` features read of the env: the next GN (observation units),
        /// E_Mmax, E_Amax (J) and the link clock ([`crate::learn::features::EnvInfo`]).
        pub env: [f32; 5],
        /// In: the option of the previous slot.
        pub prev_option: u32,
        /// In: 1 while the env is returning (TERM forced).
        pub returning: u32,
        /// Out: the option executed (TERM where returning).
        pub option: u32,
        /// Out: actor outputs u ∈ [−1, 1]^5.
        pub units: [f32; ACT_DIM],
        /// Out: physical actions of the action head.
        pub actions: [f32; ACT_DIM],
        /// Out: Q_Ω of the three options.
        pub q: [f32; 3],
        /// Out: β of the three options.
        pub beta: [f32; 3],
    }
}

/// A checkpoint's policy loaded onto one [`GpuBackend`]'s device.
pub struct LearnedPolicy {
    pub nets_cfg: LearnedCfg,
    hidden: usize,
    bgl1: wgpu::BindGroupLayout,
    module: wgpu::ShaderModule,
    layout: wgpu::PipelineLayout,
    // Compiled on first use: lavapipe takes tens of seconds per kernel, and a probe needs only
    // its own.
    pipe: OnceCell<wgpu::ComputePipeline>,
    probe_pipe: OnceCell<wgpu::ComputePipeline>,
    no_probe: wgpu::Buffer,
    bind: wgpu::BindGroup,
    bind_tail: wgpu::BindGroup,
    bind1: wgpu::BindGroup,
    cfg_buf: wgpu::Buffer,
    wts: wgpu::Buffer,
}

impl LearnedPolicy {
    /// The learned kernels for `g`'s device (compiled on first use) with `nets` uploaded.
    pub fn new(g: &GpuBackend, nets: &LearnedNets) -> Result<LearnedPolicy> {
        let dev = &g.device;
        let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("airis.learned.wgsl"),
            source: wgpu::ShaderSource::Wgsl(nets.source().into()),
        });
        let bgl0 = Kernel::Fused.bind_group_layout(dev);
        let entry = |binding, ty| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let bgl1 = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("airis.learned"),
            entries: &[
                entry(0, wgpu::BufferBindingType::Uniform),
                entry(1, wgpu::BufferBindingType::Storage { read_only: true }),
                entry(2, wgpu::BufferBindingType::Storage { read_only: false }),
            ],
        });
        let layout = dev.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("airis.learned"),
            bind_group_layouts: &[Some(&bgl0), Some(&bgl1)],
            immediate_size: 0,
        });
        // The fused kernel never touches the probe binding; one row fills it.
        let no_probe = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("airis.learned.no-probe"),
            size: std::mem::size_of::<Probe>() as u64,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let (cfg_buf, wts, bind1) = upload(dev, &bgl1, nets, &no_probe);
        Ok(LearnedPolicy {
            nets_cfg: nets.cfg,
            hidden: nets.hidden,
            bind: g.buf.bind_group(dev, Kernel::Fused, &bgl0, &g.buf.control),
            bind_tail: g
                .buf
                .bind_group(dev, Kernel::Fused, &bgl0, &g.buf.control_tail),
            bind1,
            bgl1,
            module,
            layout,
            pipe: OnceCell::new(),
            probe_pipe: OnceCell::new(),
            no_probe,
            cfg_buf,
            wts,
        })
    }

    /// Replaces the networks with another checkpoint's of the same width (the kernels stay
    /// compiled).
    pub fn reload(&mut self, g: &GpuBackend, nets: &LearnedNets) -> Result<()> {
        ensure!(
            nets.hidden == self.hidden,
            "train.hidden = {} differs from the loaded policy's {}",
            nets.hidden,
            self.hidden
        );
        (self.cfg_buf, self.wts, self.bind1) = upload(&g.device, &self.bgl1, nets, &self.no_probe);
        self.nets_cfg = nets.cfg;
        Ok(())
    }

    fn pipeline<'a>(
        &'a self,
        g: &GpuBackend,
        cell: &'a OnceCell<wgpu::ComputePipeline>,
        entry: &str,
    ) -> &'a wgpu::ComputePipeline {
        cell.get_or_init(|| {
            g.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: Some(&self.layout),
                    module: &self.module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                })
        })
    }

    /// Runs `k` slots of every environment of `g` with this policy on the device, one
    /// submission (as [`GpuBackend::step_many`] does for the built-in policies).
    pub fn step_many(&self, g: &mut GpuBackend, k: u32, trace_env0: bool) -> Result<FusedTiming> {
        let pipe = self.pipeline(g, &self.pipe, "learned_kernel");
        g.submit_fused(
            k,
            trace_env0,
            &FusedPass {
                pipe,
                bind: &self.bind,
                bind_tail: &self.bind_tail,
                extra: Some(&self.bind1),
                code: 2,
            },
        )
    }

    /// Every environment of `g` to the end of its first episode with this policy on the device
    /// ([`GpuBackend::run_first_episodes`] with the learned kernel).
    pub fn run_first_episodes(
        &self,
        g: &mut GpuBackend,
        trace_env0: bool,
    ) -> Result<RolloutResult> {
        g.first_episodes_by(trace_env0, |g| {
            self.step_many(g, ROLLOUT_CHUNK, trace_env0).map(drop)
        })
    }

    /// The decisions of the fused kernel at raw observations `obs` (the environment's, before
    /// `train.features`), previous options and returning flags, with every network evaluated.
    /// `env[i]`: the next GN and batteries of row i's env (see [`Probe::env`]).
    pub fn probe(
        &self,
        g: &GpuBackend,
        obs: &[[f32; OBS_DIM]],
        env: &[[f32; 5]],
        prev: &[u32],
        returning: &[bool],
    ) -> Result<Vec<Probe>> {
        let n = obs.len();
        ensure!(
            prev.len() == n && returning.len() == n && env.len() == n,
            "probe: {n} observations, {} env rows, {} previous options, {} returning flags",
            env.len(),
            prev.len(),
            returning.len()
        );
        let groups = n.div_ceil(WG_SIZE as usize);
        if groups > 65535 {
            bail!(
                "probe: {n} rows exceed one dispatch row (at most {})",
                65535 * WG_SIZE
            );
        }
        let rows: Vec<Probe> = (0..n)
            .map(|i| Probe {
                obs: obs[i],
                env: env[i],
                prev_option: prev[i],
                returning: returning[i] as u32,
                ..Probe::default()
            })
            .collect();
        let bytes = std::mem::size_of_val(rows.as_slice()) as u64;
        let dev = &g.device;
        let buf = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("airis.learned.probe"),
            contents: bytemuck::cast_slice(&rows),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        });
        let read = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("airis.learned.probe.read"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind1 = buffers::bind_buffers(
            dev,
            &self.bgl1,
            "airis.learned",
            &[&self.cfg_buf, &self.wts, &buf],
        );
        let mut enc = dev.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("airis.learned.probe"),
                timestamp_writes: None,
            });
            pass.set_pipeline(self.pipeline(g, &self.probe_pipe, "learned_probe_kernel"));
            pass.set_bind_group(0, &self.bind, &[]);
            pass.set_bind_group(1, &bind1, &[]);
            pass.dispatch_workgroups(groups as u32, 1, 1);
        }
        enc.copy_buffer_to_buffer(&buf, 0, &read, 0, bytes);
        g.queue.submit([enc.finish()]);
        let b = g.read_mapped(&read, bytes)?;
        Ok(bytemuck::pod_collect_to_vec(&b))
    }
}

/// The config and weight buffers of `nets` and their bind group.
fn upload(
    dev: &wgpu::Device,
    bgl1: &wgpu::BindGroupLayout,
    nets: &LearnedNets,
    probe: &wgpu::Buffer,
) -> (wgpu::Buffer, wgpu::Buffer, wgpu::BindGroup) {
    let cfg_buf = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("airis.learned.cfg"),
        contents: bytemuck::bytes_of(&nets.cfg),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let wts = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("airis.learned.wts"),
        contents: bytemuck::cast_slice(&nets.words),
        usage: wgpu::BufferUsages::STORAGE,
    });
    let bind1 = buffers::bind_buffers(dev, bgl1, "airis.learned", &[&cfg_buf, &wts, probe]);
    (cfg_buf, wts, bind1)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The learned shader validates at every width, and `LearnedCfg` has the WGSL struct's size.
    #[test]
    fn learned_shader_validates_at_every_width() {
        for h in [64, 128, 256] {
            let nets = LearnedNets {
                algo: Algo::Maddpoc,
                hidden: h,
                cfg: LearnedCfg::default(),
                words: Vec::new(),
            };
            let m = super::super::tests::module(&nets.source());
            assert_eq!(
                super::super::tests::struct_span(&m, "LearnedCfg") as usize,
                std::mem::size_of::<LearnedCfg>()
            );
            for e in ["learned_kernel", "learned_probe_kernel"] {
                assert!(m.entry_points.iter().any(|p| p.name == e), "{e}");
            }
        }
    }

    #[test]
    fn a_checkpoint_packs_every_acting_network() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/pure");
        let (nets, cfg) = LearnedNets::from_checkpoint(&root.join("maddpoc-gn-s0/best")).unwrap();
        let h = cfg.train.hidden as usize;
        // Per net: W1, b1, W2, b2, W3, b3 (padded to 4).
        let size = |o: usize| 12 * h + h + h * h + h + o * h + o.next_multiple_of(4);
        assert_eq!(nets.words.len(), 3 * size(3) + size(2));
        let c = nets.cfg;
        assert_eq!((c.off_q, c.off_beta), (0, size(3) as u32 / 4));
        assert_eq!(
            (c.off_m, c.off_a),
            (2 * size(3) as u32 / 4, 3 * size(3) as u32 / 4)
        );
        assert_eq!((c.options, c.joint, c.mask_on), (1, 0, 1));
        assert_eq!((c.features, c.head), (2, 2), "gn_offset, gn_frame");
        // A width the checkpoint was not trained at names the tensor and the key.
        let mut wrong = cfg.clone();
        wrong.train.hidden = 64;
        let dir = root.join("maddpoc-gn-s0/best");
        let e = LearnedNets::load(&dir, Algo::Maddpoc, &wrong).unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("0.0.weight") && msg.contains("train.hidden = 64"),
            "{msg}"
        );
        // Another algorithm's checkpoint lacks the files this one acts with.
        let e = LearnedNets::load(&dir, Algo::Ddpoc, &cfg).unwrap_err();
        assert!(format!("{e:#}").contains("actor.safetensors"), "{e:#}");
    }
}
