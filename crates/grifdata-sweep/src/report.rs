//! Aggregation over seeds and the Markdown report.

use std::collections::BTreeMap;
use std::fmt::Write;

use grifdata_format::Dataset;

use crate::{CellResult, Variant};

/// The paper's annotation-budget ablation (appendix): top-5 text-to-image retrieval of GRIF
/// (CLIP towers, BridgeData-scale data) at 7k / 5k / 3k / 1k annotations.
pub const PAPER: [(u64, f64); 4] = [(7000, 0.86), (5000, 0.81), (3000, 0.73), (1000, 0.52)];

/// Mean and standard deviation over seeds of one metric.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one seed).
    pub std: f64,
    /// Seeds.
    pub n: usize,
}

fn mean_std(v: &[f64]) -> MeanStd {
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n.max(1) as f64;
    let std = if n > 1 {
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    MeanStd { mean, std, n }
}

/// Per (variant, budget): the metrics over seeds.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// `(variant, budget)` -> metric name -> mean/std.
    pub cells: BTreeMap<(Variant, u64), BTreeMap<&'static str, MeanStd>>,
    /// Held-out episodes every cell was evaluated on (one query each; 0 when unknown).
    pub heldout: u64,
}

impl Summary {
    /// Top-5 text->transition at batch 256 of one cell, over seeds.
    fn top5(&self, variant: Variant, budget: u64) -> Option<&MeanStd> {
        self.cells
            .get(&(variant, budget))
            .and_then(|m| m.get("t2v_top5_256"))
    }

    /// The standard error of one cell at accuracy `p` from the held-out count,
    /// `sqrt(p(1-p)/n)` (a fraction, as `p` is).
    fn standard_error(&self, p: f64) -> f64 {
        (p * (1.0 - p) / self.heldout as f64).sqrt()
    }
}

/// Metric names, in table order.
pub const METRICS: [&str; 8] = [
    "t2v_top5_256",
    "t2v_top1_256",
    "v2t_top5_256",
    "v2t_top1_256",
    "t2v_top5_64",
    "t2v_top1_64",
    "chance_top5_256",
    "chance_top5_64",
];

fn values(r: &CellResult) -> [f64; 8] {
    let (a, b) = (&r.metrics.retrieval_256, &r.metrics.retrieval_64);
    [
        a.text_to_transition_top5,
        a.text_to_transition_top1,
        a.transition_to_text_top5,
        a.transition_to_text_top1,
        b.text_to_transition_top5,
        b.text_to_transition_top1,
        a.chance_top5,
        b.chance_top5,
    ]
}

/// Aggregates results over seeds.
#[must_use]
pub fn summarize(results: &[CellResult]) -> Summary {
    let mut groups: BTreeMap<(Variant, u64), Vec<[f64; 8]>> = BTreeMap::new();
    for r in results {
        groups
            .entry((r.variant, r.budget))
            .or_default()
            .push(values(r));
    }
    let mut s = Summary {
        heldout: results.first().map_or(0, |r| r.metrics.heldout_episodes),
        ..Summary::default()
    };
    for (k, rows) in groups {
        let mut m = BTreeMap::new();
        for (i, name) in METRICS.iter().enumerate() {
            let v: Vec<f64> = rows.iter().map(|r| r[i]).collect();
            m.insert(*name, mean_std(&v));
        }
        s.cells.insert(k, m);
    }
    s
}

fn pct(m: &MeanStd) -> String {
    if m.n > 1 {
        format!("{:.1} ± {:.1}", 100.0 * m.mean, 100.0 * m.std)
    } else {
        format!("{:.1}", 100.0 * m.mean)
    }
}

/// The paper's top-5 at `budget`: exact (`true`) at one of its four budgets, interpolated
/// linearly in log(budget) between two of them (`false`), `None` outside 1,000-7,000.
#[must_use]
pub fn paper_at(budget: u64) -> Option<(f64, bool)> {
    let mut points = PAPER;
    points.sort_unstable_by_key(|p| p.0);
    if let Some(p) = points.iter().find(|p| p.0 == budget) {
        return Some((p.1, true));
    }
    points.windows(2).find_map(|w| {
        let ((b0, v0), (b1, v1)) = (w[0], w[1]);
        (b0 < budget && budget < b1).then(|| {
            let t = (budget as f64 / b0 as f64).ln() / (b1 as f64 / b0 as f64).ln();
            (v0 + t * (v1 - v0), false)
        })
    })
}

/// The table printed on stdout and in the report: one row per budget, top-5 text->transition
/// (batch 256) per variant, then GRIF's other metrics and chance.
#[must_use]
pub fn table_lines(s: &Summary) -> Vec<String> {
    let variants: Vec<Variant> = {
        let mut v: Vec<Variant> = s.cells.keys().map(|k| k.0).collect();
        v.dedup();
        v
    };
    let mut budgets: Vec<u64> = s.cells.keys().map(|k| k.1).collect();
    budgets.sort_unstable_by(|a, b| b.cmp(a));
    budgets.dedup();
    let mut header = String::from("| annotations |");
    let mut rule = String::from("|---:|");
    for v in &variants {
        let _ = write!(header, " {} top-5 t→v @256 (%) |", v.label());
        rule.push_str("---:|");
    }
    header.push_str(" GRIF top-1 t→v @256 | GRIF top-5 v→t @256 | GRIF top-5 t→v @64 | chance top-5 @256 | chance top-5 @64 | paper GRIF top-5 (%) |");
    rule.push_str("---:|---:|---:|---:|---:|---:|");
    let mut lines = vec![header, rule];
    for b in budgets {
        let mut line = format!("| {b} |");
        for v in &variants {
            let _ = write!(line, " {} |", s.top5(*v, b).map_or("–".into(), pct));
        }
        let g = s
            .cells
            .get(&(Variant::Grif, b))
            .or_else(|| s.cells.get(&(variants[0], b)));
        for name in [
            "t2v_top1_256",
            "v2t_top5_256",
            "t2v_top5_64",
            "chance_top5_256",
            "chance_top5_64",
        ] {
            let _ = write!(
                line,
                " {} |",
                g.and_then(|m| m.get(name)).map_or("–".into(), pct)
            );
        }
        let paper = match paper_at(b) {
            Some((v, true)) => format!("{:.0}", 100.0 * v),
            Some((v, false)) => format!("~{:.0}", 100.0 * v),
            None => "–".into(),
        };
        let _ = write!(line, " {paper} |");
        lines.push(line);
    }
    lines
}

/// GRIF's lead over each other variant at each budget, against two standard errors: with one
/// seed those of the GRIF cell from the held-out count (`sqrt(p(1-p)/n)` at GRIF's top-5);
/// with several, those of the difference of the two means from the seeds' spread
/// (`sqrt(s_g^2/n_g + s_o^2/n_o)`) where that is larger, since seeds on one held-out set
/// share its sampling noise and add the training's. One line per variant, empty without
/// GRIF, another variant or a held-out count.
#[must_use]
pub fn lead_lines(s: &Summary) -> Vec<String> {
    if s.heldout == 0 {
        return Vec::new();
    }
    let mut others: Vec<Variant> = s
        .cells
        .keys()
        .map(|k| k.0)
        .filter(|v| *v != Variant::Grif)
        .collect();
    others.dedup();
    let mut lines = Vec::new();
    for v in others {
        let mut budgets: Vec<u64> = s
            .cells
            .keys()
            .filter(|k| k.0 == v && s.cells.contains_key(&(Variant::Grif, k.1)))
            .map(|k| k.1)
            .collect();
        budgets.sort_unstable_by(|a, b| b.cmp(a));
        let top5 = |variant: Variant, b: u64| s.top5(variant, b).copied().unwrap_or_default();
        let mut clear = 0;
        let parts: Vec<String> = budgets
            .iter()
            .map(|&b| {
                let (gs, os) = (top5(Variant::Grif, b), top5(v, b));
                let (g, o) = (gs.mean, os.mean);
                let two_se = 2.0 * s.standard_error(g).max(seed_error(&gs, &os));
                if g - o > two_se {
                    clear += 1;
                }
                format!(
                    "{b}: {:+.1} (two standard errors {:.1})",
                    100.0 * (g - o),
                    100.0 * two_se
                )
            })
            .collect();
        if parts.is_empty() {
            continue;
        }
        lines.push(format!(
            "GRIF - {} in top-5 points, at {}; more than two standard errors at {clear} of {} budgets.",
            v.label(),
            parts.join(", "),
            parts.len()
        ));
    }
    lines
}

/// The standard error of the difference of two means over seeds from their spread (0 when
/// either has one seed: one seed has no spread to measure).
fn seed_error(a: &MeanStd, b: &MeanStd) -> f64 {
    if a.n < 2 || b.n < 2 {
        return 0.0;
    }
    (a.std.powi(2) / a.n as f64 + b.std.powi(2) / b.n as f64).sqrt()
}

/// `report.md`.
#[must_use]
pub fn markdown_report(
    s: &Summary,
    results: &[CellResult],
    dataset: &Dataset,
    protocol: &str,
    command: &str,
) -> String {
    let mut out = String::from("# Annotation-budget ablation\n\n");
    let heldout = s.heldout;
    let instructions = results
        .first()
        .map_or(0, |r| r.metrics.heldout_instructions);
    let labeled = dataset.manifest.as_ref().map_or(0, |m| {
        m.episodes
            .iter()
            .filter(|e| e.provenance.instruction.is_some())
            .count()
    });
    let _ = writeln!(
        out,
        "Dataset `{}`: {} episodes ({labeled} labeled), {} frames, {} tasks. Held-out set (fixed for every cell): {heldout} labeled episodes, {instructions} distinct instructions.\n",
        dataset.root.display(),
        dataset.info.total_episodes,
        dataset.info.total_frames,
        dataset.info.total_tasks
    );
    out.push_str("Top-5 text→transition retrieval in fixed batches of 256 (the paper's protocol; a held-out set smaller than 256 is one batch), mean ± std over seeds, in %. `t→v`: rank transitions for each instruction; `v→t`: the reverse; @64: batches of 64 (the official code's).\n\n");
    for l in table_lines(s) {
        out.push_str(&l);
        out.push('\n');
    }
    out.push_str("\nThe last column and these are the paper's figures for reference (GRIF with CLIP towers on BridgeData-scale data, 54k trajectories; top-5 text→image; `~` interpolated in log budget between its points): ");
    out.push_str(
        &PAPER
            .iter()
            .map(|(b, v)| format!("{b} annotations {:.0}%", 100.0 * v))
            .collect::<Vec<_>>()
            .join(", "),
    );
    out.push_str(". Absolute numbers are not comparable (different world, model and data size); the trend is.\n\n");
    let _ = writeln!(out, "Protocol: {protocol}\n");
    if heldout > 0 {
        let se = |p: f64| 100.0 * s.standard_error(p);
        let _ = writeln!(
            out,
            "The standard error of one cell from the held-out count ({heldout} episodes, one query each): sqrt(p(1-p)/n), {:.1} points at 30%, {:.1} at 50%, {:.1} at 70%. The ± over seeds is the spread of the training, on top of it.\n",
            se(0.3),
            se(0.5),
            se(0.7)
        );
        for line in lead_lines(s) {
            let _ = writeln!(out, "{line}\n");
        }
    }
    out.push_str("Cells (the held-out numbers are those of the selected checkpoint):\n\n| variant | annotations | seed | training pairs | steps planned | selected step | stopped early | validation top-5 (%) | held-out top-5 t→v @256 (%) | s |\n|---|---:|---:|---:|---:|---:|---|---:|---:|---:|\n");
    for r in results {
        let m = &r.metrics;
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.0} |",
            r.variant.label(),
            r.budget,
            r.seed,
            r.train_pairs,
            m.steps,
            m.selected_step,
            if m.stopped_early { "yes" } else { "no" },
            m.validation_top5
                .map_or_else(|| "–".to_owned(), |v| format!("{:.1}", 100.0 * v)),
            100.0 * m.retrieval_256.text_to_transition_top5,
            r.wall_s
        );
    }
    out.push('\n');
    let wall: f64 = results.iter().map(|r| r.wall_s).sum();
    let _ = writeln!(
        out,
        "{} cells, {:.0} s of training and evaluation in all.\n",
        results.len(),
        wall
    );
    out.push_str("![retrieval vs annotations](sweep.png)\n\nReproduce:\n\n```\n");
    out.push_str(command);
    out.push_str("\n```\n");
    out
}

#[cfg(test)]
#[allow(
    clippy::float_cmp,
    reason = "the paper's own values come back unchanged"
)]
mod tests {
    #[test]
    fn paper_figures_are_exact_at_its_budgets_and_interpolated_between() {
        assert_eq!(super::paper_at(3000), Some((0.73, true)));
        let (v, exact) = super::paper_at(1600).unwrap();
        assert!(!exact && (v - 0.61).abs() < 0.005, "{v}");
        assert_eq!(super::paper_at(800), None);
        assert_eq!(super::paper_at(8000), None);
    }

    #[test]
    fn the_lead_is_weighed_against_two_standard_errors_of_the_grif_cell() {
        use super::{MeanStd, Summary, Variant};
        let mut s = Summary {
            heldout: 1000,
            ..Summary::default()
        };
        for (variant, budget, p) in [
            (Variant::Grif, 800, 0.20),
            (Variant::NoStart, 800, 0.11),
            (Variant::Grif, 400, 0.19),
            (Variant::NoStart, 400, 0.18),
        ] {
            s.cells.entry((variant, budget)).or_default().insert(
                "t2v_top5_256",
                MeanStd {
                    mean: p,
                    std: 0.0,
                    n: 1,
                },
            );
        }
        let lines = super::lead_lines(&s);
        assert_eq!(lines.len(), 1);
        // 2 x sqrt(0.2 x 0.8 / 1000) = 2.5 points; 2 x sqrt(0.19 x 0.81 / 1000) = 2.5.
        assert_eq!(
            lines[0],
            "GRIF - No Start in top-5 points, at 800: +9.0 (two standard errors 2.5), 400: +1.0 (two standard errors 2.5); more than two standard errors at 1 of 2 budgets."
        );
        s.heldout = 0;
        assert!(super::lead_lines(&s).is_empty());
    }

    #[test]
    fn over_seeds_the_lead_is_weighed_against_the_spread_of_the_means_when_larger() {
        use super::{MeanStd, Summary, Variant};
        let mut s = Summary {
            heldout: 1000,
            ..Summary::default()
        };
        // At 800 the seeds agree (spread below the held-out count's error); at 400 they
        // scatter by 5 points: sqrt(0.05^2/3 + 0.04^2/3) = 3.7 points, two of them 7.4.
        for (variant, budget, mean, std) in [
            (Variant::Grif, 800, 0.20, 0.005),
            (Variant::NoStart, 800, 0.11, 0.005),
            (Variant::Grif, 400, 0.19, 0.05),
            (Variant::NoStart, 400, 0.13, 0.04),
        ] {
            s.cells
                .entry((variant, budget))
                .or_default()
                .insert("t2v_top5_256", MeanStd { mean, std, n: 3 });
        }
        assert_eq!(
            super::lead_lines(&s)[0],
            "GRIF - No Start in top-5 points, at 800: +9.0 (two standard errors 2.5), 400: +6.0 (two standard errors 7.4); more than two standard errors at 1 of 2 budgets."
        );
    }
}
