//! The fused rollouts of the wgpu backend: `step_many` runs k slots with the heuristic or random
//! policy on the device in one submission; the accumulators, env 0's trajectory and
//! `run_first_episodes` read the results back.

use super::records::{Accumulator, Control};
use super::{pack, GpuBackend};
use crate::env::episode::{
    ensure_finished_within, max_episode_slots, RolloutResult, TrajectoryRow,
};
use crate::env::{EnvState, EpisodeMetrics, StepBackend};
use crate::policy::PolicyKind;
use anyhow::{anyhow, Context, Result};
use std::mem::{offset_of, size_of};
use std::time::Instant;

/// Slots one invocation of the fused kernel runs with the env's state in registers; a
/// `step_many(k)` is ⌊k / FUSED_INNER⌋ such dispatches plus one for the rest, in one submission.
pub const FUSED_INNER: u32 = 16;

/// Slots per fused submission in [`GpuBackend::run_first_episodes`].
pub const ROLLOUT_CHUNK: u32 = 64;

/// What one fused submission runs: the pipeline, its group-0 bind groups for the full
/// dispatches and the shorter last one, any group 1 (the learned policy's networks) and the
/// policy's code for the control uniform.
pub(super) struct FusedPass<'a> {
    pub pipe: &'a wgpu::ComputePipeline,
    pub bind: &'a wgpu::BindGroup,
    pub bind_tail: &'a wgpu::BindGroup,
    pub extra: Option<&'a wgpu::BindGroup>,
    pub code: u32,
}

/// GPU and wall time of one [`GpuBackend::step_many`].
#[derive(Clone, Copy, Debug)]
pub struct FusedTiming {
    /// Submit to completion, host clock (s).
    pub wall_s: f64,
    /// First to last dispatch by timestamp queries (s), where the adapter supports them.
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

impl GpuBackend {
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
        let pass = FusedPass {
            pipe: if code == 0 {
                &self.fused_heuristic
            } else {
                &self.fused_random
            },
            bind: &self.bind_fused,
            bind_tail: &self.bind_fused_tail,
            extra: None,
            code,
        };
        self.submit_fused(k, trace_env0, &pass)
    }

    /// One fused submission of `k` slots: ⌈k / inner⌉ dispatches of `fp`.
    pub(super) fn submit_fused(
        &self,
        k: u32,
        trace_env0: bool,
        fp: &FusedPass,
    ) -> Result<FusedTiming> {
        let code = fp.code;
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
            pass.set_pipeline(fp.pipe);
            pass.set_bind_group(0, fp.bind, &[]);
            if let Some(extra) = fp.extra {
                pass.set_bind_group(1, extra, &[]);
            }
            for _ in 0..full {
                pass.dispatch_workgroups(self.groups.0, self.groups.1, 1);
            }
            if tail > 0 {
                pass.set_bind_group(0, fp.bind_tail, &[]);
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
        let b = self.download(&self.buf.finished, 0, self.buf.finished.size())?;
        Ok(bytemuck::cast_slice(&b[..self.num_envs() * 4]).to_vec())
    }

    /// The fused rollout's accumulators since the last reset (`step` does not update them).
    pub fn read_accumulators(&self) -> Result<Vec<EnvAccumulator>> {
        let n = self.num_envs();
        let acc = self.download(&self.buf.acc, 0, (n * size_of::<Accumulator>()) as u64)?;
        let finished = self.read_finished()?;
        Ok(pack::accumulators(bytemuck::cast_slice(&acc), &finished))
    }

    /// Env 0's first-episode trajectory recorded by `step_many(.., trace_env0 = true)` since the
    /// last reset (up to its end, or as far as it got).
    pub fn read_trajectory(&self) -> Result<Vec<TrajectoryRow>> {
        let acc: Accumulator = bytemuck::pod_read_unaligned(&self.download(
            &self.buf.acc,
            0,
            size_of::<Accumulator>() as u64,
        )?);
        let done = self.download(&self.buf.finished, 0, 4)? != [0; 4];
        // Unfinished: as many rows as env 0's slot index (its word of the SoA state).
        let rows = if done {
            acc.first.n_tau
        } else {
            let slot = EnvState::word_index(offset_of!(EnvState, slot));
            let at = (slot * self.num_envs() * 4) as u64;
            bytemuck::pod_read_unaligned(&self.download(&self.buf.state, at, 4)?)
        };
        let rows = rows.min(self.trace_cap) as usize;
        if rows == 0 {
            return Ok(Vec::new());
        }
        let row_bytes = size_of::<TrajectoryRow>();
        let b = self.download(&self.buf.trace, 0, (rows * row_bytes) as u64)?;
        Ok(bytemuck::pod_collect_to_vec(&b))
    }

    /// Runs every environment to the end of its first episode with `policy` on the GPU (fused
    /// submissions of [`ROLLOUT_CHUNK`] slots; between them only the 4 B/env finished counts
    /// come back), then reads the first-episode metrics once. With `trace_env0`, env 0's
    /// trajectory is recorded on the GPU during the same fused loop.
    pub fn run_first_episodes(
        &mut self,
        policy: PolicyKind,
        trace_env0: bool,
    ) -> Result<RolloutResult> {
        self.first_episodes_by(trace_env0, |g| {
            g.step_many(ROLLOUT_CHUNK, policy, trace_env0).map(drop)
        })
    }

    /// [`GpuBackend::run_first_episodes`] with `chunk` running the next [`ROLLOUT_CHUNK`] slots.
    pub(super) fn first_episodes_by(
        &mut self,
        trace_env0: bool,
        mut chunk: impl FnMut(&mut GpuBackend) -> Result<()>,
    ) -> Result<RolloutResult> {
        self.reset();
        let limit = max_episode_slots(&self.spec);
        let mut slots = 0u64;
        loop {
            chunk(self)?;
            slots += ROLLOUT_CHUNK as u64;
            let left = self.read_finished()?.iter().filter(|c| **c == 0).count();
            if left == 0 {
                break;
            }
            ensure_finished_within(slots, left, limit)?;
        }
        let trajectory = if trace_env0 {
            self.read_trajectory()?
        } else {
            Vec::new()
        };
        let episodes = self.read_accumulators()?.iter().map(|a| a.first).collect();
        Ok(RolloutResult {
            trajectory,
            episodes,
        })
    }
}
