//! Getting a device: the wgpu instance and adapter (real GPUs first), the device with timestamp
//! queries where the adapter has them, and the two-entry timestamp query set.

use anyhow::{Context, Result};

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

/// Requests a device named `label` with the adapter's full limits and, where the adapter has
/// them, timestamp queries. Returns the device, its queue and whether timestamps are on.
pub(super) fn open_device(
    adapter: &wgpu::Adapter,
    label: &str,
) -> Result<(wgpu::Device, wgpu::Queue, bool)> {
    let ts = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
    let limits = adapter.limits();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some(label),
        required_features: if ts {
            wgpu::Features::TIMESTAMP_QUERY
        } else {
            wgpu::Features::empty()
        },
        required_limits: limits,
        ..Default::default()
    }))
    .context("requesting the wgpu device")?;
    Ok((device, queue, ts))
}

/// A two-entry timestamp query set with its resolve and host-readable buffers (16 bytes each).
pub(super) type TimestampBuffers = (wgpu::QuerySet, wgpu::Buffer, wgpu::Buffer);

pub(super) fn timestamp_buffers(device: &wgpu::Device, label: &str) -> TimestampBuffers {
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
