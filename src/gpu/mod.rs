//! The wgpu backend: the slot kernel of `src/env/slot.rs` as WGSL compute shaders
//! (`shaders/*.wgsl`), with the batch state resident on the GPU.
//!
//! * **Layout.** One invocation per environment (workgroups of 64 on a 2-D grid, so more than
//!   65535 · 64 environments fit). The state is struct-of-arrays in one storage buffer (field f of
//!   env i at word f·n + i, so neighbouring invocations touch neighbouring words); per-env
//!   parameters, the layout table, step inputs and outputs are further storage buffers
//!   ([`buffers`]). The explicit b-bit IRS gain sums its 8 × 16 phasors inside the env's own
//!   invocation, in the CPU's order: deterministic, no atomics, no cross-lane reduction (see
//!   docs/PERFORMANCE.md for the measurement and why this is the layout for N ≳ 3e5).
//! * **[`StepBackend::step`]** uploads options/actions, runs one dispatch and reads back the
//!   outputs (observations, rewards, done, valid, rate, option, terminal observations and episode
//!   metrics, and on request the per-env [`SlotTrace`]). Auto-reset happens on the GPU.
//! * **[`GpuBackend::step_many`]** runs k slots with the built-in heuristic or random policy
//!   evaluated on the GPU (`shaders/policy.wgsl`): one submission of ⌈k / 16⌉ dispatches, each
//!   invocation running 16 slots of its env with the state in registers, no host round trip per
//!   slot; first-episode metrics, finished-episode counts and summed throughput are
//!   accumulated on the GPU and read back once ([`GpuBackend::read_accumulators`]). Env 0's
//!   first-episode trajectory can be recorded too ([`GpuBackend::read_trajectory`]).

pub mod bench;
pub mod buffers;
pub mod irs_layouts;

use crate::env::slot::observe;
use crate::env::{
    BatchSpec, BatchState, EpisodeMetrics, SlotTrace, StepBackend, StepInput, StepOutput, ACT_DIM,
    OBS_DIM,
};
use crate::policy::PolicyKind;
use crate::rng::Pcg32;
use crate::rollout::TrajectoryRow;
use anyhow::{anyhow, bail, ensure, Context, Result};
use buffers::{Buffers, Control, OUT_WORDS, ROW_WORDS, STATE_FIELDS, TERM_WORDS, TRACE_WORDS};
use std::time::Instant;

/// The WGSL program: the shader files concatenated (WGSL has no `#include`).
pub const SHADER_SOURCE: &str = concat!(
    include_str!("../../shaders/common.wgsl"),
    include_str!("../../shaders/fastmath.wgsl"),
    include_str!("../../shaders/physics.wgsl"),
    include_str!("../../shaders/rng.wgsl"),
    include_str!("../../shaders/slot.wgsl"),
    include_str!("../../shaders/policy.wgsl"),
    include_str!("../../shaders/kernels.wgsl"),
);

/// Slots one invocation of the fused kernel runs with the env's state in registers; a
/// `step_many(k)` is ⌊k / FUSED_INNER⌋ such dispatches plus one for the rest, in one submission.
pub const FUSED_INNER: u32 = 16;

/// Slots per fused submission in [`GpuBackend::run_first_episodes`].
pub const ROLLOUT_CHUNK: u32 = 64;

/// Invocations per workgroup (`@workgroup_size` in kernels.wgsl).
pub const WG_SIZE: u32 = 64;

/// Which adapters [`pick_adapter`] may return.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    /// Any adapter, a software rasteriser such as lavapipe included (a real GPU is preferred).
    Any,
    /// Only a real GPU (not `DeviceType::Cpu`).
    RealGpu,
}

/// Finds an adapter (backends from `WGPU_BACKEND`, else Vulkan, Metal and DX12). Real GPUs come
/// first. GL is left out unless asked for: its EGL probe prints "XDG_RUNTIME_DIR is invalid" on
/// headless machines, and the compute kernels need the primary backends anyway.
pub fn pick_adapter(choice: AdapterChoice) -> Option<wgpu::Adapter> {
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    desc.backends = backends;
    let instance = wgpu::Instance::new(desc);
    let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
    // Discrete, integrated, virtual, other, then CPU; stable, so enumeration order breaks ties.
    adapters.sort_by_key(|a| match a.get_info().device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    });
    adapters
        .into_iter()
        .find(|a| choice == AdapterChoice::Any || a.get_info().device_type != wgpu::DeviceType::Cpu)
}

/// GPU and wall time of one [`GpuBackend::step_many`].
#[derive(Clone, Copy, Debug)]
pub struct FusedTiming {
    /// Submit to completion, host clock [s].
    pub wall_s: f64,
    /// First to last dispatch by timestamp queries [s], where the adapter supports them.
    pub gpu_s: Option<f64>,
}

/// What the fused rollout accumulated per environment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvAccumulator {
    /// Metrics of the first finished episode (meaningful when `finished > 0`).
    pub first: EpisodeMetrics,
    /// Episodes finished since the last reset.
    pub finished: u32,
    /// Throughput summed over those episodes [bit/Hz].
    pub throughput_sum: f32,
}

/// A two-entry timestamp query set with its resolve and host-readable buffers (16 bytes each).
pub(crate) type TimestampBuffers = (wgpu::QuerySet, wgpu::Buffer, wgpu::Buffer);

pub(crate) fn timestamp_buffers(device: &wgpu::Device, label: &str) -> TimestampBuffers {
    let qs = device.create_query_set(&wgpu::QuerySetDescriptor {
        label: Some(label),
        ty: wgpu::QueryType::Timestamp,
        count: 2,
    });
    let buffer = |suffix: &str, usage| {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(&format!("{label}.{suffix}")),
            size: 16,
            usage,
            mapped_at_creation: false,
        })
    };
    let resolve = buffer(
        "resolve",
        wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
    );
    let read = buffer(
        "read",
        wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
    );
    (qs, resolve, read)
}

pub struct GpuBackend {
    spec: BatchSpec,
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    step_pipe: wgpu::ComputePipeline,
    fused_heuristic: wgpu::ComputePipeline,
    fused_random: wgpu::ComputePipeline,
    bind: wgpu::BindGroup,
    bind_tail: wgpu::BindGroup,
    buf: Buffers,
    groups: (u32, u32),
    timestamps: Option<TimestampBuffers>,
    trace_cap: u32,
    fused_inner: u32,
}

impl GpuBackend {
    /// A backend on the best adapter `choice` allows.
    pub fn new(spec: BatchSpec, choice: AdapterChoice) -> Result<GpuBackend> {
        let adapter = pick_adapter(choice).ok_or_else(|| {
            anyhow!(
                "no {}wgpu adapter found (for lavapipe: apt-get install mesa-vulkan-drivers)",
                match choice {
                    AdapterChoice::Any => "",
                    AdapterChoice::RealGpu => "non-CPU ",
                }
            )
        })?;
        GpuBackend::with_adapter(spec, &adapter)
    }

    pub fn with_adapter(spec: BatchSpec, adapter: &wgpu::Adapter) -> Result<GpuBackend> {
        GpuBackend::with_adapter_grid(spec, adapter, u32::MAX)
    }

    /// Like [`GpuBackend::new`] with at most `max_groups_x` workgroups along x of the dispatch
    /// grid (tests use a small value to exercise the 2-D grid without millions of envs).
    pub fn with_grid_limit(
        spec: BatchSpec,
        choice: AdapterChoice,
        max_groups_x: u32,
    ) -> Result<GpuBackend> {
        let adapter = pick_adapter(choice).ok_or_else(|| anyhow!("no wgpu adapter found"))?;
        GpuBackend::with_adapter_grid(spec, &adapter, max_groups_x)
    }

    fn with_adapter_grid(
        spec: BatchSpec,
        adapter: &wgpu::Adapter,
        max_groups_x: u32,
    ) -> Result<GpuBackend> {
        let n = spec.num_envs();
        ensure!(n > 0, "a GPU batch needs at least one environment");
        ensure!(!spec.layouts.is_empty(), "the batch has no GN layout");
        for p in &spec.params {
            ensure!(
                (p.layout as usize) < spec.layouts.len(),
                "env layout {} out of range",
                p.layout
            );
        }
        let info = adapter.get_info();
        let ts = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("airis"),
            required_features: if ts {
                wgpu::Features::TIMESTAMP_QUERY
            } else {
                wgpu::Features::empty()
            },
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .context("requesting the wgpu device")?;
        let trace_cap = (crate::rollout::max_episode_slots(&spec) + 1).min(u32::MAX as u64) as u32;
        let buf = Buffers::new(&device, &spec, trace_cap as usize, &limits)?;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("airis.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER_SOURCE.into()),
        });
        let bgl = buffers::bind_group_layout(&device);
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("airis"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let pipe = |entry: &str, constants: &[(&str, f64)]| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                cache: None,
            })
        };
        let step_pipe = pipe("step_kernel", &[]);
        let fused_heuristic = pipe("fused_kernel", &[("POLICY", 0.0)]);
        let fused_random = pipe("fused_kernel", &[("POLICY", 1.0)]);
        let bind = buf.bind_group(&device, &bgl, &buf.control);
        let bind_tail = buf.bind_group(&device, &bgl, &buf.control_tail);
        let groups_total = (n as u64).div_ceil(WG_SIZE as u64);
        let max_dim = limits.max_compute_workgroups_per_dimension as u64;
        let gx = groups_total.min(max_dim).min(max_groups_x.max(1) as u64);
        let gy = groups_total.div_ceil(gx);
        ensure!(gy <= max_dim, "{n} environments exceed the dispatch grid");
        let timestamps = ts.then(|| timestamp_buffers(&device, "airis.ts"));
        let mut be = GpuBackend {
            spec,
            device,
            queue,
            info,
            step_pipe,
            fused_heuristic,
            fused_random,
            bind,
            bind_tail,
            buf,
            groups: (gx as u32, gy as u32),
            timestamps,
            trace_cap,
            fused_inner: FUSED_INNER,
        };
        be.reset();
        Ok(be)
    }

    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// Slots per invocation of the fused kernel (default [`FUSED_INNER`]; 1 = one dispatch per
    /// slot, the state going through memory every slot). Results do not depend on it.
    pub fn set_fused_inner(&mut self, inner: u32) {
        self.fused_inner = inner.max(1);
    }

    /// Workgroups (x, y) of one dispatch.
    pub fn grid(&self) -> (u32, u32) {
        self.groups
    }

    /// Whether `step_many` reports GPU time from timestamp queries.
    pub fn has_timestamps(&self) -> bool {
        self.timestamps.is_some()
    }

    /// Bytes of device memory this backend allocated, per environment (every buffer, the
    /// host-mappable readback buffers included, divided by N).
    pub fn device_bytes_per_env(&self) -> f64 {
        self.buf.total_bytes() as f64 / self.num_envs() as f64
    }

    /// Bytes of GPU-resident (non-staging) buffers per environment.
    pub fn resident_bytes_per_env(&self) -> f64 {
        self.buf.resident_bytes() as f64 / self.num_envs() as f64
    }

    fn control(&self, trace: bool, policy: u32, inner: u32) -> Control {
        Control {
            n_envs: self.num_envs() as u32,
            row: self.groups.0 * WG_SIZE,
            trace: trace as u32,
            policy,
            trace_cap: self.trace_cap,
            inner,
            _pad: [0; 2],
        }
    }

    fn write_control(&self, buffer: &wgpu::Buffer, c: Control) {
        self.queue.write_buffer(buffer, 0, bytemuck::bytes_of(&c));
    }

    /// Blocks until `buffer[..size]` is mapped and returns a copy of its bytes.
    fn read_mapped(&self, buffer: &wgpu::Buffer, size: u64) -> Result<Vec<u8>> {
        let slice = buffer.slice(..size);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| anyhow!("device poll: {e}"))?;
        rx.recv()
            .context("map callback dropped")?
            .map_err(|e| anyhow!("mapping a readback buffer: {e}"))?;
        let bytes = slice
            .get_mapped_range()
            .map_err(|e| anyhow!("mapped range: {e:?}"))?
            .to_vec();
        buffer.unmap();
        Ok(bytes)
    }

    /// Copies `src[offset..offset+size]` to the readback buffer and returns the bytes.
    fn download(&self, src: &wgpu::Buffer, offset: u64, size: u64) -> Result<Vec<u8>> {
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(src, offset, &self.buf.readback, 0, size);
        self.queue.submit([enc.finish()]);
        self.read_mapped(&self.buf.readback, size)
    }

    /// Runs `k` slots of every environment with `policy` evaluated on the GPU: one submission of
    /// ⌈k / inner⌉ dispatches, each running up to `inner` slots per invocation
    /// ([`GpuBackend::set_fused_inner`]). With `trace_env0`, env 0's slots of its first episode are recorded.
    pub fn step_many(
        &mut self,
        k: u32,
        policy: PolicyKind,
        trace_env0: bool,
    ) -> Result<FusedTiming> {
        let code = policy
            .device_code()
            .with_context(|| format!("the {} policy runs on the host only", policy.name()))?;
        let inner = self.fused_inner;
        let (full, tail) = (k / inner, k % inner);
        let c = self.control(trace_env0, code, inner);
        self.write_control(&self.buf.control, c);
        self.write_control(&self.buf.control_tail, Control { inner: tail, ..c });
        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let tw = self
                .timestamps
                .as_ref()
                .map(|(qs, _, _)| wgpu::ComputePassTimestampWrites {
                    query_set: qs,
                    beginning_of_pass_write_index: Some(0),
                    end_of_pass_write_index: Some(1),
                });
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("airis.fused"),
                timestamp_writes: tw,
            });
            pass.set_pipeline(if code == 0 {
                &self.fused_heuristic
            } else {
                &self.fused_random
            });
            pass.set_bind_group(0, &self.bind, &[]);
            for _ in 0..full {
                pass.dispatch_workgroups(self.groups.0, self.groups.1, 1);
            }
            if tail > 0 {
                pass.set_bind_group(0, &self.bind_tail, &[]);
                pass.dispatch_workgroups(self.groups.0, self.groups.1, 1);
            }
        }
        if let Some((qs, resolve, read)) = &self.timestamps {
            enc.resolve_query_set(qs, 0..2, resolve, 0);
            enc.copy_buffer_to_buffer(resolve, 0, read, 0, 16);
        }
        let t0 = Instant::now();
        self.queue.submit([enc.finish()]);
        let gpu_s = match &self.timestamps {
            Some((_, _, read)) => {
                let b = self.read_mapped(read, 16)?;
                let t: &[u64] = bytemuck::cast_slice(&b);
                let period = self.queue.get_timestamp_period() as f64;
                Some(t[1].wrapping_sub(t[0]) as f64 * period * 1e-9)
            }
            None => {
                self.device
                    .poll(wgpu::PollType::wait_indefinitely())
                    .map_err(|e| anyhow!("device poll: {e}"))?;
                None
            }
        };
        Ok(FusedTiming {
            wall_s: t0.elapsed().as_secs_f64(),
            gpu_s,
        })
    }

    /// Finished-episode counts per environment (a 4 B/env download).
    pub fn read_finished(&self) -> Result<Vec<u32>> {
        let n = self.num_envs() as u64;
        let b = self.download(&self.buf.acc, n * 48, n * 4)?;
        Ok(bytemuck::cast_slice(&b).to_vec())
    }

    /// The fused rollout's accumulators since the last reset (one download; `step` does not
    /// update them).
    pub fn read_accumulators(&self) -> Result<Vec<EnvAccumulator>> {
        let n = self.num_envs();
        let b = self.download(&self.buf.acc, 0, self.buf.acc.size())?;
        let w: &[u32] = bytemuck::cast_slice(&b);
        let met: &[EpisodeMetrics] = bytemuck::cast_slice(&w[..n * 12]);
        Ok((0..n)
            .map(|i| EnvAccumulator {
                first: met[i],
                finished: w[n * 12 + i],
                throughput_sum: f32::from_bits(w[n * 13 + i]),
            })
            .collect())
    }

    /// Env 0's first-episode trajectory recorded by `step_many(.., trace_env0 = true)` since the
    /// last reset (up to its end, or as far as it got).
    pub fn read_trajectory(&self) -> Result<Vec<TrajectoryRow>> {
        let word = |b: Vec<u8>| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let n = self.num_envs() as u64;
        let acc = self.download(&self.buf.acc, 0, 48)?;
        let m: EpisodeMetrics = bytemuck::pod_read_unaligned(&acc);
        let done = word(self.download(&self.buf.acc, n * 48, 4)?) > 0;
        // Unfinished: as many rows as env 0's slot index (field 6 of the SoA state).
        let rows = if done {
            m.n_tau
        } else {
            word(self.download(&self.buf.state, 6 * n * 4, 4)?)
        };
        let rows = rows.min(self.trace_cap) as u64;
        if rows == 0 {
            return Ok(Vec::new());
        }
        let b = self.download(&self.buf.trace, 0, rows * ROW_WORDS as u64 * 4)?;
        let f: &[f32] = bytemuck::cast_slice(&b);
        Ok(f.chunks_exact(ROW_WORDS)
            .map(|r| TrajectoryRow {
                slot: r[0].to_bits(),
                option: r[1].to_bits(),
                trace: SlotTrace {
                    applied: [r[2], r[3], r[4], r[5], r[6]],
                    end: [r[7], r[8], r[9], r[10], r[11], r[12]],
                },
                gn: [r[13], r[14]],
                rate: r[15],
                valid: r[16].to_bits() != 0,
                reward: r[17],
                reward_option: r[18],
            })
            .collect())
    }

    /// Runs every environment to the end of its first episode with `policy` on the GPU (fused
    /// submissions of [`ROLLOUT_CHUNK`] slots; between them only the 4 B/env finished counts
    /// come back), then reads the first-episode metrics once. With `trace_env0`, env 0's
    /// trajectory is recorded on the GPU during the same fused loop.
    pub fn run_first_episodes(
        &mut self,
        policy: PolicyKind,
        trace_env0: bool,
    ) -> Result<crate::rollout::RolloutResult> {
        self.reset();
        let limit = crate::rollout::max_episode_slots(&self.spec);
        let mut slots = 0u64;
        loop {
            self.step_many(ROLLOUT_CHUNK, policy, trace_env0)?;
            slots += ROLLOUT_CHUNK as u64;
            let left = self.read_finished()?.iter().filter(|c| **c == 0).count();
            if left == 0 {
                break;
            }
            if slots > limit {
                bail!("{left} environments did not finish within {limit} slots");
            }
        }
        let trajectory = if trace_env0 {
            self.read_trajectory()?
        } else {
            Vec::new()
        };
        let episodes = self.read_accumulators()?.iter().map(|a| a.first).collect();
        Ok(crate::rollout::RolloutResult {
            trajectory,
            episodes,
        })
    }

    /// Writes `st` into the device's state buffer (policy streams from `Pcg32::for_env`) and
    /// clears the fused accumulators.
    fn upload_state(&self, st: &BatchState) {
        let n = self.num_envs();
        let mut w = vec![0u32; STATE_FIELDS * n];
        for i in 0..n {
            let s = st.load(i);
            let rng = Pcg32::for_env(self.spec.seed, i as u64);
            let fields = [
                s.xm.to_bits(),
                s.ym.to_bits(),
                s.xa.to_bits(),
                s.ya.to_bits(),
                s.em.to_bits(),
                s.ea.to_bits(),
                s.slot,
                s.prev_opt,
                s.flags,
                s.throughput.to_bits(),
                s.charges,
                s.cross,
                s.invalid,
                s.nonfinite,
                rng.state,
                rng.inc,
            ];
            for (f, v) in fields.iter().enumerate() {
                w[f * n + i] = *v;
            }
        }
        self.queue
            .write_buffer(&self.buf.state, 0, bytemuck::cast_slice(&w));
        let zeros = vec![0u8; self.buf.acc.size() as usize];
        self.queue.write_buffer(&self.buf.acc, 0, &zeros);
        self.queue.submit([]);
    }

    /// Raw bytes of the whole state buffer (policy random streams included), for
    /// determinism checks.
    pub fn state_bytes(&self) -> Result<Vec<u8>> {
        self.download(&self.buf.state, 0, self.buf.state.size())
    }
}

impl StepBackend for GpuBackend {
    fn spec(&self) -> &BatchSpec {
        &self.spec
    }

    fn reset(&mut self) {
        let st = BatchState::new(&self.spec);
        self.upload_state(&st);
    }

    fn restore(&mut self, state: &BatchState) -> Result<()> {
        crate::env::check_state_size(self.num_envs(), state)?;
        self.upload_state(state);
        Ok(())
    }

    fn observe(&mut self) -> Vec<[f32; OBS_DIM]> {
        let st = self.state();
        let sp = &self.spec;
        (0..self.num_envs())
            .map(|i| observe(&sp.scenario, &sp.layouts, &sp.params[i], &st.load(i)))
            .collect()
    }

    fn step(&mut self, input: &StepInput, out: &mut StepOutput) -> Result<()> {
        let n = self.num_envs();
        crate::env::check_step_sizes(n, input, out)?;
        let trace = out.trace.is_some();
        let mut w = vec![0f32; n * 6];
        for i in 0..n {
            w[i * 6] = f32::from_bits(input.options[i]);
            w[i * 6 + 1..i * 6 + 1 + ACT_DIM].copy_from_slice(&input.actions[i]);
        }
        self.queue
            .write_buffer(&self.buf.input, 0, bytemuck::cast_slice(&w));
        self.write_control(&self.buf.control, self.control(trace, 0, 1));
        let (o_sz, t_sz, r_sz) = (
            (n * OUT_WORDS * 4) as u64,
            (n * TERM_WORDS * 4) as u64,
            (n * TRACE_WORDS * 4) as u64,
        );
        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("airis.step"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.step_pipe);
            pass.set_bind_group(0, &self.bind, &[]);
            pass.dispatch_workgroups(self.groups.0, self.groups.1, 1);
        }
        let rb = &self.buf.readback;
        enc.copy_buffer_to_buffer(&self.buf.out, 0, rb, 0, o_sz);
        enc.copy_buffer_to_buffer(&self.buf.term, 0, rb, o_sz, t_sz);
        let total = if trace {
            enc.copy_buffer_to_buffer(&self.buf.trace, 0, rb, o_sz + t_sz, r_sz);
            o_sz + t_sz + r_sz
        } else {
            o_sz + t_sz
        };
        self.queue.submit([enc.finish()]);
        let bytes = self.read_mapped(rb, total)?;
        let f: &[f32] = bytemuck::cast_slice(&bytes);
        let (fo, rest) = f.split_at(n * OUT_WORDS);
        let (ft, fr) = rest.split_at(n * TERM_WORDS);
        for i in 0..n {
            let o = &fo[i * OUT_WORDS..(i + 1) * OUT_WORDS];
            out.obs[i].copy_from_slice(&o[..OBS_DIM]);
            out.reward[i] = o[12];
            out.reward_option[i] = o[13];
            out.rate[i] = o[14];
            let done = o[15].to_bits();
            out.done[i] = done;
            out.valid[i] = o[16].to_bits();
            out.option[i] = o[17].to_bits();
            if done != 0 {
                let t = &ft[i * TERM_WORDS..(i + 1) * TERM_WORDS];
                out.terminal_obs[i].copy_from_slice(&t[..OBS_DIM]);
                out.episode[i] = bytemuck::pod_read_unaligned(bytemuck::cast_slice(&t[12..24]));
            }
        }
        if let Some(tr) = out.trace.as_mut() {
            for (i, t) in tr.iter_mut().enumerate() {
                let r = &fr[i * TRACE_WORDS..(i + 1) * TRACE_WORDS];
                t.applied.copy_from_slice(&r[..5]);
                t.end.copy_from_slice(&r[5..11]);
            }
        }
        Ok(())
    }

    fn state(&mut self) -> BatchState {
        let n = self.num_envs();
        let b = match self.download(&self.buf.state, 0, (14 * n * 4) as u64) {
            Ok(b) => b,
            Err(e) => panic!("downloading the GPU state: {e:#}"),
        };
        let w: &[u32] = bytemuck::cast_slice(&b);
        let f = |k: usize| -> Vec<f32> {
            w[k * n..(k + 1) * n]
                .iter()
                .map(|x| f32::from_bits(*x))
                .collect()
        };
        let u = |k: usize| -> Vec<u32> { w[k * n..(k + 1) * n].to_vec() };
        BatchState {
            xm: f(0),
            ym: f(1),
            xa: f(2),
            ya: f(3),
            em: f(4),
            ea: f(5),
            slot: u(6),
            prev_opt: u(7),
            flags: u(8),
            throughput: f(9),
            charges: u(10),
            cross: u(11),
            invalid: u(12),
            nonfinite: u(13),
        }
    }

    fn name(&self) -> String {
        format!("gpu: {} ({:?})", self.info.name, self.info.device_type)
    }
}

/// Fails with a clear message when `n` environments cannot fit the adapter's limits.
pub fn check_fits(n: usize, limits: &wgpu::Limits) -> Result<()> {
    let binding = buffers::largest_binding_bytes(n);
    let max_binding = limits
        .max_storage_buffer_binding_size
        .min(limits.max_buffer_size);
    if binding > max_binding {
        bail!(
            "{n} environments need a {binding}-byte storage binding; the adapter allows {max_binding} (at most {} envs)",
            max_binding / (binding / n as u64).max(1)
        );
    }
    let readback = buffers::readback_bytes(n);
    if readback > limits.max_buffer_size {
        bail!(
            "{n} environments need a {readback}-byte readback buffer; the adapter allows {}",
            limits.max_buffer_size
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use wgpu::naga;

    fn module(src: &str) -> naga::Module {
        let m = naga::front::wgsl::parse_str(src)
            .unwrap_or_else(|e| panic!("{}", e.emit_to_string(src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&m)
        .unwrap_or_else(|e| panic!("{e:?}"));
        m
    }

    fn struct_span(m: &naga::Module, name: &str) -> u32 {
        m.types
            .iter()
            .find_map(|(_, t)| match (&t.name, &t.inner) {
                (Some(n), naga::TypeInner::Struct { span, .. }) if n == name => Some(*span),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no struct {name}"))
    }

    /// The shaders parse and validate without any adapter (naga, as wgpu does), and the WGSL
    /// structs have the byte sizes of the Rust structs uploaded into them.
    #[test]
    fn shaders_validate_and_match_the_rust_layouts() {
        let m = module(SHADER_SOURCE);
        assert_eq!(
            struct_span(&m, "Scenario") as usize,
            std::mem::size_of::<crate::scenario::Scenario>()
        );
        assert_eq!(
            struct_span(&m, "Control") as usize,
            std::mem::size_of::<Control>()
        );
        assert_eq!(
            struct_span(&m, "EnvParams") as usize,
            std::mem::size_of::<crate::env::EnvParams>()
        );
        for entry in ["step_kernel", "fused_kernel"] {
            assert!(m.entry_points.iter().any(|e| e.name == entry), "{entry}");
        }
        module(irs_layouts::SOURCE);
    }
}
