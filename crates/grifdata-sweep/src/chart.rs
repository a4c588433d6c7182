//! The chart both sweep plots draw (`sweep.png` and `policy.png`): a log-scale budget axis
//! with labelled 1-2-5 ticks, one line per method with its spread (error bars or a shaded
//! band), thin reference lines, and the legend, in the rollout crate's embedded font.

use std::path::Path;

use plotters::prelude::*;

use crate::{Result, SweepError};

/// How a series shows the spread of its points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Spread {
    /// A vertical error bar at each point.
    Bars,
    /// A shaded band between the lower and upper ends.
    Band,
}

/// One method's line: its points as `(budget, value, lower end, upper end)`.
pub(crate) struct Series {
    /// Legend text.
    pub label: String,
    /// Line, marker and spread colour.
    pub colour: RGBColor,
    /// Points in budget order.
    pub points: Vec<(f64, f64, f64, f64)>,
    /// How the spread is drawn.
    pub spread: Spread,
}

/// A thin reference line (chance, a baseline's level, published numbers), drawn after the
/// series.
pub(crate) struct Reference {
    /// Legend text.
    pub label: String,
    /// Colour.
    pub colour: RGBColor,
    /// The line's points.
    pub points: Vec<(f64, f64)>,
    /// Line width in pixels.
    pub width: u32,
    /// Mark each point with a triangle (the legend shows the triangle, not the line).
    pub marked: bool,
}

/// What the chart says around its series.
pub(crate) struct Chart<'a> {
    /// Title above the chart.
    pub caption: &'a str,
    /// The budget axis's ends ([`log_axis`]).
    pub x: (f64, f64),
    /// The value axis's top (it starts at 0).
    pub y_top: f64,
    /// The value axis's description.
    pub y_desc: String,
}

/// A plotters error as the sweep's, naming the image.
fn failed<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> SweepError + '_ {
    move |e| SweepError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Draws `chart` with `series`, then `references`, to the PNG at `path`.
pub(crate) fn draw_chart(
    path: &Path,
    chart: &Chart<'_>,
    series: &[Series],
    references: &[Reference],
) -> Result<()> {
    grifdata_rollout::register_font();
    let root = BitMapBackend::new(path, (960, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(failed(path))?;
    let (lo, hi) = chart.x;
    let mut c = ChartBuilder::on(&root)
        .caption(chart.caption, ("sans-serif", 26))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (lo..hi).log_scale().with_key_points(log_ticks(lo, hi)),
            0.0f64..chart.y_top,
        )
        .map_err(failed(path))?;
    c.configure_mesh()
        .x_desc("labeled training episodes (annotations, log scale)")
        .y_desc(chart.y_desc.as_str())
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 15))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()
        .map_err(failed(path))?;
    for s in series {
        let colour = s.colour;
        if s.spread == Spread::Band {
            let band: Vec<(f64, f64)> = s
                .points
                .iter()
                .map(|p| (p.0, p.3))
                .chain(s.points.iter().rev().map(|p| (p.0, p.2)))
                .collect();
            c.draw_series(std::iter::once(Polygon::new(
                band,
                colour.mix(0.15).filled(),
            )))
            .map_err(failed(path))?;
        }
        c.draw_series(LineSeries::new(
            s.points.iter().map(|p| (p.0, p.1)),
            colour.stroke_width(3),
        ))
        .map_err(failed(path))?
        .label(s.label.as_str())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3)));
        c.draw_series(
            s.points
                .iter()
                .map(|p| Circle::new((p.0, p.1), 5, colour.filled())),
        )
        .map_err(failed(path))?;
        if s.spread == Spread::Bars {
            c.draw_series(
                s.points.iter().map(|p| {
                    ErrorBar::new_vertical(p.0, p.2, p.1, p.3, colour.stroke_width(2), 10)
                }),
            )
            .map_err(failed(path))?;
        }
    }
    for r in references {
        let colour = r.colour;
        let width = r.width;
        if r.marked {
            c.draw_series(
                r.points
                    .iter()
                    .map(|p| TriangleMarker::new(*p, 8, colour.filled())),
            )
            .map_err(failed(path))?
            .label(r.label.as_str())
            .legend(move |(x, y)| TriangleMarker::new((x + 12, y), 6, colour.filled()));
            c.draw_series(LineSeries::new(
                r.points.iter().copied(),
                colour.stroke_width(width),
            ))
            .map_err(failed(path))?;
        } else {
            c.draw_series(LineSeries::new(
                r.points.iter().copied(),
                colour.stroke_width(width),
            ))
            .map_err(failed(path))?
            .label(r.label.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(width))
            });
        }
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(failed(path))?;
    root.present().map_err(failed(path))?;
    Ok(())
}

/// The budget axis's ends for `budgets`: 1-2-5 values just outside the smallest and the
/// largest, so that the labelled ticks fall inside the range.
pub(crate) fn log_axis(budgets: impl IntoIterator<Item = u64> + Clone) -> (f64, f64) {
    let lo = nice_below(budgets.clone().into_iter().min().unwrap_or(1).max(1) as f64 * 0.9);
    let hi = nice_above(budgets.into_iter().max().unwrap_or(10) as f64 * 1.1);
    (lo, hi)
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
pub(crate) fn nice_above(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|v| *v >= x)
        .unwrap_or(10.0 * p)
}

#[cfg(test)]
#[allow(
    clippy::float_cmp,
    reason = "1-2-5 values are exact in binary floating point"
)]
mod tests {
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
}
