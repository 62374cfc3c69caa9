//! Trained policies on the device (`airis::gpu::LearnedPolicy`, shaders/learned_policy.wgsl)
//! against the host path (dfdx forward, `learn::acting`, the episode runner), on committed
//! checkpoints of every algorithm and every action head / feature set.
//!
//! Run on lavapipe: `WGPU_BACKEND=vulkan VK_DRIVER_FILES=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json
//! cargo test --release --test gpu_learned_policy -- --nocapture`. Without an adapter the tests
//! are skipped, except under CI, where that fails them (tests/common/gpu.rs).
//!
//! **Decisions** ([`LearnedPolicy::probe`] on the observations of a host rollout): actor outputs,
//! physical actions, Q_Ω and β within TOL · max(1, |x|) (the WGSL sums its dot products in
//! another order than dfdx's gemm, ~1e-6 apart), and options identical except where the host's
//! deciding comparison is a tie within TIE (β(o, ω⁻) against ½, or the two best allowed Q_Ω
//! values): those may go either way and are counted and printed.
//!
//! **Slots**: the fused learned kernel against the host runner slot by slot from the host's
//! state (whole free-running episodes are not compared env by env: a ~1e-6 difference in an
//! action can move an energy threshold by a slot, after which two episodes legitimately differ).

mod common;
use airis::config::Config;
use airis::env::cpu::CpuBackend;
use airis::env::runner::{Decision, FirstEpisodes, Policy, Runner};
use airis::env::{BatchSpec, LayoutTable, StepBackend, StepInput, ACT_DIM, OBS_DIM, TERM};
use airis::gpu::{AdapterChoice, GpuBackend, LearnedNets, LearnedPolicy, Probe};
use airis::learn::acting::{self, AgentPolicy};
use airis::learn::action_head::ActionHead;
use airis::learn::features::{EnvInfo, Features};
use airis::learn::nets::{batch, rows, Dev, Mlp, OptionNet};
use airis::learn::{build_agent, Agent, Algo, NetFile};
use airis::rng::Pcg32;
use airis::scenario::{Layout, Scenario};
use common::gpu::have_adapter;
use dfdx::prelude::*;
use std::path::{Path, PathBuf};

const TOL: f32 = 1e-4;
const TIE: f32 = 1e-5;

/// `results/pure/RUN/best`, or `results/RUN/best` for a run named with its folder
/// (`generalist/maddpoc-s1`).
fn checkpoint(run: &str) -> PathBuf {
    let rel = if run.contains('/') {
        run.to_string()
    } else {
        format!("pure/{run}")
    };
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("results")
        .join(rel)
        .join("best")
}

/// `n` envs, each with its own random GN layout (K from 5 to 32) and battery budget, env 0 the
/// checkpoint's own scenario (the one `airis eval` runs).
fn varied_spec(cfg: &Config, n: usize, seed: u64) -> BatchSpec {
    let mut spec = BatchSpec::uniform(cfg, n, seed);
    let st = [
        cfg.scenario.station[0] as f32,
        cfg.scenario.station[1] as f32,
    ];
    let mut layouts = vec![Layout::from_config(cfg)];
    let mut rng = Pcg32::for_env(seed, 77);
    for (i, p) in spec.params.iter_mut().enumerate().skip(1) {
        let k = 5 + (rng.draw() % 28) as usize;
        layouts.push(Layout::random(k, seed * 1000 + i as u64, st));
        p.layout_id = i as u32;
        p.e_mmax = 25000.0 + 5000.0 * (rng.draw() % 5) as f32;
        p.e_amax = 7500.0 + 2500.0 * (rng.draw() % 4) as f32;
    }
    spec.layouts = LayoutTable::new(&layouts);
    spec
}

/// The host agent of a checkpoint, as `airis eval` builds it.
fn host_agent(dir: &Path) -> (Box<dyn Agent>, Algo, Config) {
    let (dir, st) = airis::learn::train::load_state(dir).unwrap();
    let cfg = airis::learn::train::config_from_state(&st).unwrap();
    let mut agent = build_agent(st.args.algo, &cfg, &Dev::seed_from_u64(0)).unwrap();
    airis::learn::ddpg::load_all(&dir, agent.persist()).unwrap();
    (agent, st.args.algo, cfg)
}

/// One host decision and what it was decided on.
struct Row {
    raw: [f32; OBS_DIM],
    /// What the `scenario` features read of the env (the probe's `env`).
    env: [f32; 5],
    viewed: [f32; OBS_DIM],
    prev: u32,
    returning: bool,
    option: u32,
    units: [f32; ACT_DIM],
    actions: [f32; ACT_DIM],
}

/// The host policy of `learn::acting`, recording every decision with its raw observation.
struct Recorder<'a> {
    agent: &'a mut dyn Agent,
    features: Features,
    head: ActionHead,
    sc: Scenario,
    rng: Pcg32,
    rows: Vec<Row>,
}

impl Policy for Recorder<'_> {
    fn act(
        &mut self,
        env: &mut dyn StepBackend,
        next: &Decision,
        input: &mut StepInput,
    ) -> anyhow::Result<()> {
        let mut obs = next.obs.clone();
        let slots = env.state_view()?.1.slot.to_vec();
        let spec = env.spec();
        self.features.apply_all(spec, 0, &slots, &mut obs);
        let (opts, units) = self.agent.act(&obs, &next.prev_option, None, &mut self.rng);
        for i in 0..obs.len() {
            let a = self.head.to_physical(&self.sc, units[i], &obs[i]);
            input.options[i] = opts[i];
            input.actions[i] = a;
            let p = spec.params[i];
            let tour = spec.layouts.tour(p.layout_id);
            let [gx, gy] = airis::learn::features::next_gn(tour, [next.obs[i][6], next.obs[i][7]]);
            let clock = EnvInfo::of(spec, i, slots[i]).link_clock();
            self.rows.push(Row {
                raw: next.obs[i],
                env: [gx, gy, p.e_mmax, p.e_amax, clock],
                viewed: obs[i],
                prev: next.prev_option[i],
                returning: next.returning[i],
                option: if next.returning[i] { TERM } else { opts[i] },
                units: units[i],
                actions: a,
            });
        }
        Ok(())
    }
}

/// |Δ| / max(1, |host|), the worst one and where.
#[derive(Default)]
struct Worst {
    rel: f32,
    at: String,
}

impl Worst {
    fn see(&mut self, what: &str, row: usize, host: f32, gpu: f32) {
        let r = (gpu - host).abs() / host.abs().max(1.0);
        if r > self.rel || !r.is_finite() {
            self.rel = if r.is_finite() { r } else { f32::INFINITY };
            self.at = format!("{what} row {row}: host {host} gpu {gpu}");
        }
    }
}

/// The host network `file` of `dir` as a dfdx forward of the viewed observations.
fn host_head(dir: &Path, file: &str, viewed: &[[f32; OBS_DIM]]) -> Vec<[f32; 3]> {
    let dev = Dev::default();
    let mut net: OptionNet<128> = dev.build_module::<Mlp<OBS_DIM, 128, 3>, f32>();
    net.load_file(&dir.join(format!("{file}.safetensors")))
        .unwrap();
    rows(&net.forward(batch::<OBS_DIM>(&dev, viewed.as_flattened())))
}

/// Velocity (vx, vy) of a speed and heading in units of v_max: headings are compared through
/// it, since a heading is ill-conditioned where the speed is near 0, and on the scale of the
/// action's range, as the actor outputs are.
fn velocity(v: f32, az: f32, v_max: f32) -> [f32; 2] {
    [v / v_max * az.cos(), v / v_max * az.sin()]
}

/// Decision parity of one checkpoint on every `every`-th decision of a host rollout over `envs`
/// envs; `lp` is (re)loaded with its networks. Returns (rows, ties, mismatches at ties).
fn decisions_match(
    run: &str,
    envs: usize,
    every: usize,
    lp: &mut Option<(GpuBackend, LearnedPolicy)>,
) -> (usize, usize, usize) {
    let dir = checkpoint(run);
    let (mut agent, algo, cfg) = host_agent(&dir);
    assert_eq!(
        cfg.train.hidden, 128,
        "{run}: the host nets here are 128 wide"
    );
    let spec = varied_spec(&cfg, envs, 3);
    let mut env = CpuBackend::new(spec.clone());
    let mut rec = Recorder {
        agent: agent.as_mut(),
        features: Features::of(&cfg.train),
        head: ActionHead::of(&cfg.train),
        sc: spec.scenario,
        rng: Pcg32::for_env(0, 0),
        rows: Vec::new(),
    };
    FirstEpisodes::start(&mut env, &[], None)
        .unwrap()
        .run(&mut env, &mut rec)
        .unwrap();
    let rows_: Vec<Row> = rec.rows.into_iter().step_by(every).collect();

    let nets = LearnedNets::from_checkpoint(&dir).unwrap().0;
    match lp {
        Some((g, p)) => p.reload(g, &nets).unwrap(),
        None => {
            let g = GpuBackend::new(spec.clone(), AdapterChoice::Any).unwrap();
            let p = LearnedPolicy::new(&g, &nets).unwrap();
            *lp = Some((g, p));
        }
    }
    let (g, lp) = lp.as_ref().unwrap();
    let raw: Vec<_> = rows_.iter().map(|r| r.raw).collect();
    let prev: Vec<_> = rows_.iter().map(|r| r.prev).collect();
    let ret: Vec<_> = rows_.iter().map(|r| r.returning).collect();
    let envs: Vec<_> = rows_.iter().map(|r| r.env).collect();
    let got: Vec<Probe> = lp.probe(g, &raw, &envs, &prev, &ret).unwrap();
    assert_eq!(got.len(), rows_.len());

    let viewed: Vec<_> = rows_.iter().map(|r| r.viewed).collect();
    let hier = algo.hierarchical();
    let (q, beta) = if hier {
        let logits = host_head(&dir, "beta", &viewed);
        let b = logits
            .iter()
            .map(|l| l.map(|z| 1.0 / (1.0 + (-z).exp())))
            .collect();
        (host_head(&dir, "q_omega", &viewed), b)
    } else {
        (Vec::new(), Vec::new())
    };
    let frac = (cfg.scenario.e_th / Features::energy_units(&cfg)[0]) as f32;
    let masked = algo != Algo::MaddpocNm;
    let (mut wu, mut wa, mut wq, mut wb) = (
        Worst::default(),
        Worst::default(),
        Worst::default(),
        Worst::default(),
    );
    let (mut ties, mut tie_flips, mut flips) = (0, 0, Vec::new());
    for (i, (h, d)) in rows_.iter().zip(&got).enumerate() {
        for k in 0..ACT_DIM {
            wu.see(&format!("u[{k}]"), i, h.units[k], d.units[k]);
        }
        // Speeds and p_t directly, headings through the velocities.
        for k in [0, 2, 3] {
            wa.see(&format!("a[{k}]"), i, h.actions[k], d.actions[k]);
        }
        for (k, j) in [(0, 1), (3, 4)] {
            let (vh, vg) = (
                velocity(h.actions[k], h.actions[j], spec.scenario.v_max),
                velocity(d.actions[k], d.actions[j], spec.scenario.v_max),
            );
            for c in 0..2 {
                wa.see(&format!("velocity {k}.{c}"), i, vh[c], vg[c]);
            }
        }
        if hier {
            for k in 0..3 {
                wq.see(&format!("q[{k}]"), i, q[i][k], d.q[k]);
                wb.see(&format!("beta[{k}]"), i, beta[i][k], d.beta[k]);
            }
        }
        // The host's deciding comparison: β against ½, then the two best allowed Q_Ω.
        let tie = hier && !h.returning && {
            let p = h.prev.min(TERM) as usize;
            let beta_tie = h.prev != TERM && (beta[i][p] - 0.5).abs() <= TIE;
            let n = if !masked || h.viewed[8] <= frac { 3 } else { 2 };
            let mut qs: Vec<f32> = q[i][..n].to_vec();
            qs.sort_by(|a, b| b.total_cmp(a));
            let q_tie = (qs[0] - qs[1]).abs() <= TIE * qs[0].abs().max(1.0);
            beta_tie || q_tie
        };
        ties += tie as usize;
        if h.option != d.option {
            if tie {
                tie_flips += 1;
            } else {
                flips.push(format!(
                    "row {i}: host {} gpu {} (q {:?} / {:?}, beta {:?} / {:?}, prev {})",
                    h.option,
                    d.option,
                    q.get(i),
                    d.q,
                    beta.get(i),
                    d.beta,
                    h.prev
                ));
            }
        }
    }
    println!(
        "{run} ({}): {} decisions; max |Δ|/max(1,|x|): u {:.2e} ({}), actions {:.2e} ({}), Q {:.2e}, β {:.2e}; ties within {TIE}: {ties}, of which options differ: {tie_flips}; other option mismatches: {}",
        algo.name(),
        rows_.len(),
        wu.rel,
        wu.at,
        wa.rel,
        wa.at,
        wq.rel,
        wb.rel,
        flips.len()
    );
    assert!(wu.rel <= TOL, "{run}: actor outputs: {}", wu.at);
    assert!(wa.rel <= TOL, "{run}: physical actions: {}", wa.at);
    assert!(wq.rel <= TOL, "{run}: Q_Ω: {}", wq.at);
    assert!(wb.rel <= TOL, "{run}: β: {}", wb.at);
    assert!(flips.is_empty(), "{run}: options differ: {flips:#?}");
    (rows_.len(), ties, tie_flips)
}

/// Every algorithm, head and feature set: the paper's polar head (maddpoc-s0), xy with offset
/// features, gn_frame with gn_offset for MADDPOC, MADDPOC-NM, DDPOC, OC and CT-MADDPG (P1), and
/// the `scenario`, `scenario_clock` and `scenario_frame` features of policies trained over a
/// scenario distribution.
#[test]
fn learned_decisions_match_the_dfdx_forward() {
    if !have_adapter() {
        return;
    }
    let runs = [
        "maddpoc-gn-s0",
        "maddpoc-s0",
        "maddpoc-xy-offset-s0",
        "maddpoc-nm-gn-s0",
        "ddpoc-gn-s0",
        "oc-gn-s0",
        "ct-maddpg-p1-gn-s0",
        "generalist/maddpoc-s1",
        "generalist-clock/maddpoc-s0",
        "generalist-parallel/maddpoc-s1",
        "generalist-frame/maddpoc-s1",
    ];
    let mut total = (0, 0, 0);
    let mut lp = None;
    for run in runs {
        let (n, t, f) = decisions_match(run, 8, 5, &mut lp);
        total = (total.0 + n, total.1 + t, total.2 + f);
    }
    println!(
        "all: {} decisions, {} ties within {TIE}, {} option mismatches (all at ties)",
        total.0, total.1, total.2
    );
}

/// The fused learned kernel slot by slot against the host rollout: before every slot the GPU
/// is given the host's state, runs one fused slot (observation, features, networks, options,
/// head, step, auto-reset), and its state must match the host's after the same slot (the CPU
/// step is the GPU step's reference in tests/gpu_parity.rs, so this checks the policy inside
/// the kernel with no drift carried between slots).
#[test]
fn fused_learned_slots_match_the_host_runner() {
    if !have_adapter() {
        return;
    }
    // gn_offset features, and the scenario features (next GN, energies in joules) of the
    // generalist, on envs of varied layouts, K and batteries; the last with the return guard
    // (its slots stopped inside the kernel as on the host: the flags hold `guarded`), and the
    // link clock of `scenario_clock` (the slot counter read in the kernel), and the next GN in
    // the linked GN's frame of `scenario_frame`.
    for run in [
        "maddpoc-gn-s0",
        "generalist/maddpoc-s1",
        "generalist-guard/maddpoc-s0",
        "generalist-clock/maddpoc-s0",
        "generalist-frame/maddpoc-s1",
    ] {
        fused_slots_match(run);
    }
}

fn fused_slots_match(run: &str) {
    let dir = checkpoint(run);
    let (mut agent, _, cfg) = host_agent(&dir);
    let n = 8;
    let spec = varied_spec(&cfg, n, 5);
    let mut cpu = CpuBackend::new(spec.clone());
    cpu.reset();
    let mut g = GpuBackend::new(spec.clone(), AdapterChoice::Any).unwrap();
    let lp = LearnedPolicy::new(&g, &LearnedNets::from_checkpoint(&dir).unwrap().0).unwrap();
    let mut rng = Pcg32::for_env(0, 0);
    let mut policy = AgentPolicy::greedy(agent.as_mut(), &mut rng, &cfg.train, &spec.scenario);
    let mut runner = Runner::new(&mut cpu, false)
        .unwrap()
        .with_view(&cpu, acting::view(Features::of(&cfg.train)));
    let (mut worst, mut at) = (0.0f32, String::new());
    let (mut slots, mut options, mut finished) = (0, [0usize; 3], 0);
    for slot in 0..400 {
        g.restore(&cpu.state().unwrap()).unwrap();
        lp.step_many(&mut g, 1, false).unwrap();
        let done = runner.step(&mut cpu, &mut policy).unwrap().out.done.clone();
        let (h, d) = (cpu.state().unwrap(), g.state().unwrap());
        for i in 0..n {
            assert_eq!(
                (h.prev_opt[i], h.slot[i], h.flags[i], h.charges[i]),
                (d.prev_opt[i], d.slot[i], d.flags[i], d.charges[i]),
                "slot {slot} env {i}: executed option, slot, flags, charges"
            );
            for (what, a, b) in [
                ("x_m", h.xm[i], d.xm[i]),
                ("y_m", h.ym[i], d.ym[i]),
                ("x_a", h.xa[i], d.xa[i]),
                ("y_a", h.ya[i], d.ya[i]),
                ("e_m", h.em[i], d.em[i]),
                ("e_a", h.ea[i], d.ea[i]),
                ("throughput", h.throughput[i], d.throughput[i]),
            ] {
                let r = (a - b).abs() / a.abs().max(1.0);
                if r > worst {
                    (worst, at) = (r, format!("slot {slot} env {i} {what}: host {a} gpu {b}"));
                }
            }
            options[h.prev_opt[i].min(2) as usize] += 1;
        }
        finished += done.iter().filter(|d| **d != 0).count();
        slots += 1;
    }
    println!(
        "{run}: {slots} slots × {n} envs, executed CHARGE/COMM/TERM {options:?}, {finished} episodes ended; worst state |Δ|/max(1,|x|) {worst:.2e} ({at})"
    );
    assert!(worst <= TOL, "{at}");
    assert!(
        options.iter().all(|c| *c > 0) && finished > 0,
        "{options:?} {finished}"
    );
}
