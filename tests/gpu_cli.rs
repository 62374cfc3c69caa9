//! The GPU backend through the `airis` binary and `make_backend` (lavapipe is enough; see
//! tests/gpu_parity.rs for the skip/fail rule without an adapter).

mod common;
use airis::backend::{make_backend, BackendKind};
use airis::config::Config;
use airis::env::BatchSpec;
use airis::gpu::{pick_adapter, AdapterChoice};
use common::cli::airis;
use common::gpu::have_adapter;

/// `gpu` takes any adapter (lavapipe included); `auto` takes only a real GPU, else the CPU.
#[test]
fn backend_selection() {
    if !have_adapter() {
        return;
    }
    let spec = BatchSpec::uniform(&Config::default_paper(), 8, 0);
    let g = make_backend(BackendKind::Gpu, spec.clone()).unwrap();
    assert!(g.name().starts_with("gpu: "), "{}", g.name());
    let a = make_backend(BackendKind::Auto, spec.clone()).unwrap();
    match pick_adapter(AdapterChoice::RealGpu) {
        Some(_) => assert!(a.name().starts_with("gpu: "), "{}", a.name()),
        None => assert!(a.name().starts_with("cpu"), "{}", a.name()),
    }
    let c = make_backend(BackendKind::Cpu, spec).unwrap();
    assert!(c.name().starts_with("cpu"));
}

/// `airis rollout --backend gpu` (fused on the device) writes the same Table-4 row, summary and
/// env-0 trajectory as `--backend cpu` for the canonical scenario (both policies; the heuristic's
/// env 0 is one of the envs that agree exactly, see tests/gpu_parity.rs).
#[test]
fn rollout_gpu_matches_cpu_end_to_end() {
    if !have_adapter() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for policy in ["heuristic", "random"] {
        let mut rows = Vec::new();
        let mut sums = Vec::new();
        let mut trajs = Vec::new();
        for be in ["cpu", "gpu"] {
            let out = dir.path().join(format!("{policy}-{be}"));
            let o = airis(&[
                "rollout",
                "--backend",
                be,
                "--policy",
                policy,
                "--envs",
                "64",
                "--seed",
                "3",
                "--out",
                out.to_str().unwrap(),
            ]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            rows.push(String::from_utf8_lossy(&o.stdout).into_owned());
            let mut s: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                    .unwrap();
            assert!(s["backend"].as_str().unwrap().starts_with(be));
            s.as_object_mut().unwrap().remove("backend");
            sums.push(s);
            let t = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
            trajs.push(
                t.lines()
                    .skip(1)
                    .map(|l| {
                        l.split(',')
                            .map(|x| x.parse::<f64>().unwrap())
                            .collect::<Vec<_>>()
                    })
                    .collect::<Vec<_>>(),
            );
        }
        assert_eq!(rows[0], rows[1], "{policy}: Table-4 row");
        for key in [
            "n_tau",
            "charges",
            "crashed",
            "cross_border",
            "invalid_slots",
        ] {
            assert_eq!(sums[0][key], sums[1][key], "{policy}: {key}");
        }
        for key in ["throughput", "e_m_pct", "e_a_pct"] {
            let (a, b) = (
                sums[0][key].as_f64().unwrap(),
                sums[1][key].as_f64().unwrap(),
            );
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + a.abs()),
                "{policy}: {key} {a} vs {b}"
            );
        }
        assert_eq!(trajs[0].len(), trajs[1].len(), "{policy}: trajectory rows");
        for (k, (a, b)) in trajs[0].iter().zip(&trajs[1]).enumerate() {
            // slot, option and valid exact; the rest within the parity bound (f32 printed
            // shortest-round-trip, so equal values print equal).
            for j in [0, 1, 16] {
                assert_eq!(a[j], b[j], "{policy} row {k} col {j}");
            }
            for j in 2..a.len() {
                // Columns 3/6 are headings: the same fastmath atan2 on both sides, but of
                // inputs a few ulp apart, and a degenerate steering step (a few mm) turns that
                // into a larger angle difference while positions agree.
                let tol = if j == 3 || j == 6 { 1e-2 } else { 1e-4 };
                assert!(
                    (a[j] - b[j]).abs() <= tol * (1.0 + a[j].abs()),
                    "{policy} row {k} col {j}: {} vs {}",
                    a[j],
                    b[j]
                );
            }
        }
    }
}

/// `airis bench --backend gpu --json` runs end to end and reports the GPU fields.
#[test]
fn bench_gpu_json() {
    if !have_adapter() {
        return;
    }
    let o = airis(&[
        "bench",
        "--backend",
        "gpu",
        "--envs",
        "3000",
        "--steps",
        "5",
        "--irs-bits",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["envs"], 3000);
    assert_eq!(v["irs_bits"], 2);
    let g = &v["gpu"];
    assert!(g["fused_wall_env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(g["step_contract_env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(g["grid"][0], 47); // ceil(3000 / 64)
    let bytes = g["device_bytes_per_env"].as_f64().unwrap();
    assert!((500.0..700.0).contains(&bytes), "{bytes}");
    if g["timestamp_query"].as_bool().unwrap() {
        assert!(g["fused_gpu_env_steps_per_s"].as_f64().unwrap() > 0.0);
    }
}

/// The teacher has no WGSL port: on the GPU backend it is decided on the host and stepped on the
/// device (not fused), and flies as well as on the CPU.
#[test]
fn host_only_policy_steps_the_gpu_backend_from_the_host() {
    if !have_adapter() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("teacher-gpu");
    let o = airis(&[
        "rollout",
        "--backend",
        "gpu",
        "--policy",
        "teacher",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let backend = s["backend"].as_str().unwrap();
    assert!(
        backend.starts_with("gpu") && !backend.contains("fused"),
        "{backend}"
    );
    assert_eq!(s["crashed"], false);
    assert!(s["throughput"].as_f64().unwrap() > 4263.0, "{s}");
}
