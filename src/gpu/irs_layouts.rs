//! Measures the two candidate layouts of the explicit 8 × 16 IRS sum on the GPU
//! (`shaders/irs_layouts.wgsl`): **per env** (one invocation sums all 128 phasors, the layout the
//! slot kernel uses), **per column** (8 invocations per env, one column of 16 each, combined after
//! one barrier in the CPU's order) and **per element** (a workgroup of 128 invocations per env,
//! one phasor each, then a fixed-order tree reduction in workgroup memory). `benches/gpu.rs` prints the timings;
//! `tests/gpu_parity.rs` checks both against the CPU's `physics::irs_array_power`.

use super::adapter::{open_device, pick_adapter, timestamp_buffers, AdapterChoice};
use anyhow::{anyhow, Context, Result};
use bytemuck::{Pod, Zeroable};
use std::time::Instant;
use wgpu::util::DeviceExt;

pub(crate) const SOURCE: &str = concat!(
    include_str!("../../shaders/fastmath.wgsl"),
    include_str!("../../shaders/irs_layouts.wgsl"),
);

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct IrsCtl {
    n_envs: u32,
    row: u32,
    bits: u32,
    _pad: u32,
}

/// Outputs and timing of one layout.
#[derive(Clone, Debug)]
pub struct LayoutRun {
    pub name: &'static str,
    /// |Σ|² per env.
    pub gain: Vec<f32>,
    /// Seconds per dispatch over all envs (timestamp queries where available, else wall).
    pub seconds_per_dispatch: f64,
    pub timed_by_gpu: bool,
}

/// Runs both layouts on `geo` (per env: a = u_RG,x − u_RM,x, c = u_RG,z − u_RM,z), `reps`
/// dispatches each in one pass.
pub fn run(
    choice: AdapterChoice,
    geo: &[[f32; 2]],
    bits: u32,
    reps: u32,
) -> Result<Vec<LayoutRun>> {
    let adapter = pick_adapter(choice).ok_or_else(|| anyhow!("no wgpu adapter"))?;
    let limits = adapter.limits();
    let (device, queue, ts) = open_device(&adapter, "airis.irs")?;
    let n = geo.len();
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("irs_layouts.wgsl"),
        source: wgpu::ShaderSource::Wgsl(SOURCE.into()),
    });
    let geo_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("irs.geo"),
        contents: bytemuck::cast_slice(geo),
        usage: wgpu::BufferUsages::STORAGE,
    });
    let gain = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("irs.gain"),
        size: (n * 4).max(16) as u64,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let read = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("irs.read"),
        size: (n * 4).max(16) as u64,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let ctl = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("irs.ctl"),
        size: 16,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let tsb = ts.then(|| timestamp_buffers(&device, "irs.ts"));
    let max_dim = limits.max_compute_workgroups_per_dimension as u64;
    let mut runs = Vec::new();
    // (name, entry point, envs per workgroup)
    for (name, entry, wg_envs) in [
        ("per_env", "per_env", 64u64),
        ("per_column", "per_column", 8),
        ("per_element", "per_element", 1),
    ] {
        let pipe = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("irs"),
            layout: &pipe.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: ctl.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: geo_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: gain.as_entire_binding(),
                },
            ],
        });
        let groups = (n as u64).div_ceil(wg_envs);
        let gx = groups.min(max_dim);
        let gy = groups.div_ceil(gx);
        // per_env indexes invocations, the others workgroups.
        let row = if wg_envs == 64 { gx * wg_envs } else { gx };
        let c = IrsCtl {
            n_envs: n as u32,
            row: row as u32,
            bits,
            _pad: 0,
        };
        queue.write_buffer(&ctl, 0, bytemuck::bytes_of(&c));
        let mut enc = device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(name),
                timestamp_writes: tsb
                    .as_ref()
                    .map(|(q, _, _)| wgpu::ComputePassTimestampWrites {
                        query_set: q,
                        beginning_of_pass_write_index: Some(0),
                        end_of_pass_write_index: Some(1),
                    }),
            });
            pass.set_pipeline(&pipe);
            pass.set_bind_group(0, &bind, &[]);
            for _ in 0..reps.max(1) {
                pass.dispatch_workgroups(gx as u32, gy as u32, 1);
            }
        }
        if let Some((q, resolve, read)) = &tsb {
            enc.resolve_query_set(q, 0..2, resolve, 0);
            enc.copy_buffer_to_buffer(resolve, 0, read, 0, 16);
        }
        enc.copy_buffer_to_buffer(&gain, 0, &read, 0, (n * 4) as u64);
        let t0 = Instant::now();
        queue.submit([enc.finish()]);
        let out = map_read(&device, &read, (n * 4) as u64)?;
        let wall = t0.elapsed().as_secs_f64();
        let gpu_s = if let Some((_, _, ts_read)) = &tsb {
            let t = map_read(&device, ts_read, 16)?;
            let t: &[u64] = bytemuck::cast_slice(&t);
            Some(t[1].wrapping_sub(t[0]) as f64 * queue.get_timestamp_period() as f64 * 1e-9)
        } else {
            None
        };
        runs.push(LayoutRun {
            name,
            gain: bytemuck::cast_slice(&out).to_vec(),
            seconds_per_dispatch: gpu_s.unwrap_or(wall) / reps.max(1) as f64,
            timed_by_gpu: gpu_s.is_some(),
        });
    }
    Ok(runs)
}

fn map_read(device: &wgpu::Device, buf: &wgpu::Buffer, size: u64) -> Result<Vec<u8>> {
    let slice = buf.slice(..size);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| anyhow!("device poll: {e}"))?;
    rx.recv()
        .context("map callback dropped")?
        .map_err(|e| anyhow!("map: {e}"))?;
    let v = slice
        .get_mapped_range()
        .map_err(|e| anyhow!("mapped range: {e:?}"))?
        .to_vec();
    buf.unmap();
    Ok(v)
}
