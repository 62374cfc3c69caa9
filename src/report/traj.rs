//! Trajectory figures (the paper's Fig. 10 and Fig. 11): both UAVs' paths over the area, the
//! GNs (numbered in link order) with their coverage discs, the station, the charging points with
//! the energy left after each charge, and the energy left at the end.

use super::plot::{render, H};
use crate::sweep::TrajectoryMeta;
use anyhow::{anyhow, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// The columns of `trajectory.csv` a figure needs.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajPoint {
    pub slot: u32,
    pub option: u32,
    pub xm: f64,
    pub ym: f64,
    pub xa: f64,
    pub ya: f64,
    pub em: f64,
    pub ea: f64,
}

/// Parses a `trajectory.csv` (columns found by name).
pub fn read_trajectory(path: &Path) -> Result<Vec<TrajPoint>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| anyhow!("{}: no column {name:?}", path.display()))
    };
    let idx = [
        col("slot")?,
        col("option")?,
        col("x_m")?,
        col("y_m")?,
        col("x_a")?,
        col("y_a")?,
        col("e_m")?,
        col("e_a")?,
    ];
    let mut out = Vec::new();
    for (n, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        let v = |i: usize| -> Result<f64> {
            cells
                .get(idx[i])
                .and_then(|c| c.trim().parse::<f64>().ok())
                .ok_or_else(|| anyhow!("{}: line {}: bad value", path.display(), n + 2))
        };
        out.push(TrajPoint {
            slot: v(0)? as u32,
            option: v(1)? as u32,
            xm: v(2)?,
            ym: v(3)?,
            xa: v(4)?,
            ya: v(5)?,
            em: v(6)?,
            ea: v(7)?,
        });
    }
    Ok(out)
}

/// A charging burst: where it happened and the energy after it.
#[derive(Clone, Debug, PartialEq)]
pub struct ChargeStop {
    pub x: f64,
    pub y: f64,
    pub slots: u32,
    pub em_after: f64,
    pub ea_after: f64,
}

/// Consecutive CHARGE slots (option 0) form one stop.
pub fn charge_stops(rows: &[TrajPoint]) -> Vec<ChargeStop> {
    let mut out: Vec<ChargeStop> = Vec::new();
    let mut prev_charge = false;
    for r in rows {
        let charge = r.option == 0;
        if charge {
            if prev_charge {
                let s = out.last_mut().expect("open stop");
                s.slots += 1;
                s.em_after = r.em;
                s.ea_after = r.ea;
                s.x = r.xm;
                s.y = r.ym;
            } else {
                out.push(ChargeStop {
                    x: r.xm,
                    y: r.ym,
                    slots: 1,
                    em_after: r.em,
                    ea_after: r.ea,
                });
            }
        }
        prev_charge = charge;
    }
    out
}

pub struct TrajFigure<'a> {
    pub title: String,
    pub meta: &'a TrajectoryMeta,
    pub rows: &'a [TrajPoint],
}

const MUAV: RGBColor = RGBColor(31, 119, 180);
const AUAV: RGBColor = RGBColor(44, 160, 44);
const CHARGE: RGBColor = RGBColor(214, 39, 40);

fn e<E: std::fmt::Debug>(x: E) -> anyhow::Error {
    anyhow!("drawing: {x:?}")
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &TrajFigure<'_>) -> Result<()> {
    root.fill(&WHITE).map_err(e)?;
    let m = f.meta;
    // Square map on the left, notes on the right.
    let (map, notes) = root.split_horizontally(H);
    let mut chart = ChartBuilder::on(&map)
        .caption(&f.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(44)
        .y_label_area_size(54)
        .build_cartesian_2d(
            m.x_range[0] as f64..m.x_range[1] as f64,
            m.y_range[0] as f64..m.y_range[1] as f64,
        )
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .axis_desc_style(("sans-serif", 16))
        .label_style(("sans-serif", 13))
        .x_labels(11)
        .y_labels(11)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .max_light_lines(0)
        .bold_line_style(RGBColor(232, 232, 232))
        .draw()
        .map_err(e)?;
    // Coverage discs (radius l_min) and GNs in link order.
    let steps = 72;
    for g in &m.gns {
        let ring: Vec<(f64, f64)> = (0..=steps)
            .map(|i| {
                let a = i as f64 / steps as f64 * std::f64::consts::TAU;
                (
                    g[0] as f64 + m.l_min as f64 * a.cos(),
                    g[1] as f64 + m.l_min as f64 * a.sin(),
                )
            })
            .collect();
        chart
            .draw_series(std::iter::once(PathElement::new(
                ring,
                RGBColor(200, 200, 200),
            )))
            .map_err(e)?;
    }
    chart
        .draw_series(
            m.gns
                .iter()
                .map(|g| TriangleMarker::new((g[0] as f64, g[1] as f64), 7, BLACK.filled())),
        )
        .map_err(e)?
        .label("GN (link order)")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLACK.filled()));
    chart
        .draw_series(m.gns.iter().enumerate().map(|(i, g)| {
            Text::new(
                format!("{}", i + 1),
                (g[0] as f64 + 3.0, g[1] as f64 + 3.0),
                ("sans-serif", 14),
            )
        }))
        .map_err(e)?;
    let st = (m.station[0] as f64, m.station[1] as f64);
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(st.0 - 3.5, st.1 - 3.5), (st.0 + 3.5, st.1 + 3.5)],
            RGBColor(255, 127, 14).filled(),
        )))
        .map_err(e)?
        .label("station l_C")
        .legend(|(x, y)| {
            Rectangle::new(
                [(x + 4, y - 5), (x + 14, y + 5)],
                RGBColor(255, 127, 14).filled(),
            )
        });
    // Paths start at the station.
    let mut pm = vec![st];
    pm.extend(f.rows.iter().map(|r| (r.xm, r.ym)));
    let mut pa = vec![st];
    pa.extend(f.rows.iter().map(|r| (r.xa, r.ya)));
    // One element per segment: joined thick polylines get miter spikes where the path turns
    // back on itself (the heuristic's dithering at an exit point).
    let segments = |p: &[(f64, f64)], style: ShapeStyle| {
        p.windows(2)
            .map(move |w| PathElement::new(vec![w[0], w[1]], style))
            .collect::<Vec<_>>()
    };
    let a_style = AUAV.mix(0.75).stroke_width(5);
    chart
        .draw_series(segments(&pa, a_style))
        .map_err(e)?
        .label("AUAV (IRS)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], a_style));
    chart
        .draw_series(segments(&pm, MUAV.stroke_width(2)))
        .map_err(e)?
        .label("MUAV")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], MUAV.stroke_width(2)));
    let stops = charge_stops(f.rows);
    if !stops.is_empty() {
        chart
            .draw_series(
                stops
                    .iter()
                    .map(|s| Circle::new((s.x, s.y), 7, CHARGE.stroke_width(3))),
            )
            .map_err(e)?
            .label("charging point")
            .legend(|(x, y)| Circle::new((x + 10, y), 6, CHARGE.stroke_width(3)));
        chart
            .draw_series(stops.iter().enumerate().map(|(i, s)| {
                Text::new(
                    format!("C{}", i + 1),
                    (s.x + 4.0, s.y - 4.0),
                    ("sans-serif", 14).into_font().color(&CHARGE),
                )
            }))
            .map_err(e)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()
        .map_err(e)?;

    // Notes: leftover energy at every charging point and at the end.
    let font = ("sans-serif", 15).into_font();
    let mut y = 40;
    let line = |s: String, color: RGBColor, y: &mut i32| -> Result<()> {
        notes
            .draw(&Text::new(s, (8, *y), font.clone().color(&color)))
            .map_err(e)?;
        *y += 22;
        Ok(())
    };
    line(
        format!("E_Mmax {} J, E_Amax {} J", m.e_mmax, m.e_amax),
        BLACK,
        &mut y,
    )?;
    line(format!("{} ({})", m.algorithm, m.scenario), BLACK, &mut y)?;
    y += 10;
    if stops.is_empty() {
        line("no charging".into(), BLACK, &mut y)?;
    } else {
        line("energy left after charging:".into(), BLACK, &mut y)?;
        for (i, s) in stops.iter().enumerate() {
            line(
                format!(
                    "C{} ({} slot{}): E_M {:.0} J, E_A {:.0} J",
                    i + 1,
                    s.slots,
                    if s.slots == 1 { "" } else { "s" },
                    s.em_after,
                    s.ea_after
                ),
                CHARGE,
                &mut y,
            )?;
        }
    }
    y += 10;
    if let Some(last) = f.rows.last() {
        line(
            format!("end, slot N_tau = {}:", last.slot + 1),
            BLACK,
            &mut y,
        )?;
        line(
            format!("E_M {:.0} J ({:.2}%)", last.em, 100.0 * last.em / m.e_mmax),
            MUAV,
            &mut y,
        )?;
        line(
            format!("E_A {:.0} J ({:.2}%)", last.ea, 100.0 * last.ea / m.e_amax),
            AUAV,
            &mut y,
        )?;
        let n_charge = f.rows.iter().filter(|r| r.option == 0).count();
        let n_term = f.rows.iter().filter(|r| r.option == 2).count();
        y += 10;
        line(
            format!(
                "{} COMM, {} CHARGE, {} return slots",
                f.rows.len() - n_charge - n_term,
                n_charge,
                n_term
            ),
            BLACK,
            &mut y,
        )?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Writes `base.svg` and `base.png`.
pub fn trajectory_figure(base: &Path, f: &TrajFigure<'_>) -> Result<()> {
    render(base, (H + 380, H), |r| draw(r, f), |r| draw(r, f))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(option: u32, x: f64, em: f64) -> TrajPoint {
        TrajPoint {
            slot: 0,
            option,
            xm: x,
            ym: 0.0,
            xa: x,
            ya: 0.0,
            em,
            ea: 0.0,
        }
    }

    #[test]
    fn consecutive_charge_slots_are_one_stop() {
        let rows = [
            p(1, 0.0, 10.0),
            p(0, 1.0, 9.0),
            p(0, 1.0, 8.0),
            p(1, 2.0, 7.0),
            p(0, 3.0, 6.0),
            p(2, 4.0, 5.0),
        ];
        let s = charge_stops(&rows);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].slots, s[0].em_after), (2, 8.0));
        assert_eq!((s[1].slots, s[1].x), (1, 3.0));
    }
}
