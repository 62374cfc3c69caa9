//! Running the built `airis` binary from the repository root.

use std::path::Path;
use std::process::{Command, Output};

/// `airis ARGS…` with extra environment variables.
pub fn airis_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_airis"));
    c.args(args).current_dir(env!("CARGO_MANIFEST_DIR"));
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("airis runs")
}

/// `airis ARGS…`.
pub fn airis(args: &[&str]) -> Output {
    airis_env(args, &[])
}

pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Waits until the training checkpoint `state` (a `checkpoint/state.json`) has at least
/// `episodes` finished episodes, or two minutes have passed (the caller's assertions then fail).
pub fn wait_for_checkpoint(state: &Path, episodes: u64) {
    let t0 = std::time::Instant::now();
    loop {
        let done = std::fs::read_to_string(state)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["episodes_done"].as_u64())
            .unwrap_or(0);
        if done >= episodes || t0.elapsed().as_secs() > 120 {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}
