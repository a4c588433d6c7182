//! What the policy regresses: the dataset's action (a per-tick delta), or the next
//! waypoint.
//!
//! A delta capped at the controller's speed says which way to go but not how far: on the
//! way to an object the label is a unit direction times the cap whatever the distance, and
//! at a corner of the plan (above the object, then down) the labels of the two segments
//! average into a diagonal that passes over the object. The waypoint target replaces the
//! translation with the offset from the current position to the end of the current
//! straight segment (AWE-style: consecutive ticks that move the same way with the same
//! gripper command are one segment), so the label is constant along a segment and says
//! where it ends. Any trajectory gives it: segments come from the actions, ends from the
//! states. A rollout moves toward the predicted waypoint at most the speed cap a tick,
//! and asks again every tick.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

/// The regression target.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionTarget {
    /// The dataset's action as recorded.
    #[default]
    Delta,
    /// The translation replaced by the offset to the current segment's end.
    Waypoint,
}

/// Two ticks move the same way when the cosine of their translations is above this.
const SAME_WAY: f32 = 0.9;

/// A translation shorter than this (metres) is a pause: it joins the segment around it.
const STILL: f32 = 0.002;

fn norm3(v: &[f32]) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The translation cap of the recorded actions: the longest per-tick translation (the
/// rollout moves at most this far toward a predicted waypoint).
#[must_use]
pub(crate) fn step_limit(actions: &HashMap<(u64, u32), Vec<f32>>) -> f32 {
    actions
        .values()
        .filter(|a| a.len() >= 3)
        .map(|a| norm3(a))
        .fold(0.0, f32::max)
}

/// Rewrites `actions` in place to waypoint targets: for each episode's frames in order,
/// the translation (components 0-2) becomes the state's position at the end of the frame's
/// segment minus the position now (`states` components 0-2). `gripper` is the gripper
/// command's component; a change of command ends a segment.
///
/// Frames without a state keep their action.
pub(crate) fn to_waypoints(
    actions: &mut HashMap<(u64, u32), Vec<f32>>,
    states: &HashMap<(u64, u32), Vec<f32>>,
    gripper: usize,
) {
    let mut episodes: BTreeMap<u64, Vec<u32>> = BTreeMap::new();
    for &(e, f) in actions.keys() {
        episodes.entry(e).or_default().push(f);
    }
    for (e, mut frames) in episodes {
        frames.sort_unstable();
        // Segment id per frame.
        let mut segment = Vec::with_capacity(frames.len());
        let mut id = 0usize;
        let mut way: Option<[f32; 3]> = None;
        let mut command: Option<f32> = None;
        for &f in &frames {
            let a = &actions[&(e, f)];
            let g = a.get(gripper).copied().unwrap_or(0.0);
            let n = norm3(a);
            let mut new = command.is_some_and(|c| (c - g).abs() > 0.5);
            if n > STILL {
                let d = [a[0] / n, a[1] / n, a[2] / n];
                if let Some(w) = way
                    && w[0] * d[0] + w[1] * d[1] + w[2] * d[2] < SAME_WAY
                {
                    new = true;
                }
                way = Some(d);
            }
            if new {
                id += 1;
            }
            command = Some(g);
            segment.push(id);
        }
        // The position after each segment's last frame: the next frame's state, or at the
        // episode's end the last state plus its action.
        let mut ends: HashMap<usize, [f32; 3]> = HashMap::new();
        for (k, &f) in frames.iter().enumerate() {
            let last_of_segment = k + 1 == frames.len() || segment[k + 1] != segment[k];
            if !last_of_segment {
                continue;
            }
            let end = if let Some(next) = frames.get(k + 1).and_then(|n| states.get(&(e, *n))) {
                [next[0], next[1], next[2]]
            } else if let Some(s) = states.get(&(e, f)) {
                let a = &actions[&(e, f)];
                [s[0] + a[0], s[1] + a[1], s[2] + a[2]]
            } else {
                continue;
            };
            ends.insert(segment[k], end);
        }
        for (k, &f) in frames.iter().enumerate() {
            if let (Some(s), Some(end)) = (states.get(&(e, f)), ends.get(&segment[k]))
                && let Some(a) = actions.get_mut(&(e, f))
            {
                for i in 0..3 {
                    a[i] = end[i] - s[i];
                }
            }
        }
    }
}

/// Per-component mean and standard deviation of `actions` (a floor of 1e-6 on the
/// deviation).
#[must_use]
pub(crate) fn moments(actions: &HashMap<(u64, u32), Vec<f32>>) -> (Vec<f32>, Vec<f32>) {
    let d = actions.values().map(Vec::len).max().unwrap_or(0);
    let mut sum = vec![0.0f64; d];
    let mut sq = vec![0.0f64; d];
    let mut n = 0.0f64;
    // A fixed order, so the sums do not depend on the map's.
    let mut keys: Vec<&(u64, u32)> = actions.keys().collect();
    keys.sort_unstable();
    for k in keys {
        let a = &actions[k];
        if a.len() != d {
            continue;
        }
        for (i, v) in a.iter().enumerate() {
            sum[i] += f64::from(*v);
            sq[i] += f64::from(*v).powi(2);
        }
        n += 1.0;
    }
    let n = n.max(1.0);
    let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
    let std: Vec<f32> = sq
        .iter()
        .zip(&sum)
        .map(|(q, s)| ((q / n - (s / n).powi(2)).max(0.0).sqrt() as f32).max(1e-6))
        .collect();
    (mean, std)
}

/// A predicted waypoint offset turned into the move of one tick: the offset itself when
/// shorter than `limit`, else `limit` along it.
pub(crate) fn toward(offset: &mut [f64], limit: f64) {
    let n = (offset[0] * offset[0] + offset[1] * offset[1] + offset[2] * offset[2]).sqrt();
    if n > limit && n > 0.0 {
        for v in &mut offset[..3] {
            *v *= limit / n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plan in straight segments: 3 ticks right, 2 down, 2 right with the gripper shut.
    #[test]
    fn each_frame_is_labelled_with_the_end_of_its_segment() {
        let steps: [[f32; 4]; 7] = [
            [0.03, 0.0, 0.0, 1.0],
            [0.03, 0.0, 0.0, 1.0],
            [0.02, 0.0, 0.0, 1.0],
            [0.0, 0.0, -0.03, 1.0],
            [0.0, 0.0, -0.03, 1.0],
            [0.03, 0.0, 0.0, 0.0],
            [0.03, 0.0, 0.0, 0.0],
        ];
        let mut actions = HashMap::new();
        let mut states = HashMap::new();
        let mut pos = [0.0f32, 0.5, 0.2];
        for (f, a) in steps.iter().enumerate() {
            states.insert((4, f as u32), vec![pos[0], pos[1], pos[2], 1.0]);
            actions.insert((4, f as u32), a.to_vec());
            for i in 0..3 {
                pos[i] += a[i];
            }
        }
        assert!((step_limit(&actions) - 0.03).abs() < 1e-6);
        to_waypoints(&mut actions, &states, 3);
        let x = |f: u32| actions[&(4, f)][0];
        let z = |f: u32| actions[&(4, f)][2];
        // Frame 0 is 0.08 from the end of the first segment, frame 2 is 0.02 from it.
        assert!(
            (x(0) - 0.08).abs() < 1e-6 && z(0).abs() < 1e-6,
            "{:?}",
            actions[&(4, 0)]
        );
        assert!((x(2) - 0.02).abs() < 1e-6);
        // The descent: the end is 0.06 below frame 3.
        assert!(x(3).abs() < 1e-6 && (z(3) + 0.06).abs() < 1e-6);
        // The gripper's change starts a new segment even though the way is the same as
        // before the descent; the last frame's end is its state plus its action.
        assert!((x(5) - 0.06).abs() < 1e-6 && (x(6) - 0.03).abs() < 1e-6);
        // The gripper and other components are kept.
        assert!((actions[&(4, 6)][3]).abs() < 1e-6);
    }

    #[test]
    fn a_waypoint_is_approached_at_the_speed_cap() {
        let mut far = [0.3, 0.0, -0.4, 0.1];
        toward(&mut far, 0.035);
        assert!((far[0] - 0.021).abs() < 1e-9 && (far[2] + 0.028).abs() < 1e-9);
        assert!(
            (far[3] - 0.1).abs() < 1e-12,
            "only the translation is capped"
        );
        let mut near = [0.01, 0.0, 0.0, 0.0];
        toward(&mut near, 0.035);
        assert!((near[0] - 0.01).abs() < 1e-12);
    }
}
