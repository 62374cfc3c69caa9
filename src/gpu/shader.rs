//! The WGSL program: the shader files, concatenated (WGSL has no `#include`), and the part
//! generated from the state's field list (`src/env/state.rs`): the `EnvState` struct, the number
//! of state words and `load_env`/`store_env` between the SoA state buffer and that struct.

use crate::env::{EnvState, STATE_WORDS};
use std::fmt::Write as _;

/// The shader files, in the order they are concatenated.
pub const SHADER_FILES: &str = concat!(
    include_str!("../../shaders/common.wgsl"),
    include_str!("../../shaders/fastmath.wgsl"),
    include_str!("../../shaders/physics.wgsl"),
    include_str!("../../shaders/rng.wgsl"),
    include_str!("../../shaders/slot.wgsl"),
    include_str!("../../shaders/policy.wgsl"),
    include_str!("../../shaders/kernels.wgsl"),
);

/// The whole program: [`SHADER_FILES`] and [`state_wgsl`].
pub fn shader_source() -> String {
    format!("{SHADER_FILES}\n{}", state_wgsl())
}

/// `EnvState`, `STATE_WORDS`, `load_env` and `store_env` in WGSL, from [`EnvState::FIELDS`]:
/// field k of env i is word k·n + i of the state buffer (`ld`/`sto` in common.wgsl).
pub fn state_wgsl() -> String {
    let fields = EnvState::FIELDS;
    let mut s =
        String::from("// Generated from the field list in src/env/state.rs.\nstruct EnvState {\n");
    for (name, ty) in fields {
        let _ = writeln!(s, "    {name}: {ty},");
    }
    let _ = writeln!(s, "}}\n\nconst STATE_WORDS: u32 = {STATE_WORDS}u;\n");
    s.push_str("fn load_env(i: u32) -> EnvState {\n    var s: EnvState;\n");
    for (k, (name, ty)) in fields.iter().enumerate() {
        let word = format!("ld({k}u, i)");
        let value = if *ty == "u32" {
            word
        } else {
            format!("bitcast<{ty}>({word})")
        };
        let _ = writeln!(s, "    s.{name} = {value};");
    }
    s.push_str("    return s;\n}\n\nfn store_env(i: u32, s: EnvState) {\n");
    for (k, (name, ty)) in fields.iter().enumerate() {
        let value = if *ty == "u32" {
            format!("s.{name}")
        } else {
            format!("bitcast<u32>(s.{name})")
        };
        let _ = writeln!(s, "    sto({k}u, i, {value});");
    }
    s.push_str("}\n");
    s
}
