//! `sweep.png`: retrieval accuracy against annotations, one line per variant with error bars
//! over seeds, chance level, and the paper's four points for reference.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::report::PAPER;
use crate::{Result, Summary, SweepError, Variant};

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Draws the plot.
#[allow(clippy::too_many_lines, reason = "one chart, drawn series by series")]
pub fn plot(s: &Summary, path: &Path) -> Result<()> {
    REGISTER.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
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
    let lo = budgets.iter().copied().min().unwrap_or(1).max(1) as f64 * 0.7;
    let hi = budgets.iter().copied().max().unwrap_or(10) as f64 * 1.4;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Held-out retrieval vs. number of annotations",
            ("sans-serif", 26),
        )
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0f64..100.0)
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
            .label(format!("{} (this run, mean ± std over seeds)", v.label()))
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
