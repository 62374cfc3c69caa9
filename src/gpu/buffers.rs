//! Device buffers of the wgpu backend and their bind group (bindings as in
//! `shaders/common.wgsl`).

use crate::env::BatchSpec;
use crate::scenario::MAX_GNS;
use anyhow::{bail, Result};
use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

/// Words per layout row: K, the tour, the heuristic's exit points (`LAY_ROW` in common.wgsl).
pub const LAY_ROW: usize = 1 + 4 * MAX_GNS;

/// Words of SoA state per env: the 14 `BatchState` fields, then the policy's PCG32 state and
/// increment.
pub const STATE_FIELDS: usize = 16;
/// Step inputs per env: option bits and 5 actions.
pub const INPUT_WORDS: usize = 6;
/// Step outputs per env: obs\[12\], reward, reward_option, rate, done, valid, option, then the
/// next decision's previous option and returning flag.
pub const OUT_WORDS: usize = 20;
/// Terminal record per env: terminal obs\[12\], `EpisodeMetrics` (12 words).
pub const TERM_WORDS: usize = 24;
/// `SlotTrace` per env.
pub const TRACE_WORDS: usize = 11;
/// One row of env 0's fused trajectory.
pub const ROW_WORDS: usize = 20;
/// Fused accumulators per env: first-episode metrics (12), finished count, throughput sum.
pub const ACC_WORDS: usize = 14;

/// The per-dispatch control uniform (`Control` in common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Control {
    pub n_envs: u32,
    pub row: u32,
    pub trace: u32,
    pub policy: u32,
    pub trace_cap: u32,
    pub inner: u32,
    pub _pad: [u32; 2],
}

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
    /// Host-mappable copy target for every download.
    pub readback: wgpu::Buffer,
}

/// Size of the readback buffer for n environments (one step's outputs, or the whole state).
pub fn readback_bytes(n: usize) -> u64 {
    (n * (OUT_WORDS + TERM_WORDS + TRACE_WORDS).max(STATE_FIELDS) * 4) as u64
}

/// Size of the largest storage binding for n environments (the terminal records).
pub fn largest_binding_bytes(n: usize) -> u64 {
    (n * TERM_WORDS.max(STATE_FIELDS).max(ACC_WORDS).max(OUT_WORDS) * 4) as u64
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
        if trace_rows * ROW_WORDS * 4 > limits.max_storage_buffer_binding_size as usize {
            bail!("trajectory buffer of {trace_rows} rows exceeds the adapter's limits");
        }
        let none = wgpu::BufferUsages::empty();
        let w = |words: usize| (words * 4) as u64;
        let scenario = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("airis.scenario"),
            contents: bytemuck::bytes_of(&spec.scenario),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let uniform = |label| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: std::mem::size_of::<Control>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let control = uniform("airis.control");
        let control_tail = uniform("airis.control.tail");
        let params = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("airis.params"),
            contents: bytemuck::cast_slice(&spec.params),
            usage: wgpu::BufferUsages::STORAGE,
        });
        // Layout rows (LAY_ROW words in common.wgsl): K, then MAX_GNS tour points as (x, y) f32
        // bits, then the heuristic's MAX_GNS disc exit points, computed here so that both
        // backends use the same bits.
        let mut lay: Vec<u32> = Vec::with_capacity(spec.layouts.len() * LAY_ROW);
        let sc = &spec.scenario;
        for id in 0..spec.layouts.len() {
            lay.push(spec.layouts.k[id]);
            let row = &spec.layouts.tours[id * MAX_GNS..(id + 1) * MAX_GNS];
            for p in row {
                lay.extend_from_slice(&[p[0].to_bits(), p[1].to_bits()]);
            }
            let k = spec.layouts.k[id] as usize;
            for j in 0..MAX_GNS {
                let e = if j < k {
                    crate::policy::heuristic::exit_point(sc, row[j], row[(j + 1) % k])
                } else {
                    [0.0; 2]
                };
                lay.extend_from_slice(&[e[0].to_bits(), e[1].to_bits()]);
            }
        }
        debug_assert_eq!(lay.len(), spec.layouts.len() * LAY_ROW);
        let layouts = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("airis.layouts"),
            contents: bytemuck::cast_slice(&lay),
            usage: wgpu::BufferUsages::STORAGE,
        });
        Ok(Buffers {
            scenario,
            control,
            control_tail,
            state: storage(device, "airis.state", w(n * STATE_FIELDS), none),
            params,
            layouts,
            input: storage(device, "airis.input", w(n * INPUT_WORDS), none),
            out: storage(device, "airis.out", w(n * OUT_WORDS), none),
            term: storage(device, "airis.term", w(n * TERM_WORDS), none),
            trace: storage(
                device,
                "airis.trace",
                w((n * TRACE_WORDS).max(trace_rows * ROW_WORDS)),
                none,
            ),
            acc: storage(device, "airis.acc", w(n * ACC_WORDS), none),
            readback: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("airis.readback"),
                size: readback_bytes(n).max(w(trace_rows * ROW_WORDS)).max(16),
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
        ]
        .iter()
        .map(|b| b.size())
        .sum()
    }

    /// The bind group with `control` as the control uniform.
    pub fn bind_group(
        &self,
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        control: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        let bufs = [
            &self.scenario,
            control,
            &self.state,
            &self.params,
            &self.layouts,
            &self.input,
            &self.out,
            &self.term,
            &self.trace,
            &self.acc,
        ];
        bind_buffers(device, layout, "airis", &bufs)
    }
}

/// A bind group of whole buffers at bindings 0, 1, …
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

pub fn bind_group_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    // (binding, kind): 0/1 uniform, then storage with read-only flags as in common.wgsl.
    let kinds = [
        None,
        None,
        Some(false),
        Some(true),
        Some(true),
        Some(true),
        Some(false),
        Some(false),
        Some(false),
        Some(false),
    ];
    let entries: Vec<wgpu::BindGroupLayoutEntry> = kinds
        .iter()
        .enumerate()
        .map(|(i, k)| wgpu::BindGroupLayoutEntry {
            binding: i as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match k {
                    None => wgpu::BufferBindingType::Uniform,
                    Some(ro) => wgpu::BufferBindingType::Storage { read_only: *ro },
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect();
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("airis"),
        entries: &entries,
    })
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
