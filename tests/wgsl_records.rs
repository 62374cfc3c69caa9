//! Every record shared by Rust and WGSL has, on both sides, the same members, in the same order,
//! at the same byte offsets, and the same size. The WGSL side is what naga (wgpu's shader
//! compiler) lays out from the program the GPU backend compiles: `shaders/*.wgsl` and the part
//! generated from the state's field list.

use airis::env::episode::TrajectoryRow;
use airis::env::{EnvParams, EnvState, EpisodeMetrics, SlotTrace};
use airis::gpu::records::{Accumulator, Control, LayoutRow, StepIn, StepOut, TermRecord};
use airis::gpu::{LearnedCfg, LearnedNets, Probe};
use airis::record::WgslRecord;
use airis::scenario::Scenario;
use bytemuck::{Pod, Zeroable};
use wgpu::naga;

fn parse(src: &str) -> naga::Module {
    naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{}", e.emit_to_string(src)))
}

/// The members (name, offset) and size of the WGSL struct `name`.
fn wgsl_struct(m: &naga::Module, name: &str) -> Option<(Vec<(String, usize)>, usize)> {
    m.types.iter().find_map(|(_, t)| match (&t.name, &t.inner) {
        (Some(n), naga::TypeInner::Struct { members, span }) if n == name => Some((
            members
                .iter()
                .map(|mb| (mb.name.clone().unwrap_or_default(), mb.offset as usize))
                .collect(),
            *span as usize,
        )),
        _ => None,
    })
}

/// Where record `R` and its WGSL twin differ, one line each.
fn differences<R: WgslRecord>(m: &naga::Module) -> Vec<String> {
    let Some((wgsl, span)) = wgsl_struct(m, R::NAME) else {
        return vec![format!("{}: no WGSL struct of that name", R::NAME)];
    };
    let rust: Vec<(String, usize)> = R::MEMBERS
        .iter()
        .map(|(n, o)| (n.to_string(), *o))
        .collect();
    let mut d = Vec::new();
    if rust != wgsl {
        d.push(format!(
            "{}: members (name, offset) differ\n  Rust {rust:?}\n  WGSL {wgsl:?}",
            R::NAME
        ));
    }
    if std::mem::size_of::<R>() != span {
        d.push(format!(
            "{}: {} bytes in Rust, {span} in WGSL",
            R::NAME,
            std::mem::size_of::<R>()
        ));
    }
    d
}

fn all_differences(m: &naga::Module) -> Vec<String> {
    [
        differences::<Scenario>(m),
        differences::<Control>(m),
        differences::<EnvParams>(m),
        differences::<LayoutRow>(m),
        differences::<EnvState>(m),
        differences::<StepIn>(m),
        differences::<StepOut>(m),
        differences::<EpisodeMetrics>(m),
        differences::<TermRecord>(m),
        differences::<SlotTrace>(m),
        differences::<TrajectoryRow>(m),
        differences::<Accumulator>(m),
    ]
    .concat()
}

#[test]
fn every_record_matches_its_wgsl_struct() {
    let d = all_differences(&parse(&airis::gpu::shader_source()));
    assert!(d.is_empty(), "{}", d.join("\n"));
}

/// The learned policy's program (the simulator's shaders and learned_policy.wgsl) keeps every
/// record, and its own uniform `LearnedCfg` and probe row `Probe` match too.
#[test]
fn the_learned_policy_records_match() {
    let nets = LearnedNets {
        algo: airis::learn::Algo::Maddpoc,
        hidden: 128,
        cfg: LearnedCfg::default(),
        words: Vec::new(),
    };
    let m = parse(&nets.source());
    let d = [
        all_differences(&m),
        differences::<LearnedCfg>(&m),
        differences::<Probe>(&m),
    ]
    .concat();
    assert!(d.is_empty(), "{}", d.join("\n"));
}

/// The comparison sees a member moved on the WGSL side only: swapping two members of the same
/// type keeps the size and is still caught.
#[test]
fn a_member_moved_in_wgsl_only_is_caught() {
    let src = airis::gpu::shader_source();
    let swapped =
        "struct StepOut {\n    obs: array<f32, 12>,\n    reward_option: f32,\n    reward: f32,";
    let moved = src.replacen(
        "struct StepOut {\n    obs: array<f32, 12>,\n    reward: f32,\n    reward_option: f32,",
        swapped,
        1,
    );
    assert_ne!(
        moved, src,
        "StepOut is no longer declared as this test expects"
    );
    let d = all_differences(&parse(&moved));
    assert!(
        d.len() == 1 && d[0].starts_with("StepOut: members"),
        "{d:?}"
    );
}

/// The comparison sees a member moved on the Rust side only.
#[test]
fn a_member_moved_in_rust_only_is_caught() {
    mod moved {
        use super::*;
        airis::wgsl_record! {
            #[derive(Clone, Copy, Pod, Zeroable)]
            pub struct SlotTrace {
                pub end: [f32; 6],
                pub applied: [f32; 5],
            }
        }
    }
    let m = parse(&airis::gpu::shader_source());
    assert!(differences::<SlotTrace>(&m).is_empty());
    let d = differences::<moved::SlotTrace>(&m);
    assert!(
        d.len() == 1 && d[0].starts_with("SlotTrace: members"),
        "{d:?}"
    );
}
