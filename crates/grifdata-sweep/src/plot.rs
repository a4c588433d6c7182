//! `sweep.png`: retrieval accuracy against annotations, one line per variant with error bars
//! over seeds, chance level, and the paper's four points for reference.

use std::path::Path;

use plotters::prelude::*;

use crate::report::PAPER;
use crate::{Result, Summary, SweepError, Variant};

/// Draws the plot.
#[allow(clippy::too_many_lines, reason = "one chart, drawn series by series")]
pub fn plot(s: &Summary, path: &Path) -> Result<()> {
    grifdata_rollout::register_font();
    let err = |e: String| SweepError::Plot {
        path: path.to_path_buf(),
        message: e,
    };
    let root = BitMapBackend::new(path, (960, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let budgets: Vec<u64> = s
        .cells
        .keys()
        .map(|k| k.1)
        .chain(PAPER.iter().map(|p| p.0))
        .collect();
    // Axis ends on 1-2-5 values, so that the labelled ticks fall inside the range.
    let lo = nice_below(budgets.iter().copied().min().unwrap_or(1).max(1) as f64 * 0.9);
    let hi = nice_above(budgets.iter().copied().max().unwrap_or(10) as f64 * 1.1);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Held-out retrieval vs. number of annotations",
            ("sans-serif", 26),
        )
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (lo..hi).log_scale().with_key_points(log_ticks(lo, hi)),
            0.0f64..100.0,
        )
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("labeled training episodes (annotations, log scale)")
        .y_desc("top-5 text→transition retrieval, batch 256 (%)")
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 15))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let colors = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
    ];
    let variants: Vec<Variant> = {
        let mut v: Vec<Variant> = s.cells.keys().map(|k| k.0).collect();
        v.dedup();
        v
    };
    for (i, v) in variants.iter().enumerate() {
        let color = colors[i % colors.len()];
        let points: Vec<(f64, f64, f64)> = s
            .cells
            .iter()
            .filter(|(k, _)| k.0 == *v)
            .filter_map(|(k, m)| {
                m.get("t2v_top5_256")
                    .map(|x| (k.1 as f64, 100.0 * x.mean, 100.0 * x.std))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.0, p.1)),
                color.stroke_width(3),
            ))
            .map_err(|e| err(e.to_string()))?
            .label(format!("{} (this run, {})", v.label(), seeds_phrase(s, *v)))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
            });
        chart
            .draw_series(
                points
                    .iter()
                    .map(|p| Circle::new((p.0, p.1), 5, color.filled())),
            )
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series(points.iter().map(|p| {
                ErrorBar::new_vertical(
                    p.0,
                    (p.1 - p.2).max(0.0),
                    p.1,
                    (p.1 + p.2).min(100.0),
                    color.stroke_width(2),
                    10,
                )
            }))
            .map_err(|e| err(e.to_string()))?;
    }
    let chance: Vec<(f64, f64)> = s
        .cells
        .iter()
        .filter(|(k, _)| k.0 == variants[0])
        .filter_map(|(k, m)| {
            m.get("chance_top5_256")
                .map(|x| (k.1 as f64, 100.0 * x.mean))
        })
        .collect();
    let gray = RGBColor(120, 120, 120);
    chart
        .draw_series(LineSeries::new(chance, gray.stroke_width(2)))
        .map_err(|e| err(e.to_string()))?
        .label("chance")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], gray.stroke_width(2)));
    let paper: Vec<(f64, f64)> = PAPER
        .iter()
        .rev()
        .map(|(b, v)| (*b as f64, 100.0 * v))
        .collect();
    let black = RGBColor(0, 0, 0);
    chart
        .draw_series(
            paper
                .iter()
                .map(|p| TriangleMarker::new(*p, 8, black.filled())),
        )
        .map_err(|e| err(e.to_string()))?
        .label("paper (GRIF + CLIP, BridgeData, 54k trajectories)")
        .legend(move |(x, y)| TriangleMarker::new((x + 12, y), 6, black.filled()));
    chart
        .draw_series(LineSeries::new(paper, black.stroke_width(1)))
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// Draws `policy.png`: closed-loop success against annotations, one line per
/// instruction-following method with its 95% interval as a band, and the GCBC, expert and
/// random levels as horizontal reference lines.
#[allow(clippy::too_many_lines, reason = "one chart, drawn series by series")]
pub fn plot_policy(s: &crate::policy::PolicySweep, path: &Path) -> Result<()> {
    use grifdata_train::bc::PolicyMethod;
    grifdata_rollout::register_font();
    let err = |e: String| SweepError::Plot {
        path: path.to_path_buf(),
        message: e,
    };
    let root = BitMapBackend::new(path, (960, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let budgets: Vec<u64> = s.cells.iter().map(|c| c.budget).collect();
    let lo = nice_below(budgets.iter().copied().min().unwrap_or(1).max(1) as f64 * 0.9);
    let hi = nice_above(budgets.iter().copied().max().unwrap_or(10) as f64 * 1.1);
    let y_top = success_axis_top(s);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Closed-loop success vs. number of annotations",
            ("sans-serif", 26),
        )
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (lo..hi).log_scale().with_key_points(log_ticks(lo, hi)),
            0.0f64..y_top,
        )
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("labeled training episodes (annotations, log scale)")
        .y_desc(format!(
            "task success, {} rollouts per point (%)",
            s.episodes
        ))
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 15))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let colors = [RGBColor(31, 119, 180), RGBColor(214, 39, 40)];
    let methods = s.language_methods();
    for (i, m) in methods.iter().enumerate() {
        let color = colors[i % colors.len()];
        let mut points: Vec<(f64, f64, f64, f64)> = Vec::new();
        let mut bs: Vec<u64> = s
            .cells
            .iter()
            .filter(|c| c.method == *m)
            .map(|c| c.budget)
            .collect();
        bs.sort_unstable();
        bs.dedup();
        for b in bs {
            if let Some(r) = crate::policy::pooled(s, *m, b) {
                points.push((b as f64, 100.0 * r.rate, 100.0 * r.low, 100.0 * r.high));
            }
        }
        let band: Vec<(f64, f64)> = points
            .iter()
            .map(|p| (p.0, p.3))
            .chain(points.iter().rev().map(|p| (p.0, p.2)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.15).filled(),
            )))
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.0, p.1)),
                color.stroke_width(3),
            ))
            .map_err(|e| err(e.to_string()))?
            .label(format!("{} (95% interval shaded)", m.name().to_uppercase()))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
            });
        chart
            .draw_series(
                points
                    .iter()
                    .map(|p| Circle::new((p.0, p.1), 5, color.filled())),
            )
            .map_err(|e| err(e.to_string()))?;
    }
    let gcbc = s.cells.iter().find(|c| c.method == PolicyMethod::Gcbc);
    let levels = [
        ("scripted expert", Some(s.expert.rate), RGBColor(0, 0, 0)),
        (
            "GCBC (told the goal by image)",
            gcbc.map(|c| c.success.rate),
            RGBColor(44, 160, 44),
        ),
        (
            "random actions",
            Some(s.random.rate),
            RGBColor(120, 120, 120),
        ),
    ];
    for (name, level, color) in levels {
        let Some(v) = level else { continue };
        // A level above the axis (the expert's, when learned policies are far below it) is
        // drawn at the top edge and says so in the legend.
        let above = 100.0 * v > y_top;
        let y = (100.0 * v).min(y_top);
        chart
            .draw_series(LineSeries::new([(lo, y), (hi, y)], color.stroke_width(2)))
            .map_err(|e| err(e.to_string()))?
            .label(format!(
                "{name}: {:.1}%{}",
                100.0 * v,
                if above { " (above the axis)" } else { "" }
            ))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// The success axis's top, in percent: 100 when any learned policy's interval reaches past
/// a third of it, else the 1-2-5 value above 1.5 times the highest interval, GCBC or random
/// level (at least 10), so that policies near the floor are not drawn as one flat line.
fn success_axis_top(s: &crate::policy::PolicySweep) -> f64 {
    let highest = s
        .cells
        .iter()
        .map(|c| {
            if c.method == grifdata_train::bc::PolicyMethod::Gcbc {
                c.success.rate
            } else {
                c.success.high
            }
        })
        .chain([s.random.rate])
        .fold(0.0f64, f64::max)
        * 100.0;
    if highest > 100.0 / 3.0 {
        100.0
    } else {
        nice_above((highest * 1.5).max(10.0)).min(100.0)
    }
}

/// The 1-2-5 values from `lo` to `hi`: the labelled ticks of the log axis.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let mut ticks = Vec::new();
    let mut p = 10f64.powf(lo.log10().floor());
    while p <= hi {
        for m in [1.0, 2.0, 5.0] {
            let v = m * p;
            if v >= lo * 0.999 && v <= hi * 1.001 {
                ticks.push(v);
            }
        }
        p *= 10.0;
    }
    ticks
}

/// The largest 1, 2 or 5 times a power of ten at or below `x`.
fn nice_below(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    [5.0, 2.0, 1.0]
        .iter()
        .map(|m| m * p)
        .find(|v| *v <= x)
        .unwrap_or(p)
}

/// The smallest 1, 2 or 5 times a power of ten at or above `x`.
fn nice_above(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|v| *v >= x)
        .unwrap_or(10.0 * p)
}

/// What a variant's points are: "1 seed" (no spread to show) or "mean ± std over N seeds"
/// (the fewest seeds any of its cells has).
fn seeds_phrase(s: &Summary, variant: Variant) -> String {
    let seeds = s
        .cells
        .iter()
        .filter(|(k, _)| k.0 == variant)
        .filter_map(|(_, m)| m.get("t2v_top5_256").map(|x| x.n))
        .min()
        .unwrap_or(0);
    if seeds <= 1 {
        "1 seed, no error bars".to_owned()
    } else {
        format!("mean ± std over {seeds} seeds")
    }
}

#[cfg(test)]
#[allow(
    clippy::float_cmp,
    reason = "1-2-5 values are exact in binary floating point"
)]
mod tests {
    #[test]
    fn the_success_axis_shows_policies_near_the_floor_and_all_of_a_strong_one() {
        use grifdata_rollout::Rate;
        use grifdata_train::bc::PolicyMethod;
        let cell = |method, successes| crate::policy::PolicyCell {
            method,
            budget: 50,
            seed: 0,
            success: Rate::new(successes, 200),
            final_goal_loss: None,
            final_language_loss: None,
            wall_s: 0.0,
            failures: std::collections::BTreeMap::new(),
            oracle_goal: None,
            oracle_goal_failures: None,
        };
        let mut s = crate::policy::PolicySweep {
            cells: vec![
                cell(PolicyMethod::Grif, 8),
                cell(PolicyMethod::Lcbc, 12),
                cell(PolicyMethod::Gcbc, 3),
            ],
            expert: Rate::new(200, 200),
            random: Rate::new(1, 200),
            episodes: 200,
        };
        // LCBC's 6% has an upper end of 10.2%: 1.5 times that is 15.3, so the axis ends at 20.
        assert_eq!(super::success_axis_top(&s), 20.0);
        s.cells[0].success = Rate::new(90, 200);
        assert_eq!(super::success_axis_top(&s), 100.0);
    }

    #[test]
    fn axis_ends_are_one_two_five() {
        assert_eq!(super::nice_below(360.0), 200.0);
        assert_eq!(super::nice_below(90.0), 50.0);
        assert_eq!(super::nice_above(7700.0), 10000.0);
        assert_eq!(super::nice_above(1100.0), 2000.0);
    }

    #[test]
    fn log_ticks_are_one_two_five_inside_the_range() {
        assert_eq!(
            super::log_ticks(200.0, 10000.0),
            [200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0]
        );
    }

    #[test]
    fn the_legend_says_how_many_seeds() {
        use crate::Variant;
        use crate::report::MeanStd;
        let cell = |n| {
            std::collections::BTreeMap::from([(
                "t2v_top5_256",
                MeanStd {
                    mean: 0.5,
                    std: 0.0,
                    n,
                },
            )])
        };
        let mut s = crate::Summary::default();
        s.cells.insert((Variant::Grif, 400), cell(1));
        assert_eq!(
            super::seeds_phrase(&s, Variant::Grif),
            "1 seed, no error bars"
        );
        s.cells.insert((Variant::Grif, 400), cell(3));
        s.cells.insert((Variant::Grif, 800), cell(3));
        assert_eq!(
            super::seeds_phrase(&s, Variant::Grif),
            "mean ± std over 3 seeds"
        );
    }
}
