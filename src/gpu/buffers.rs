//! Device buffers of the wgpu backend, arrays of the [`super::records`], and the bind groups of
//! its two kernels (bindings as in `shaders/common.wgsl`).

use super::records::{Accumulator, Control, LayoutRow, StepIn, StepOut, TermRecord};
use crate::env::episode::TrajectoryRow;
use crate::env::{BatchSpec, SlotTrace, STATE_WORDS};
use anyhow::{bail, Result};
use bytemuck::Zeroable;
use std::mem::size_of;
use wgpu::util::DeviceExt;

/// 32-bit words of SoA state per env: the [`EnvState`](crate::env::EnvState) fields, then the policy's PCG32 state and
/// increment.
pub const STATE_FIELDS: usize = STATE_WORDS + 2;

/// Bytes per env of the state buffer.
const STATE_BYTES: usize = STATE_FIELDS * 4;

pub struct Buffers {
    pub scenario: wgpu::Buffer,
    pub control: wgpu::Buffer,
    /// A second control uniform for the last, shorter fused dispatch of a `step_many`.
    pub control_tail: wgpu::Buffer,
    pub state: wgpu::Buffer,
    pub params: wgpu::Buffer,
    pub layouts: wgpu::Buffer,
    pub input: wgpu::Buffer,
    pub out: wgpu::Buffer,
    pub term: wgpu::Buffer,
    pub trace: wgpu::Buffer,
    pub acc: wgpu::Buffer,
    /// Finished-episode count per env (fused kernel).
    pub finished: wgpu::Buffer,
    /// Host-mappable copy target for every download.
    pub readback: wgpu::Buffer,
}

/// Bytes per env of one step's readback: output, terminal and trace records.
pub const STEP_READBACK_BYTES: usize =
    size_of::<StepOut>() + size_of::<TermRecord>() + size_of::<SlotTrace>();

/// Size of the readback buffer for n environments (one step's outputs, or the whole state).
pub fn readback_bytes(n: usize) -> u64 {
    (n * STEP_READBACK_BYTES.max(STATE_BYTES)) as u64
}

/// Size of the largest storage binding for n environments (the terminal records).
pub fn largest_binding_bytes(n: usize) -> u64 {
    let per_env = [
        size_of::<TermRecord>(),
        STATE_BYTES,
        size_of::<Accumulator>(),
        size_of::<StepOut>(),
    ];
    (n * per_env.into_iter().max().unwrap_or(0)) as u64
}

fn storage(
    device: &wgpu::Device,
    label: &str,
    bytes: u64,
    extra: wgpu::BufferUsages,
) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST
            | extra,
        mapped_at_creation: false,
    })
}

impl Buffers {
    pub fn new(
        device: &wgpu::Device,
        spec: &BatchSpec,
        trace_rows: usize,
        limits: &wgpu::Limits,
    ) -> Result<Buffers> {
        let n = spec.num_envs();
        check_fits(n, limits)?;
        let row_bytes = size_of::<TrajectoryRow>();
        if trace_rows * row_bytes > limits.max_storage_buffer_binding_size as usize {
            bail!("trajectory buffer of {trace_rows} rows exceeds the adapter's limits");
        }
        let none = wgpu::BufferUsages::empty();
        let per_env = |bytes: usize| (n * bytes) as u64;
        let scenario = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("airis.scenario"),
            contents: bytemuck::bytes_of(&spec.scenario),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let uniform = |label| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size_of::<Control>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let control = uniform("airis.control");
        let control_tail = uniform("airis.control.tail");
        let params = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("airis.params"),
            contents: bytemuck::cast_slice(&spec.params),
            // COPY_DST: a scenario distribution rewrites an env's params at its reset.
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        });
        let layouts = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("airis.layouts"),
            contents: bytemuck::cast_slice(&layout_rows(spec)),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        });
        Ok(Buffers {
            scenario,
            control,
            control_tail,
            state: storage(device, "airis.state", per_env(STATE_BYTES), none),
            params,
            layouts,
            input: storage(device, "airis.input", per_env(size_of::<StepIn>()), none),
            out: storage(device, "airis.out", per_env(size_of::<StepOut>()), none),
            term: storage(device, "airis.term", per_env(size_of::<TermRecord>()), none),
            trace: storage(
                device,
                "airis.trace",
                per_env(size_of::<SlotTrace>()).max((trace_rows * row_bytes) as u64),
                none,
            ),
            acc: storage(device, "airis.acc", per_env(size_of::<Accumulator>()), none),
            finished: storage(device, "airis.finished", per_env(4), none),
            readback: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("airis.readback"),
                size: readback_bytes(n)
                    .max((trace_rows * row_bytes) as u64)
                    .max(16),
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
        })
    }

    /// Every buffer, readback included.
    pub fn total_bytes(&self) -> u64 {
        self.resident_bytes() + self.readback.size()
    }

    /// Every buffer the kernels bind (the GPU-resident part).
    pub fn resident_bytes(&self) -> u64 {
        [
            &self.scenario,
            &self.control,
            &self.control_tail,
            &self.state,
            &self.params,
            &self.layouts,
            &self.input,
            &self.out,
            &self.term,
            &self.trace,
            &self.acc,
            &self.finished,
        ]
        .iter()
        .map(|b| b.size())
        .sum()
    }

    /// The bind group of `kernel` with `control` as the control uniform.
    pub fn bind_group(
        &self,
        device: &wgpu::Device,
        kernel: Kernel,
        layout: &wgpu::BindGroupLayout,
        control: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = kernel
            .bindings()
            .into_iter()
            .map(|(binding, _)| wgpu::BindGroupEntry {
                binding,
                resource: match binding {
                    0 => &self.scenario,
                    1 => control,
                    2 => &self.state,
                    3 => &self.params,
                    4 => &self.layouts,
                    5 => &self.input,
                    6 => &self.out,
                    7 => &self.term,
                    8 | 9 => &self.trace,
                    10 => &self.acc,
                    11 => &self.finished,
                    _ => unreachable!("binding {binding} is not in common.wgsl"),
                }
                .as_entire_binding(),
            })
            .collect();
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(kernel.label()),
            layout,
            entries: &entries,
        })
    }
}

/// A bind group of whole buffers at bindings 0, 1, … (the learned policy's group 1).
pub fn bind_buffers(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    label: &str,
    bufs: &[&wgpu::Buffer],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry> = bufs
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupEntry {
            binding: i as u32,
            resource: b.as_entire_binding(),
        })
        .collect();
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(label),
        layout,
        entries: &entries,
    })
}

/// The layout table's rows, with the heuristic's disc exit points computed here so that both
/// backends use the same bits.
fn layout_rows(spec: &BatchSpec) -> Vec<LayoutRow> {
    (0..spec.layouts.len())
        .map(|id| layout_row(spec, id))
        .collect()
}

/// Row `id` of the layout table as the device holds it.
pub(super) fn layout_row(spec: &BatchSpec, id: usize) -> LayoutRow {
    let sc = &spec.scenario;
    let mut row = LayoutRow::zeroed();
    row.k = spec.layouts.k[id];
    row.tour = spec.layouts.tours[id];
    let k = row.k as usize;
    for j in 0..k {
        row.exit[j] = crate::policy::heuristic::exit_point(sc, row.tour[j], row.tour[(j + 1) % k]);
    }
    row
}

/// How a kernel sees a binding: a uniform, or storage read-only (`true`) or read-write.
type Access = Option<bool>;

/// The two entry points of kernels.wgsl. Each binds only the buffers it uses, which keeps both
/// within the 8 storage buffers per stage that every adapter allows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    Step,
    Fused,
}

impl Kernel {
    /// (binding, access) as declared in common.wgsl.
    fn bindings(self) -> Vec<(u32, Access)> {
        // Every kernel's: scenario, control, state, params, layouts.
        let shared = [
            (0, None),
            (1, None),
            (2, Some(false)),
            (3, Some(true)),
            (4, Some(true)),
        ];
        let own: &[(u32, Access)] = match self {
            Kernel::Step => &[
                (5, Some(true)),
                (6, Some(false)),
                (7, Some(false)),
                (8, Some(false)),
            ],
            Kernel::Fused => &[(9, Some(false)), (10, Some(false)), (11, Some(false))],
        };
        shared.iter().chain(own).copied().collect()
    }

    fn label(self) -> &'static str {
        match self {
            Kernel::Step => "airis.step",
            Kernel::Fused => "airis.fused",
        }
    }

    pub fn bind_group_layout(self, device: &wgpu::Device) -> wgpu::BindGroupLayout {
        let entries: Vec<wgpu::BindGroupLayoutEntry> = self
            .bindings()
            .into_iter()
            .map(|(binding, access)| wgpu::BindGroupLayoutEntry {
                binding,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match access {
                        None => wgpu::BufferBindingType::Uniform,
                        Some(read_only) => wgpu::BufferBindingType::Storage { read_only },
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(self.label()),
            entries: &entries,
        })
    }
}

/// Fails with a clear message when `n` environments cannot fit the adapter's limits.
pub fn check_fits(n: usize, limits: &wgpu::Limits) -> Result<()> {
    let binding = largest_binding_bytes(n);
    let max_binding = limits
        .max_storage_buffer_binding_size
        .min(limits.max_buffer_size);
    if binding > max_binding {
        bail!(
            "{n} environments need a {binding}-byte storage binding; the adapter allows {max_binding} (at most {} envs)",
            max_binding / (binding / n as u64).max(1)
        );
    }
    let readback = readback_bytes(n);
    if readback > limits.max_buffer_size {
        bail!(
            "{n} environments need a {readback}-byte readback buffer; the adapter allows {}",
            limits.max_buffer_size
        );
    }
    Ok(())
}
