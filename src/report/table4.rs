//! Table 4: the paper's published rows (reference data) and `table4_markdown`, which puts ours
//! and the throughput upper bound next to them at each of the paper's energy points.

use super::rows::{Located, Recipe};
use std::fmt::Write as _;

/// One row of the paper's Table 4 (MADDPOC, P2, the paper's unpublished GN layout).
pub struct PaperRow {
    pub index: u32,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub n_tau: u32,
    pub charges: &'static str,
    pub e_m: &'static str,
    pub e_a: &'static str,
    pub throughput: f64,
    pub ee: f64,
}

macro_rules! paper {
    ($($i:expr, $em:expr, $ea:expr, $n:expr, $c:expr, $m:expr, $a:expr, $t:expr, $ee:expr;)*) => {
        &[$(PaperRow { index: $i, e_mmax: $em, e_amax: $ea, n_tau: $n, charges: $c, e_m: $m,
            e_a: $a, throughput: $t, ee: $ee }),*]
    };
}

/// Reference data: the paper's published Table 4 (MADDPOC), transcribed from maddpoc.tex.
pub const PAPER_TABLE4: &[PaperRow] = paper! {
    1, 30000.0, 15000.0, 270, "2", "5.05%", "<1%", 3563.0, 0.0792;
    2, 32500.0, 15000.0, 291, "3", "<1%", "15.03%", 3762.0, 0.0792;
    3, 35000.0, 15000.0, 316, "3", "<1%", "1.2%", 4263.0, 0.0853;
    4, 37500.0, 15000.0, 317, "3", "7.39%", "1.40%", 4187.0, 0.0798;
    4, 37500.0, 15000.0, 318, "4", "<1%", "17.37%", 4151.0, 0.0791;
    5, 40000.0, 15000.0, 340, "4", "<1%", "8.57%", 4449.0, 0.0809;
    6, 42500.0, 15000.0, 358, "4", "3.67%", "2.31%", 4620.0, 0.0803;
    7, 45000.0, 15000.0, 368, "5", "1.25%", "13.53%", 4773.0, 0.0796;
    8, 45000.0, 12500.0, 365, "5", "<1%", "<1%", 4725.0, 0.0822;
    9, 45000.0, 10000.0, 343, "5", "5.80%", "<1%", 4439.0, 0.0807;
    10, 45000.0, 7500.0, 338, "6", "<1%", "12.76%", 4389.0, 0.0836;
    11, 45000.0, 5000.0, 187, "10-13", "\\", "\\", 2299.0, 0.0460;
};

fn pct(v: f64) -> String {
    if v < 1.0 {
        format!("{v:.2}% (<1%)")
    } else {
        format!("{v:.2}%")
    }
}

/// Table 4 as Markdown: for each of the paper's energy points, the paper's row and ours (P2,
/// base layout) for every algorithm that ran there.
pub fn table4_markdown(rows: &[Located]) -> String {
    let mut s = String::new();
    s.push_str(
        "| # | E_Mmax (J) | E_Amax (J) | source | N_tau | charging count | E_M[N_tau] | E_A[N_tau] | \
         throughput (bit/Hz) | energy efficiency (bit/Hz/J) | crashed |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut done: Vec<(f64, f64)> = Vec::new();
    for p in PAPER_TABLE4 {
        let _ = writeln!(
            s,
            "| {} | {} | {} | **paper** (MADDPOC) | {} | {} | {} | {} | {} | {:.4} | |",
            p.index, p.e_mmax, p.e_amax, p.n_tau, p.charges, p.e_m, p.e_a, p.throughput, p.ee
        );
        let e = (p.e_mmax, p.e_amax);
        if done.contains(&e) {
            continue;
        }
        done.push(e);
        // No policy can do better on the canonical layout (src/bound.rs).
        let mut cfg = crate::config::Config::default_paper();
        (cfg.scenario.e_mmax, cfg.scenario.e_amax) = (p.e_mmax, p.e_amax);
        let b = crate::bound::throughput_bound(&cfg);
        let _ = writeln!(
            s,
            "| {} | {} | {} | upper bound (`airis bound`) | {} | {} | | | **{:.0}** | {:.4} | |",
            p.index,
            p.e_mmax,
            p.e_amax,
            b.slots,
            b.charges,
            b.throughput,
            b.throughput / (p.e_mmax + p.e_amax)
        );
        for (r, recipe, flown, name) in rows
            .iter()
            .map(|r| (&r.row, r.recipe, r.flown.as_str(), r.name.as_str()))
            .filter(|(r, _, _, _)| {
                r.scenario == "P2" && r.layout == "base" && (r.e_mmax, r.e_amax) == e
            })
        {
            // A learner that flies other rules than the table's (CT-MADDPG: P1) says so.
            let rules = if flown == r.scenario {
                String::new()
            } else {
                format!(" ({flown} rules)")
            };
            let src = if matches!(recipe, Recipe::OnePolicy | Recipe::OnePolicyGuarded) {
                format!(
                    "ours: {}, **one policy** for every scenario{} ({}best/ of {} run{})",
                    r.algorithm,
                    if recipe == Recipe::OnePolicyGuarded {
                        ", return guard"
                    } else {
                        ""
                    },
                    // As the figures' labels: the recipe's folder where there is one.
                    if name.is_empty() {
                        String::new()
                    } else {
                        format!("`{name}`, ")
                    },
                    r.episodes,
                    if r.episodes == 1 { "" } else { "s" }
                )
            } else if r.episodes > 1 {
                format!("ours: {} (mean of {})", r.algorithm, r.episodes)
            } else if recipe == Recipe::Builtin {
                format!("ours: {}", r.algorithm)
            } else {
                format!("ours: {}{rules}, {}", r.algorithm, recipe.words())
            };
            let ints = r.episodes == 1;
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} | {:.4} | {} |",
                p.index,
                r.e_mmax,
                r.e_amax,
                src,
                if ints {
                    format!("{}", r.n_tau)
                } else {
                    format!("{:.1}", r.n_tau)
                },
                if ints {
                    format!("{}", r.charges)
                } else {
                    format!("{:.2}", r.charges)
                },
                pct(r.e_m_pct),
                pct(r.e_a_pct),
                r.throughput,
                r.energy_efficiency,
                if ints {
                    if r.crashed > 0.0 {
                        "yes".to_string()
                    } else {
                        "no".to_string()
                    }
                } else {
                    format!("{:.0}%", 100.0 * r.crashed)
                }
            );
        }
    }
    s.push_str(
        "\n\"paper\" rows are the published Table 4 of the paper (MADDPOC on its unpublished GN \
         layout), reference data; \"ours\" rows are measured by `airis sweep` on the canonical \
         layout of docs/MODEL.md §1.3 (charging scenario P2); \"upper bound\" rows are `airis bound` on that \
         layout (the slot and charge counts of its relaxed schedule). Energy efficiency = \
         throughput / (E_Mmax + E_Amax).\n",
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_table_is_consistent() {
        // EE = throughput / (E_Mmax + E_Amax), as MODEL.md §5 says the paper's column is.
        for p in PAPER_TABLE4 {
            let ee = p.throughput / (p.e_mmax + p.e_amax);
            assert!(
                (ee - p.ee).abs() < 6e-4,
                "row {}: {ee} vs {}",
                p.index,
                p.ee
            );
        }
        assert_eq!(PAPER_TABLE4.len(), 12);
    }
}
