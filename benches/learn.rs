//! Learner throughput: one full update (critic, actors, Q_Ω, β, soft updates) on batch 128 at
//! the paper's default width (2 × 256) and at the width used for the trained results (2 × 128).

use airis::config::Config;
use airis::learn::nets::Dev;
use airis::learn::replay::{da, dw, Replay};
use airis::learn::{build_agent, update_bench, Algo};
use airis::rng::Pcg32;
use criterion::{criterion_group, criterion_main, Criterion};

fn filled(width: usize, opt_col: Option<usize>) -> Replay {
    update_bench::filled(width, 4096, opt_col, 0)
}

fn bench(c: &mut Criterion) {
    let da_buf = filled(da::WIDTH, None);
    let dw_buf = filled(dw::WIDTH, Some(dw::OPT));
    for hidden in [256, 128] {
        for algo in [Algo::Maddpoc, Algo::CtMaddpg] {
            let cfg = Config::load(None, &[format!("train.hidden={hidden}")]).unwrap();
            let dev = Dev::seed_from_u64(0);
            let mut agent = build_agent(algo, &cfg, &dev).unwrap();
            let mut rng = Pcg32::for_env(1, 0);
            c.bench_function(&format!("update/{}/h{hidden}/b128", algo.name()), |b| {
                b.iter(|| agent.update(&da_buf, &dw_buf, 128, &mut rng))
            });
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
