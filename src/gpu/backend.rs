//! [`GpuBackend`] itself: the device, pipelines and buffers of one batch, the host ↔ device
//! transfers, and the one-slot `StepBackend` contract (upload, one dispatch, read back).

use super::adapter::{
    open_device, pick_adapter, timestamp_buffers, AdapterChoice, TimestampBuffers,
};
use super::buffers::{Buffers, Kernel};
use super::fused::FUSED_INNER;
use super::records::{Control, LayoutRow, StepOut, TermRecord};
use super::{pack, shader_source, WG_SIZE};
use crate::env::episode::max_episode_slots;
use crate::env::slot::observe;
use crate::env::{
    BatchSpec, BatchState, EnvParams, EnvState, SlotTrace, StepBackend, StepInput, StepOutput,
    OBS_DIM,
};
use crate::scenario::Layout;
use anyhow::{anyhow, ensure, Context, Result};
use std::mem::size_of;

pub struct GpuBackend {
    pub(super) spec: BatchSpec,
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    pub(super) info: wgpu::AdapterInfo,
    pub(super) step_pipe: wgpu::ComputePipeline,
    pub(super) fused_heuristic: wgpu::ComputePipeline,
    pub(super) fused_random: wgpu::ComputePipeline,
    pub(super) bind_step: wgpu::BindGroup,
    pub(super) bind_fused: wgpu::BindGroup,
    /// The fused kernel's bind group with the control uniform of a `step_many`'s last dispatch.
    pub(super) bind_fused_tail: wgpu::BindGroup,
    pub(super) buf: Buffers,
    pub(super) groups: (u32, u32),
    pub(super) timestamps: Option<TimestampBuffers>,
    pub(super) trace_cap: u32,
    pub(super) fused_inner: u32,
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
                (p.layout_id as usize) < spec.layouts.len(),
                "env layout {} out of range",
                p.layout_id
            );
        }
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue, ts) = open_device(adapter, "airis")?;
        let trace_cap = (max_episode_slots(&spec) + 1).min(u32::MAX as u64) as u32;
        let buf = Buffers::new(&device, &spec, trace_cap as usize, &limits)?;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("airis.wgsl"),
            source: wgpu::ShaderSource::Wgsl(shader_source().into()),
        });
        let pipe = |kernel: Kernel, entry: &str, constants: &[(&str, f64)]| {
            let bgl = kernel.bind_group_layout(&device);
            let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(entry),
                bind_group_layouts: &[Some(&bgl)],
                immediate_size: 0,
            });
            let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                cache: None,
            });
            (pipeline, bgl)
        };
        let (step_pipe, step_bgl) = pipe(Kernel::Step, "step_kernel", &[]);
        let (fused_heuristic, fused_bgl) = pipe(Kernel::Fused, "fused_kernel", &[("POLICY", 0.0)]);
        let (fused_random, _) = pipe(Kernel::Fused, "fused_kernel", &[("POLICY", 1.0)]);
        let bind_step = buf.bind_group(&device, Kernel::Step, &step_bgl, &buf.control);
        let bind_fused = buf.bind_group(&device, Kernel::Fused, &fused_bgl, &buf.control);
        let bind_fused_tail = buf.bind_group(&device, Kernel::Fused, &fused_bgl, &buf.control_tail);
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
            bind_step,
            bind_fused,
            bind_fused_tail,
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

    pub(super) fn control(&self, trace: bool, policy: u32, inner: u32) -> Control {
        Control {
            n_envs: self.num_envs() as u32,
            row: self.groups.0 * WG_SIZE,
            trace: trace as u32,
            policy,
            trace_cap: self.trace_cap,
            inner,
            _pad0: 0,
            _pad1: 0,
        }
    }

    pub(super) fn write_control(&self, buffer: &wgpu::Buffer, c: Control) {
        self.queue.write_buffer(buffer, 0, bytemuck::bytes_of(&c));
    }

    /// Blocks until `buffer[..size]` is mapped and returns a copy of its bytes.
    pub(super) fn read_mapped(&self, buffer: &wgpu::Buffer, size: u64) -> Result<Vec<u8>> {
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
    pub(super) fn download(&self, src: &wgpu::Buffer, offset: u64, size: u64) -> Result<Vec<u8>> {
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(src, offset, &self.buf.readback, 0, size);
        self.queue.submit([enc.finish()]);
        self.read_mapped(&self.buf.readback, size)
    }

    /// Writes `st` into the device's state buffer (policy streams from `Pcg32::for_env`) and
    /// clears the fused accumulators.
    fn upload_state(&self, st: &BatchState) {
        let w = pack::state_words(&self.spec, st);
        self.queue
            .write_buffer(&self.buf.state, 0, bytemuck::cast_slice(&w));
        for b in [&self.buf.acc, &self.buf.finished] {
            self.queue.write_buffer(b, 0, &vec![0u8; b.size() as usize]);
        }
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

    fn set_scenario(&mut self, i: usize, params: EnvParams, layout: &Layout) -> Result<()> {
        self.spec.check_own_row(i, &params)?;
        let id = params.layout_id as usize;
        self.spec.layouts.set_row(params.layout_id, layout);
        self.spec.params[i] = params;
        let row = super::buffers::layout_row(&self.spec, id);
        let q = &self.queue;
        q.write_buffer(
            &self.buf.params,
            (i * size_of::<EnvParams>()) as u64,
            bytemuck::bytes_of(&params),
        );
        q.write_buffer(
            &self.buf.layouts,
            (id * size_of::<LayoutRow>()) as u64,
            bytemuck::bytes_of(&row),
        );
        Ok(())
    }

    fn reset_env(&mut self, i: usize) -> Result<[f32; OBS_DIM]> {
        // Word f of env i is at f·n + i (SoA); the policy stream words after them are kept.
        let n = self.num_envs();
        let sp = &self.spec;
        let s = EnvState::initial(&sp.scenario, &sp.params[i]);
        for (f, w) in s.words().iter().enumerate() {
            self.queue.write_buffer(
                &self.buf.state,
                ((f * n + i) * 4) as u64,
                bytemuck::bytes_of(w),
            );
        }
        Ok(observe(&sp.scenario, &sp.layouts, &sp.params[i], &s))
    }

    fn observe(&mut self) -> Result<Vec<[f32; OBS_DIM]>> {
        let st = self.state()?;
        let sp = &self.spec;
        Ok((0..self.num_envs())
            .map(|i| observe(&sp.scenario, &sp.layouts, &sp.params[i], &st.load(i)))
            .collect())
    }

    fn step(&mut self, input: &StepInput, out: &mut StepOutput) -> Result<()> {
        let n = self.num_envs();
        crate::env::check_step_sizes(n, input, out)?;
        let trace = out.trace.is_some();
        let records = pack::step_inputs(input, n);
        self.queue
            .write_buffer(&self.buf.input, 0, bytemuck::cast_slice(&records));
        self.write_control(&self.buf.control, self.control(trace, 0, 1));
        let (o_sz, t_sz, r_sz) = (
            (n * size_of::<StepOut>()) as u64,
            (n * size_of::<TermRecord>()) as u64,
            (n * size_of::<SlotTrace>()) as u64,
        );
        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("airis.step"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.step_pipe);
            pass.set_bind_group(0, &self.bind_step, &[]);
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
        let (o_sz, t_sz) = (o_sz as usize, t_sz as usize);
        pack::unpack_step(
            bytemuck::cast_slice(&bytes[..o_sz]),
            bytemuck::cast_slice(&bytes[o_sz..o_sz + t_sz]),
            bytemuck::cast_slice(&bytes[o_sz + t_sz..]),
            out,
        );
        Ok(())
    }

    fn state(&mut self) -> Result<BatchState> {
        let n = self.num_envs();
        let b = self
            .download(&self.buf.state, 0, pack::env_state_bytes(n))
            .context("downloading the GPU state")?;
        Ok(pack::state_from_words(bytemuck::cast_slice(&b), n))
    }

    fn name(&self) -> String {
        format!("gpu: {} ({:?})", self.info.name, self.info.device_type)
    }
}
