//! The adapter rule of the GPU tests: without any wgpu adapter they print a loud SKIPPED line and
//! pass, except under CI (`CI` set to anything but "false"/"0"), where a missing adapter fails.

use airis::gpu::{pick_adapter, AdapterChoice};

pub fn ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0")
}

/// Whether a wgpu adapter (lavapipe is enough) is present; panics under CI when none is.
pub fn have_adapter() -> bool {
    if pick_adapter(AdapterChoice::Any).is_some() {
        return true;
    }
    assert!(!ci(), "CI: no wgpu adapter for the GPU tests");
    eprintln!("\n*** SKIPPED: no wgpu adapter; install mesa-vulkan-drivers for lavapipe ***\n");
    false
}
