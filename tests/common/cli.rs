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
