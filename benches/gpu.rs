//! GPU measurements that are not part of `airis bench` (plain `main`, no criterion):
//! the two layouts of the explicit 8 × 16 IRS sum (`src/gpu/irs_layouts.rs`), and the fused
//! rollout with 1 vs 16 slots per invocation (same results, different memory traffic).
//!
//! `WGPU_BACKEND=vulkan cargo bench --bench gpu [-- N [BITS [REPS]]]`

use airis::env::StepBackend;
use airis::gpu::irs_layouts;
use airis::gpu::AdapterChoice;
use airis::rng::Pcg32;

fn main() {
    // `cargo test --all-targets` runs this binary without `--bench`: a small smoke run only.
    let bench = std::env::args().any(|a| a == "--bench");
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let (n0, reps0) = if bench { (65536, 20) } else { (256, 1) };
    let n: usize = args.first().and_then(|s| s.parse().ok()).unwrap_or(n0);
    let bits: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let reps: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(reps0);
    let mut r = Pcg32::for_env(7, 0);
    // Direction differences of random geometry: components of two unit vectors' difference.
    let geo: Vec<[f32; 2]> = (0..n)
        .map(|_| [r.symmetric(), -1.0 - r.uniform()])
        .collect();
    match irs_layouts::run(AdapterChoice::Any, &geo, bits, reps) {
        Ok(runs) => {
            for l in &runs {
                println!(
                    "irs layout {:<12} envs {n} bits {bits}: {:.3e} envs/s ({} s per dispatch, {})",
                    l.name,
                    n as f64 / l.seconds_per_dispatch,
                    l.seconds_per_dispatch,
                    if l.timed_by_gpu {
                        "timestamp queries"
                    } else {
                        "wall clock"
                    }
                );
            }
        }
        Err(e) => {
            eprintln!("no GPU measurement: {e:#}");
            return;
        }
    }
    let cfg = airis::config::Config::default_paper();
    let spec = airis::env::BatchSpec::uniform(&cfg, n, 1);
    let mut be = airis::gpu::GpuBackend::new(spec, AdapterChoice::Any).expect("GPU backend");
    let slots = if bench { 64 } else { 2 };
    // Interleaved, twice each, so a change in machine load hits both.
    for round in 0..2 {
        for inner in [1u32, 16] {
            be.set_fused_inner(inner);
            be.reset();
            let t = be
                .step_many(slots, airis::policy::PolicyKind::Random, false)
                .expect("step_many");
            let s = t.gpu_s.unwrap_or(t.wall_s);
            println!(
                "fused random closed form envs {n} slots {slots} inner {inner:>2} (round {round}): {:.3e} env-steps/s ({})",
                (n as f64 * slots as f64) / s,
                if t.gpu_s.is_some() { "timestamp queries" } else { "wall clock" }
            );
        }
    }
}
