//! The run-wide layout decision: which cameras the dataset has and how wide its state and
//! action are, decided once from the scans of every source before anything is written, so
//! the order of the files never changes what survives.
//!
//! - Cameras are matched by identity (a log's topic, a trajectory's folder), not by position:
//!   the dataset gets the cameras every source has (`--cameras` names them instead). A
//!   source with more keeps its episodes; its extra cameras are listed as not ingested. A
//!   source without one of the dataset's cameras is refused by name. When the sources share
//!   no camera identity at all (logs of different labs, logs mixed with Bridge folders), the
//!   cameras are matched by role: the i-th camera of each source, as many as all have.
//! - Appending, the dataset's camera count and widths are fixed already.
//! - State and action widths: the width most sources have (the wider on a tie, the
//!   dataset's when appending); a source of another width is refused by name. Never a
//!   silent pad or cut. Sources of one width but other component names are reported.

use std::collections::{BTreeMap, HashSet};

use grifdata_format::DatasetConfig;

use crate::skip::Skip;
use crate::source::{Layout, Scanned, Unit, camera_name, natural_cmp};

/// What the run does with one source.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Verdict {
    /// Read it, keeping these of its cameras (indices into its layout) in dataset order.
    Read {
        /// The cameras kept.
        cameras: Vec<usize>,
    },
    /// Refuse all its episodes.
    Refuse(Skip),
    /// Nothing to decide (its scan failed, or the dataset holds it already).
    Skip,
}

/// The decision for a run.
#[derive(Debug, Clone)]
pub(crate) struct Decision {
    /// One verdict per unit, in unit order.
    pub(crate) verdicts: Vec<Verdict>,
    /// Lines for the user: cameras not ingested, how cameras were matched, name conflicts.
    pub(crate) notes: Vec<String>,
}

/// Decides the layout from the scans (one per unit, in order).
pub(crate) fn decide(
    units: &[Unit],
    scans: &[Result<Scanned, Skip>],
    known: &HashSet<String>,
    existing: Option<&DatasetConfig>,
    wanted: &[String],
) -> Decision {
    let live: Vec<Option<&Layout>> = scans
        .iter()
        .map(|s| {
            s.as_ref()
                .ok()
                .filter(|s| !known.contains(&s.content_hash))
                .map(|s| &s.layout)
        })
        .collect();
    let mut notes = Vec::new();
    let cameras = choose_cameras(&live, existing, wanted, &mut notes);
    let state = Width::decide(
        "state",
        &live,
        |l| l.state_names.as_ref(),
        existing.map(|c| &c.state_names),
        &mut notes,
    );
    let action = Width::decide(
        "action",
        &live,
        |l| l.action_names.as_ref(),
        existing.map(|c| &c.action_names),
        &mut notes,
    );
    // Extra cameras, grouped by the set left out.
    let mut extras: BTreeMap<Vec<String>, (usize, String)> = BTreeMap::new();
    let verdicts = live
        .iter()
        .zip(units)
        .map(|(layout, unit)| {
            let Some(layout) = layout else {
                return Verdict::Skip;
            };
            let kept = match cameras.select(layout) {
                Ok(kept) => kept,
                Err(reason) => return Verdict::Refuse(reason),
            };
            if let Some(reason) = state.check(layout.state_names.as_ref()) {
                return Verdict::Refuse(reason);
            }
            if let Some(reason) = action.check(layout.action_names.as_ref()) {
                return Verdict::Refuse(reason);
            }
            let left: Vec<String> = (0..layout.cameras.len())
                .filter(|i| !kept.contains(i))
                .map(|i| layout.cameras[i].clone())
                .collect();
            if !left.is_empty() {
                let entry = extras
                    .entry(left)
                    .or_insert_with(|| (0, unit.path.display().to_string()));
                entry.0 += 1;
            }
            Verdict::Read { cameras: kept }
        })
        .collect();
    for (left, (count, first)) in extras {
        notes.push(format!(
            "cameras not ingested (not in every source): {} in {count} source(s), the first {first}",
            left.join(", ")
        ));
    }
    Decision { verdicts, notes }
}

/// How each source's cameras map onto the dataset's.
enum Cameras {
    /// By identity, in dataset order.
    ByIdentity(Vec<String>),
    /// By role: the first `n` cameras of every source.
    ByPosition(usize),
}

fn choose_cameras(
    live: &[Option<&Layout>],
    existing: Option<&DatasetConfig>,
    wanted: &[String],
    notes: &mut Vec<String>,
) -> Cameras {
    if !wanted.is_empty() {
        return Cameras::ByIdentity(wanted.to_vec());
    }
    if let Some(config) = existing {
        return Cameras::ByPosition(config.cameras.len());
    }
    let with_cameras: Vec<&Layout> = live
        .iter()
        .flatten()
        .copied()
        .filter(|l| !l.cameras.is_empty())
        .collect();
    let Some(first) = with_cameras.first() else {
        return Cameras::ByIdentity(Vec::new());
    };
    let mut common: Vec<String> = first
        .cameras
        .iter()
        .filter(|c| with_cameras.iter().all(|l| l.cameras.contains(c)))
        .cloned()
        .collect();
    common.sort_by(|a, b| natural_cmp(a, b));
    common.dedup();
    if common.is_empty() {
        let n = with_cameras
            .iter()
            .map(|l| l.cameras.len())
            .min()
            .unwrap_or(0);
        notes.push(format!(
            "the sources share no camera topic or folder, so cameras are matched by role: \
             {} (each source's first {n} camera(s), in its own order); name the cameras to choose others",
            (0..n).map(camera_name).collect::<Vec<_>>().join(", ")
        ));
        return Cameras::ByPosition(n);
    }
    Cameras::ByIdentity(common)
}

impl Cameras {
    fn select(&self, layout: &Layout) -> Result<Vec<usize>, Skip> {
        let present = || layout.cameras.join(", ");
        match self {
            Self::ByIdentity(ids) => {
                ids.iter()
                    .enumerate()
                    .map(|(k, id)| {
                        layout.cameras.iter().position(|c| c == id).ok_or_else(|| {
                            Skip::MissingCamera {
                                camera: camera_name(k),
                                identity: id.clone(),
                                present: present(),
                            }
                        })
                    })
                    .collect()
            }
            Self::ByPosition(n) => {
                if layout.cameras.len() < *n && !layout.cameras.is_empty() {
                    let k = layout.cameras.len();
                    return Err(Skip::MissingCamera {
                        camera: camera_name(k),
                        identity: format!("the dataset's camera {}", k + 1),
                        present: present(),
                    });
                }
                Ok((0..(*n).min(layout.cameras.len())).collect())
            }
        }
    }
}

/// Whether two name lists hold the same names, in any order.
fn same_names(a: &[String], b: &[String]) -> bool {
    let mut a: Vec<&String> = a.iter().collect();
    let mut b: Vec<&String> = b.iter().collect();
    a.sort();
    b.sort();
    a == b
}

/// The dataset's width of one part (state or action), once decided.
struct Width {
    what: &'static str,
    names: Option<Vec<String>>,
}

impl Width {
    fn decide(
        what: &'static str,
        live: &[Option<&Layout>],
        part: impl Fn(&Layout) -> Option<&Vec<String>>,
        existing: Option<&Vec<String>>,
        notes: &mut Vec<String>,
    ) -> Self {
        let known: Vec<&Vec<String>> = live.iter().flatten().filter_map(|l| part(l)).collect();
        let names = if let Some(names) = existing.filter(|n| !n.is_empty()) {
            Some(names.clone())
        } else {
            let mut counts: BTreeMap<usize, usize> = BTreeMap::new();
            for names in &known {
                *counts.entry(names.len()).or_default() += 1;
            }
            // Most sources, then the wider: independent of the order of the sources.
            counts
                .iter()
                .max_by_key(|(width, count)| (**count, **width))
                .and_then(|(width, _)| known.iter().find(|n| n.len() == *width))
                .map(|n| (*n).clone())
        };
        if let Some(chosen) = &names {
            let mut others: Vec<&Vec<String>> = known
                .iter()
                .copied()
                // A reordering of the same names is matched by name when written.
                .filter(|n| n.len() == chosen.len() && !same_names(n, chosen))
                .collect();
            others.sort();
            others.dedup();
            if let Some(other) = others.first() {
                notes.push(format!(
                    "sources name their {}-D {what} differently: [{}] and [{}]{}; the dataset keeps the first names. If they mean different things, map them in a recipe or ingest them apart",
                    chosen.len(),
                    chosen.join(", "),
                    other.join(", "),
                    if others.len() > 1 {
                        format!(" and {} more", others.len() - 1)
                    } else {
                        String::new()
                    }
                ));
            }
        }
        Self { what, names }
    }

    fn check(&self, names: Option<&Vec<String>>) -> Option<Skip> {
        let (Some(want), Some(got)) = (&self.names, names) else {
            return None;
        };
        (want.len() != got.len()).then(|| Skip::WidthMismatch {
            what: self.what,
            got: got.len(),
            got_names: got.join(", "),
            want: want.len(),
            want_names: want.join(", "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(cameras: &[&str], state: usize) -> Layout {
        Layout {
            cameras: cameras.iter().map(|c| (*c).to_owned()).collect(),
            state_names: Some((0..state).map(|i| format!("j{i}")).collect()),
            action_names: None,
        }
    }

    fn run(layouts: &[Layout]) -> (Vec<Verdict>, Vec<String>) {
        let live: Vec<Option<&Layout>> = layouts.iter().map(Some).collect();
        let mut notes = Vec::new();
        let cameras = choose_cameras(&live, None, &[], &mut notes);
        let state = Width::decide("state", &live, |l| l.state_names.as_ref(), None, &mut notes);
        let verdicts = layouts
            .iter()
            .map(|l| match cameras.select(l) {
                Ok(c) => state
                    .check(l.state_names.as_ref())
                    .map_or(Verdict::Read { cameras: c }, Verdict::Refuse),
                Err(e) => Verdict::Refuse(e),
            })
            .collect();
        (verdicts, notes)
    }

    #[test]
    fn cameras_are_the_ones_every_source_has_in_any_order() {
        let one = layout(&["/cam_high"], 7);
        let two = layout(&["/cam_high", "/wrist"], 7);
        let wrist_first = layout(&["/wrist", "/cam_high"], 7);
        for order in [
            vec![one.clone(), two.clone(), wrist_first.clone()],
            vec![wrist_first.clone(), two.clone(), one.clone()],
        ] {
            let (verdicts, _) = run(&order);
            for (l, v) in order.iter().zip(&verdicts) {
                let Verdict::Read { cameras } = v else {
                    panic!("{v:?}")
                };
                assert_eq!(cameras.len(), 1);
                assert_eq!(l.cameras[cameras[0]], "/cam_high");
            }
        }
    }

    #[test]
    fn other_widths_are_refused_by_name_whatever_the_order() {
        let seven = layout(&["/cam"], 7);
        let six = layout(&["/cam"], 6);
        for order in [
            vec![six.clone(), seven.clone(), seven.clone()],
            vec![seven.clone(), seven.clone(), six.clone()],
        ] {
            let (verdicts, _) = run(&order);
            for (l, v) in order.iter().zip(&verdicts) {
                if l.state_names.as_ref().unwrap().len() == 6 {
                    assert!(
                        matches!(
                            v,
                            Verdict::Refuse(Skip::WidthMismatch {
                                got: 6,
                                want: 7,
                                ..
                            })
                        ),
                        "{v:?}"
                    );
                } else {
                    assert!(matches!(v, Verdict::Read { .. }), "{v:?}");
                }
            }
        }
    }

    #[test]
    fn sources_with_nothing_in_common_match_by_role() {
        let (verdicts, notes) = run(&[layout(&["/a", "/b"], 7), layout(&["images0"], 7)]);
        assert!(
            verdicts
                .iter()
                .all(|v| *v == Verdict::Read { cameras: vec![0] })
        );
        assert!(notes[0].contains("matched by role"), "{notes:?}");
    }

    #[test]
    fn named_cameras_refuse_a_source_without_one() {
        let live = [Some(&layout(&["/a"], 7))];
        let mut notes = Vec::new();
        let cameras = choose_cameras(&live, None, &["/a".into(), "/b".into()], &mut notes);
        let error = cameras.select(live[0].unwrap()).unwrap_err();
        assert!(
            matches!(&error, Skip::MissingCamera { camera, identity, .. } if camera == "image_1" && identity == "/b"),
            "{error:?}"
        );
    }
}
