//! Criterion benchmarks of the CPU backend's batched step (random actions drawn beforehand),
//! closed-form and 2-bit explicit IRS gains, and of the two built-in policies.

use airis::config::Config;
use airis::env::cpu::CpuBackend;
use airis::env::{BatchSpec, StepBackend, StepInput, StepOutput};
use airis::policy::{PolicyKind, PolicyRunner};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("cpu_step");
    g.sample_size(20);
    for (name, sets) in [
        ("closed_form", vec![]),
        ("irs_2bit", vec!["irs.phase_bits=2".to_string()]),
    ] {
        let cfg = Config::load(None, &sets).unwrap();
        for n in [4096usize, 65536] {
            let spec = BatchSpec::uniform(&cfg, n, 1);
            let mut be = CpuBackend::new(spec.clone());
            let mut pol = PolicyRunner::new(PolicyKind::Random, &spec);
            let mut input = StepInput::new(n);
            let mut out = StepOutput::new(n, false);
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| {
                    pol.act(&spec, be.state_ref(), &mut input);
                    be.step(&input, &mut out).unwrap();
                })
            });
        }
    }
    g.finish();
}

fn policies(c: &mut Criterion) {
    let mut g = c.benchmark_group("policy_act");
    g.sample_size(20);
    let cfg = Config::default_paper();
    let n = 65536;
    let spec = BatchSpec::uniform(&cfg, n, 1);
    let be = CpuBackend::new(spec.clone());
    let mut input = StepInput::new(n);
    g.throughput(Throughput::Elements(n as u64));
    for kind in [PolicyKind::Random, PolicyKind::Heuristic] {
        let mut pol = PolicyRunner::new(kind, &spec);
        g.bench_function(kind.name(), |b| {
            b.iter(|| pol.act(&spec, be.state_ref(), &mut input))
        });
    }
    g.finish();
}

criterion_group!(benches, step, policies);
criterion_main!(benches);
