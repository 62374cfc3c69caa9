//! The `airis` command line.

use airis::backend::BackendKind;
use airis::config::{Config, ConfigError};
use airis::env::BatchSpec;
use airis::policy::PolicyKind;
use airis::{bench, io, rollout};
use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "airis",
    version,
    about = "Batched UAV/aerial-IRS network simulator and MADDPOC learner"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Options every simulating command shares.
#[derive(Args, Clone)]
struct Common {
    /// TOML config (defaults to the embedded configs/paper.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override a config key, e.g. --set scenario.e_mmax=40000 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Where environments are stepped (default: the config's run.backend).
    #[arg(long)]
    backend: Option<BackendKind>,
}

impl Common {
    fn load(&self) -> Result<(Config, BackendKind)> {
        let cfg = Config::load(self.config.as_deref(), &self.sets)?;
        let kind = match self.backend {
            Some(k) => k,
            None => cfg.run.backend.parse().map_err(anyhow::Error::msg)?,
        };
        Ok((cfg, kind))
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Roll out a built-in policy; writes trajectory.csv (env 0) and summary.json.
    Rollout {
        #[command(flatten)]
        common: Common,
        /// The built-in policy (teacher: what the learning aids imitate; host only).
        #[arg(long, default_value = "heuristic")]
        policy: PolicyKind,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_parser = count, default_value_t = 1)]
        envs: usize,
        #[arg(long, default_value = "out/rollout")]
        out: PathBuf,
    },
    /// Run a parameter sweep (configs/sweep-*.toml), or merge shards: `sweep merge DIRS… --out D`.
    Sweep(airis::sweep::cli::SweepArgs),
    /// Render the figures and Table 4 of sweep (and training) results found under DIR.
    Report(airis::report::ReportArgs),
    /// Learning curves (greedy evaluations vs wall time and episodes) of training runs.
    Curves(airis::report::curves::CurvesArgs),
    /// Train CT-MADDPG, MADDPOC or a baseline; writes DIR/metrics.csv and DIR/checkpoint/.
    Train {
        #[command(flatten)]
        common: Common,
        /// The algorithm to train.
        #[arg(long, default_value = "maddpoc")]
        algo: airis::learn::Algo,
        #[arg(long, value_parser = count, default_value_t = 8)]
        envs: usize,
        /// Episodes to train for (default 1500; with --resume, the count the run was started with).
        #[arg(long)]
        episodes: Option<u64>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value = "out/train")]
        out: PathBuf,
        /// Continue the run in DIR from its last checkpoint (its config and arguments).
        #[arg(long, value_name = "DIR")]
        resume: Option<PathBuf>,
        /// Fork: continue the run in DIR from its last checkpoint into --out, with training keys
        /// changed by --set (prices, rates, γ, τ, batch, UTD, ε; see config::FORKABLE_KEYS).
        #[arg(long, value_name = "DIR", conflicts_with_all = ["resume", "config"])]
        from: Option<PathBuf>,
    },
    /// Evaluate a checkpoint greedily (σ = 0); writes trajectory.csv and summary.json.
    Eval {
        /// A training output folder (or its checkpoint/ folder).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Fly this config's scenario (and its `[env_dist]`) instead of the checkpoint's own
        /// `[scenario]`; the policy keeps its checkpoint's `[train]`.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override a scenario key of what is flown (repeatable; not `train.*`).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Environments, one greedy episode each; under `[env_dist]` each its own scenario.
        #[arg(long, value_parser = count, alias = "envs", default_value_t = 1)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sample option termination with probability β (as in training) instead of β > ½.
        #[arg(long)]
        stochastic_beta: bool,
        /// Where the policy is evaluated (on the GPU the greedy policy runs fused on the device).
        #[arg(long, default_value = "cpu")]
        backend: BackendKind,
        /// Output folder (default: CHECKPOINT/eval).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// An upper bound on one episode's throughput for the config (rate, time and energy
    /// budgets; see src/bound.rs), as JSON.
    Bound {
        #[command(flatten)]
        common: Common,
    },
    /// Measure env-steps/s of the batched step with random actions.
    Bench {
        #[command(flatten)]
        common: Common,
        #[arg(long, value_parser = count, default_value_t = 65536)]
        envs: usize,
        /// Explicit b-bit IRS gains (0 = closed form).
        #[arg(long, default_value_t = 0)]
        irs_bits: u32,
        /// Timed steps (after warm-up).
        #[arg(long, value_parser = count, default_value_t = 200)]
        steps: usize,
        /// CPU worker threads (default: all cores).
        #[arg(long, value_parser = count)]
        threads: Option<usize>,
        /// CPU kernel version: portable, avx2 or avx512 (default: the measured fastest; avx512 in
        /// closed form where the CPU has it, else avx2). With `--backend auto` it selects the
        /// CPU even where a GPU exists; `--backend gpu` refuses it.
        #[arg(long)]
        kernel: Option<String>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Greedy env-steps/s of this checkpoint's policy instead: fused on the GPU (any
        /// adapter) against the host-stepped path (dfdx and the CPU step).
        #[arg(long, value_name = "DIR")]
        checkpoint: Option<PathBuf>,
    },
    /// Measure the learner: milliseconds per full update of an algorithm's networks at a batch
    /// size and width (random replay rows), with the matmul GFLOP/s for CT-MADDPG
    BenchLearn {
        #[arg(long, value_enum, default_value = "ct-maddpg")]
        algo: airis::learn::Algo,
        /// Hidden width (64, 128 or 256).
        #[arg(long, default_value_t = 256)]
        hidden: usize,
        /// With a second critic (`train.twin_critic`, clipped double Q); short for
        /// `--set train.twin_critic=true`.
        #[arg(long)]
        twin: bool,
        /// Config overrides of the timed learner, as `train --set` takes them (repeatable),
        /// e.g. `--set train.critic_layer_norm=true`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Minibatch sizes to time (repeatable; default 128, 1024 and 4096, or none with
        /// `--gemm-peak`).
        #[arg(long, value_parser = count)]
        batch: Vec<usize>,
        /// Updates per timed block (default: about 2 s of work per block, at least 3).
        #[arg(long, value_parser = count)]
        updates: Option<usize>,
        /// Timed blocks per batch size; the median is reported.
        #[arg(long, value_parser = count, default_value_t = 5)]
        repeats: usize,
        /// rayon threads for dfdx's matmuls (default: all cores).
        #[arg(long, value_parser = count)]
        threads: Option<usize>,
        /// Print one JSON object per batch size instead of text.
        #[arg(long)]
        json: bool,
        /// Also time one 2048³ product through the learner's matmul library (gemm 0.19, the
        /// best of 10) at the same thread count, before the batches: the library's practical
        /// peak, to put the update's GFLOP/s against.
        #[arg(long)]
        gemm_peak: bool,
    },
}

/// The Vulkan loader prints "error: XDG_RUNTIME_DIR is invalid or not set" on every adapter probe
/// of a headless machine (CI, batch nodes). Give it a private runtime directory, as a login
/// session would, before any thread exists.
fn ensure_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
        let dir = std::env::temp_dir().join(format!("airis-runtime-{user}"));
        let ok = std::fs::create_dir_all(&dir).is_ok()
            && std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_ok();
        if ok {
            std::env::set_var("XDG_RUNTIME_DIR", &dir);
        }
    }
}

/// Parses a count flag (`--envs`, `--steps`, `--threads`, `--batch`, …): 0 is refused by clap
/// like any other bad value of a flag (exit 2, the flag and the value named), where it was a
/// plain error (exit 1) for some flags and quietly taken as 1 for others.
fn count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(v) => Ok(v),
        Err(e) => Err(e.to_string()),
    }
}

fn main() {
    airis::learn::keep_freed_memory();
    ensure_runtime_dir();
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        // Bad input (configs, overrides) is a usage error: exit code 2, like clap's.
        let code = if e.downcast_ref::<ConfigError>().is_some() {
            2
        } else {
            1
        };
        eprintln!("error: {e:#}");
        std::process::exit(code);
    }
}

/// Refuses (exit 2, before anything is allocated) a batch that cannot fit in this machine's
/// available memory (`MemAvailable` of /proc/meminfo, where there is one).
fn ensure_batch_fits(envs: usize, trace: bool) -> Result<()> {
    let need = airis::env::batch_bytes(envs, trace);
    match airis::env::available_memory() {
        Some(avail) if need > avail => Err(ConfigError {
            source: "command line".into(),
            key: "--envs".into(),
            value: envs.to_string(),
            reason: format!(
                "a batch this large needs at least {need} bytes ({:.1} GiB) of host memory; \
                 {avail} bytes ({:.1} GiB) are available",
                need as f64 / (1u64 << 30) as f64,
                avail as f64 / (1u64 << 30) as f64
            ),
        }
        .into()),
        _ => Ok(()),
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Rollout {
            common,
            policy,
            seed,
            envs,
            out,
        } => {
            let (cfg, kind) = common.load()?;
            ensure_batch_fits(envs, false)?;
            let spec = BatchSpec::of_config(&cfg, envs, seed);
            let (res, name) = rollout::run_first_episodes_on(kind, spec, policy, true)?;
            let m = res.episodes[0];
            io::write_atomic(
                &out.join("trajectory.csv"),
                rollout::trajectory_csv(&res.trajectory).as_bytes(),
            )?;
            let dt = cfg.scenario.slot as f32;
            let summary = rollout::Summary::new(&res, dt, policy.name(), &name);
            io::write_atomic(
                &out.join("summary.json"),
                serde_json::to_string_pretty(&summary)?.as_bytes(),
            )?;
            io::write_atomic(&out.join("config.toml"), cfg.to_toml().as_bytes())?;
            eprintln!(
                "{} on {} ({} envs) -> {}",
                policy.name(),
                name,
                envs,
                out.display()
            );
            eprintln!("{}", rollout::TABLE4_HEADER);
            println!("{}", rollout::table4_row(&m));
            Ok(())
        }
        Cmd::Sweep(args) => airis::sweep::cli::run(args),
        Cmd::Report(args) => airis::report::run(args),
        Cmd::Curves(args) => airis::report::curves::run(args),
        Cmd::Train {
            common,
            algo,
            envs,
            episodes,
            seed,
            out,
            resume,
            from,
        } => {
            use airis::learn::train::{train, Start, TrainArgs};
            let (cfg, kind) = common.load()?;
            let backend = format!("{kind:?}").to_lowercase();
            let (start, out) = match (resume, &from) {
                (Some(dir), _) => (Start::Resume { episodes }, dir),
                (None, Some(from)) => (
                    Start::Fork {
                        from,
                        episodes,
                        sets: &common.sets,
                    },
                    out,
                ),
                (None, None) => {
                    ensure_batch_fits(envs, false)?;
                    let args = TrainArgs {
                        algo,
                        envs,
                        episodes: episodes.unwrap_or(1500),
                        seed,
                        backend,
                    };
                    (Start::New { args, cfg: &cfg }, out)
                }
            };
            let st = train(start, kind, &out, true)?;
            eprintln!(
                "{} episodes, {} env steps, {} updates in {:.1} s -> {}",
                st.episodes_done,
                st.env_steps,
                st.updates,
                st.wall_s,
                out.display()
            );
            Ok(())
        }
        Cmd::Eval {
            checkpoint,
            config,
            sets,
            episodes,
            seed,
            stochastic_beta,
            backend,
            out,
        } => {
            ensure_batch_fits(episodes, false)?;
            let req = airis::learn::eval::EvalRequest {
                config: config.as_deref(),
                sets: &sets,
                envs: episodes,
            };
            let ev =
                airis::learn::eval::eval_with(&checkpoint, &req, backend, stochastic_beta, seed)?;
            let out = out.unwrap_or_else(|| checkpoint.join("eval"));
            let res = &ev.result;
            let m = res.episodes[0];
            io::write_atomic(
                &out.join("trajectory.csv"),
                rollout::trajectory_csv(&res.trajectory).as_bytes(),
            )?;
            let dt = ev.config.scenario.slot as f32;
            let summary = rollout::Summary::new(res, dt, ev.algo.name(), &ev.backend);
            io::write_atomic(
                &out.join("summary.json"),
                serde_json::to_string_pretty(&summary)?.as_bytes(),
            )?;
            io::write_atomic(&out.join("config.toml"), ev.config.to_toml().as_bytes())?;
            let b = &summary.batch;
            eprintln!(
                "{} greedy over {} episodes: throughput mean {:.1} min {:.1} max {:.1}, crash rate {:.3} -> {}",
                ev.algo.name(),
                res.episodes.len(),
                b.throughput_mean,
                b.throughput_min,
                b.throughput_max,
                b.crash_rate,
                out.display()
            );
            let name = config
                .as_ref()
                .map(|c| c.display().to_string())
                .unwrap_or_else(|| "the checkpoint's [scenario]".into());
            let (rows, sum) = airis::learn::benchmark::compare(&ev, backend, &name)?;
            io::write_atomic(
                &out.join("scenarios.csv"),
                airis::learn::benchmark::rows_csv(&rows).as_bytes(),
            )?;
            io::write_atomic(
                &out.join("scenarios.json"),
                serde_json::to_string_pretty(&sum)?.as_bytes(),
            )?;
            eprintln!(
                "{} scenarios ({name}): {} crashed{}, throughput mean {:.1} min {:.1}; heuristic \
                 mean {:.1} ({} crashed); mean ratio to the heuristic {:.3}, to the bound {:.3}",
                sum.scenarios,
                sum.crashes,
                if sum.return_guard {
                    format!(" ({} ended by the return guard)", sum.guarded)
                } else {
                    String::new()
                },
                sum.throughput_mean,
                sum.throughput_min,
                sum.heuristic_mean,
                sum.heuristic_crashes,
                sum.ratio_heuristic_mean,
                sum.ratio_bound_mean
            );
            eprintln!("{}", rollout::TABLE4_HEADER);
            println!("{}", rollout::table4_row(&m));
            Ok(())
        }
        Cmd::Bound { common } => {
            let cfg = Config::load(common.config.as_deref(), &common.sets)?;
            let b = airis::bound::throughput_bound(&cfg);
            println!("{}", serde_json::to_string_pretty(&b)?);
            Ok(())
        }
        Cmd::Bench {
            common,
            envs,
            irs_bits,
            steps,
            threads,
            kernel,
            json,
            checkpoint,
        } => {
            let kernel = kernel
                .map(|k| k.parse::<airis::env::cpu::Kernel>())
                .transpose()
                .context("--kernel")?;
            if let Some(dir) = checkpoint {
                let r = bench::learned::run(
                    &dir,
                    airis::gpu::AdapterChoice::Any,
                    envs,
                    steps,
                    threads,
                )?;
                println!(
                    "{}",
                    if json {
                        serde_json::to_string(&r)?
                    } else {
                        r.text()
                    }
                );
                return Ok(());
            }
            let (mut cfg, kind) = common.load()?;
            if irs_bits > 0 {
                cfg.irs.phase_bits = irs_bits;
                cfg.validate().context("--irs-bits")?;
            }
            ensure_batch_fits(envs, false)?;
            let r = bench::run(&cfg, kind, envs, steps, threads, kernel)?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!("{}", r.text());
            }
            Ok(())
        }
        Cmd::BenchLearn {
            algo,
            hidden,
            twin,
            mut sets,
            batch,
            updates,
            repeats,
            threads,
            json,
            gemm_peak,
        } => {
            let threads = threads.unwrap_or_else(airis::env::cpu::all_cores);
            if gemm_peak {
                let n = 2048;
                let gflops = airis::learn::update_bench::gemm_peak(n, 10, threads)?;
                let kernels = airis::learn::linear::product_kernels();
                if json {
                    let peak = serde_json::json!({"gemm_peak": {"n": n, "threads": threads, "gflops": gflops, "kernels": kernels}});
                    println!("{peak}");
                } else {
                    println!(
                        "gemm 0.19 ({kernels} kernels) {n}³ threads {threads}: {gflops:.1} GFLOP/s (best of 10)"
                    );
                }
            }
            if twin {
                sets.push("train.twin_critic=true".into());
            }
            let learner = airis::learn::update_bench::Learner { algo, hidden, sets };
            let batch = if batch.is_empty() && !gemm_peak {
                vec![128, 1024, 4096]
            } else {
                batch
            };
            for b in batch {
                // A first estimate of one update's cost sizes the timed blocks to ~2 s.
                let n = match updates {
                    Some(n) => n,
                    None => {
                        let probe = airis::learn::update_bench::run(&learner, b, 2, 1, threads)?;
                        ((2000.0 / probe.ms_per_update) as usize).clamp(3, 2000)
                    }
                };
                let r = airis::learn::update_bench::run(&learner, b, n, repeats, threads)?;
                if json {
                    println!("{}", serde_json::to_string(&r)?);
                } else {
                    let g = r
                        .gflops
                        .map_or(String::new(), |g| format!(", {g:.1} GFLOP/s matmul"));
                    println!(
                        "{}{}{} h{} b{} threads {} ({} kernels): {:.3} ms per update (median of {} x {}){g}",
                        r.algo,
                        if r.twin { " (twin critic)" } else { "" },
                        if r.layer_norm {
                            " (LayerNorm critic)"
                        } else {
                            ""
                        },
                        r.hidden,
                        r.batch,
                        r.threads,
                        r.kernels,
                        r.ms_per_update,
                        r.repeats,
                        r.updates
                    );
                }
            }
            Ok(())
        }
    }
}
