//! The sweep's two plots, each as the series it draws on the shared chart (`chart.rs`):
//! `sweep.png`, retrieval accuracy against annotations, one line per variant with error
//! bars over seeds, chance level, and the paper's four points for reference; and
//! `policy.png`, closed-loop success against annotations, one line per
//! instruction-following method with its 95% interval as a band, and the GCBC, expert and
//! random levels.

use std::path::Path;

use plotters::style::RGBColor;

use crate::chart::{Chart, Reference, Series, Spread, draw_chart, log_axis, nice_above};
use crate::report::PAPER;
use crate::{Result, Summary, Variant};

/// Draws `sweep.png`.
pub fn plot(s: &Summary, path: &Path) -> Result<()> {
    let colours = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
    ];
    let variants: Vec<Variant> = {
        let mut v: Vec<Variant> = s.cells.keys().map(|k| k.0).collect();
        v.dedup();
        v
    };
    let series: Vec<Series> = variants
        .iter()
        .enumerate()
        .map(|(i, v)| Series {
            label: format!("{} (this run, {})", v.label(), seeds_phrase(s, *v)),
            colour: colours[i % colours.len()],
            points: s
                .cells
                .iter()
                .filter(|(k, _)| k.0 == *v)
                .filter_map(|(k, m)| {
                    m.get("t2v_top5_256").map(|x| {
                        let (mean, std) = (100.0 * x.mean, 100.0 * x.std);
                        (
                            k.1 as f64,
                            mean,
                            (mean - std).max(0.0),
                            (mean + std).min(100.0),
                        )
                    })
                })
                .collect(),
            spread: Spread::Bars,
        })
        .collect();
    let chance = Reference {
        label: "chance".to_owned(),
        colour: RGBColor(120, 120, 120),
        points: s
            .cells
            .iter()
            .filter(|(k, _)| k.0 == variants[0])
            .filter_map(|(k, m)| {
                m.get("chance_top5_256")
                    .map(|x| (k.1 as f64, 100.0 * x.mean))
            })
            .collect(),
        width: 2,
        marked: false,
    };
    let paper = Reference {
        label: "paper (GRIF + CLIP, BridgeData, 54k trajectories)".to_owned(),
        colour: RGBColor(0, 0, 0),
        points: PAPER
            .iter()
            .rev()
            .map(|(b, v)| (*b as f64, 100.0 * v))
            .collect(),
        width: 1,
        marked: true,
    };
    let chart = Chart {
        caption: "Held-out retrieval vs. number of annotations",
        x: log_axis(s.cells.keys().map(|k| k.1).chain(PAPER.iter().map(|p| p.0))),
        y_top: 100.0,
        y_desc: "top-5 text→transition retrieval, batch 256 (%)".to_owned(),
    };
    draw_chart(path, &chart, &series, &[chance, paper])
}

/// Draws `policy.png`. A level above the axis (the expert's, when learned policies are far
/// below it) is drawn at the top edge and says so in the legend.
pub fn plot_policy(s: &crate::policy::PolicySweep, path: &Path) -> Result<()> {
    use grifdata_train::bc::PolicyMethod;
    let colours = [RGBColor(31, 119, 180), RGBColor(214, 39, 40)];
    let series: Vec<Series> = s
        .language_methods()
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let mut budgets: Vec<u64> = s
                .cells
                .iter()
                .filter(|c| c.method == *m)
                .map(|c| c.budget)
                .collect();
            budgets.sort_unstable();
            budgets.dedup();
            Series {
                label: format!("{} (95% interval shaded)", m.name().to_uppercase()),
                colour: colours[i % colours.len()],
                points: budgets
                    .into_iter()
                    .filter_map(|b| {
                        crate::policy::pooled(s, *m, b)
                            .map(|r| (b as f64, 100.0 * r.rate, 100.0 * r.low, 100.0 * r.high))
                    })
                    .collect(),
                spread: Spread::Band,
            }
        })
        .collect();
    let chart = Chart {
        caption: "Closed-loop success vs. number of annotations",
        x: log_axis(s.cells.iter().map(|c| c.budget)),
        y_top: success_axis_top(s),
        y_desc: format!("task success, {} rollouts per point (%)", s.episodes),
    };
    let (lo, hi) = chart.x;
    let gcbc = s.cells.iter().find(|c| c.method == PolicyMethod::Gcbc);
    let levels: Vec<Reference> = [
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
    ]
    .into_iter()
    .filter_map(|(name, level, colour)| {
        let v = level?;
        let above = 100.0 * v > chart.y_top;
        let y = (100.0 * v).min(chart.y_top);
        Some(Reference {
            label: format!(
                "{name}: {:.1}%{}",
                100.0 * v,
                if above { " (above the axis)" } else { "" }
            ),
            colour,
            points: vec![(lo, y), (hi, y)],
            width: 2,
            marked: false,
        })
    })
    .collect();
    draw_chart(path, &chart, &series, &levels)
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
    use grifdata_rollout::Rate;
    use grifdata_train::bc::PolicyMethod;

    /// A finished policy cell with `success` and nothing else measured.
    fn policy_cell(
        method: PolicyMethod,
        budget: u64,
        seed: u64,
        success: Rate,
    ) -> crate::policy::PolicyCell {
        crate::policy::PolicyCell {
            method,
            budget,
            seed,
            success,
            final_goal_loss: None,
            final_language_loss: None,
            wall_s: 0.0,
            failures: std::collections::BTreeMap::new(),
            oracle_goal: None,
            oracle_goal_failures: None,
        }
    }

    #[test]
    fn the_success_axis_shows_policies_near_the_floor_and_all_of_a_strong_one() {
        let cell = |method, successes| policy_cell(method, 50, 0, Rate::new(successes, 200));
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

    /// A retrieval summary with two variants (three seeds and one) over three budgets, and
    /// two policy sweeps: one near the floor (the expert above the axis, GCBC drawn as a
    /// level) and one strong (a full axis, no GCBC).
    fn fixtures() -> (
        crate::Summary,
        crate::policy::PolicySweep,
        crate::policy::PolicySweep,
    ) {
        use crate::Variant;
        use crate::report::MeanStd;
        let metrics = |top5: f64, std: f64, n| {
            std::collections::BTreeMap::from([
                ("t2v_top5_256", MeanStd { mean: top5, std, n }),
                (
                    "chance_top5_256",
                    MeanStd {
                        mean: 0.02,
                        std: 0.0,
                        n,
                    },
                ),
            ])
        };
        let mut s = crate::Summary::default();
        for (b, top5) in [(400, 0.3), (800, 0.45), (3200, 0.7)] {
            s.cells.insert((Variant::Grif, b), metrics(top5, 0.05, 3));
            s.cells
                .insert((Variant::NoStart, b), metrics(top5 * 0.8, 0.0, 1));
        }
        let cell = |method, budget, seed, successes| {
            policy_cell(method, budget, seed, Rate::new(successes, 100))
        };
        let mut cells = Vec::new();
        for (b, k) in [(200, 2), (800, 5), (1600, 8)] {
            for seed in 0..2 {
                cells.push(cell(PolicyMethod::Grif, b, seed, k + seed));
                cells.push(cell(PolicyMethod::Lcbc, b, seed, k / 2 + seed));
            }
        }
        cells.push(cell(PolicyMethod::Gcbc, 1600, 0, 11));
        let weak = crate::policy::PolicySweep {
            cells,
            expert: Rate::new(100, 100),
            random: Rate::new(1, 100),
            episodes: 100,
        };
        let mut strong = weak.clone();
        strong.cells.retain(|c| c.method != PolicyMethod::Gcbc);
        for c in &mut strong.cells {
            c.success = Rate::new(c.success.successes * 9, 100);
        }
        (s, weak, strong)
    }

    #[test]
    fn both_plots_draw_a_png() {
        let (s, weak, strong) = fixtures();
        let dir = tempfile::tempdir().unwrap();
        let path = |name: &str| dir.path().join(name);
        super::plot(&s, &path("sweep.png")).unwrap();
        super::plot_policy(&weak, &path("policy-weak.png")).unwrap();
        super::plot_policy(&strong, &path("policy-strong.png")).unwrap();
        for name in ["sweep.png", "policy-weak.png", "policy-strong.png"] {
            let png = std::fs::read(path(name)).unwrap();
            assert_eq!(&png[1..4], b"PNG", "{name}");
            assert!(png.len() > 10_000, "{name} is {} bytes", png.len());
        }
    }
}
