//! Multi-rate alignment to the control rate.
//!
//! The rule (also in ARCHITECTURE.md):
//! - Ticks fall every `1/fps` seconds from the first frame of the first camera, up to and
//!   including the last frame of that camera (and never past the episode's end).
//! - At each tick every stream contributes its latest sample at or before the tick
//!   (zero-order hold). Camera and state samples older than `max_staleness` fail the episode
//!   as a dropout; command (action) streams hold their last value however old it is, and
//!   before their first message they use it (a command stream that starts late is not a gap).
//! - Leading ticks at which a camera or state stream has no sample yet are dropped, so every
//!   frame of an episode has real data.
//! - Derived actions (Bridge's rule): `a_t = s_{t+1} - s_t` (angles wrapped to [-pi, pi]),
//!   absolute components take `s_{t+1}`.
//! - The last frame of an episode carries a hold action (zero motion, last absolute values),
//!   so the final observation, GRIF's goal image, stays in the dataset.
//!
//! Cameras are selected online ([`CameraSelector`]): a frame is handed on the moment the
//! next one shows it is the latest before a tick, so only selected frames are ever decoded and
//! an episode never holds its raw images in memory.

use crate::skip::{Backwards, Skip, Span};

/// One stream's samples: (time in ns, values).
pub type Samples = Vec<(i64, Vec<f64>)>;

/// The control ticks of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickGrid {
    /// Time of tick 0, ns.
    pub start: i64,
    /// Tick spacing, ns.
    pub period: i64,
}

impl TickGrid {
    /// Time of tick `n`.
    #[must_use]
    pub fn tick(&self, n: usize) -> i64 {
        self.start + self.period * n as i64
    }

    /// Number of ticks at or before `end`.
    #[must_use]
    pub fn ticks_until(&self, end: i64) -> usize {
        if end < self.start {
            0
        } else {
            ((end - self.start) / self.period) as usize + 1
        }
    }
}

/// What a camera shows at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shown {
    /// No frame yet.
    Missing,
    /// A frame first shown at this tick (`frame` counts the camera's frames from 0).
    New {
        /// Source time of the frame.
        stamp: i64,
        /// Index of the frame in the camera stream.
        frame: usize,
    },
    /// The frame shown at the previous tick again.
    Repeat {
        /// Source time of the frame.
        stamp: i64,
    },
}

impl Shown {
    /// Source time of the shown frame.
    #[must_use]
    pub fn stamp(&self) -> Option<i64> {
        match self {
            Self::Missing => None,
            Self::New { stamp, .. } | Self::Repeat { stamp } => Some(*stamp),
        }
    }
}

/// Online zero-order-hold selection of one camera's frames.
#[derive(Debug)]
pub struct CameraSelector<T> {
    /// The latest frame: stamp, index, and its data until it is shown.
    held: Option<(i64, usize, Option<T>)>,
    next_tick: usize,
    frames: usize,
    first_stamp: Option<i64>,
    last_stamp: Option<i64>,
    /// What the camera showed at each tick so far.
    pub shown: Vec<Shown>,
}

impl<T> Default for CameraSelector<T> {
    fn default() -> Self {
        Self {
            held: None,
            next_tick: 0,
            frames: 0,
            first_stamp: None,
            last_stamp: None,
            shown: Vec::new(),
        }
    }
}

impl<T> CameraSelector<T> {
    /// Offers the next frame. Frames that become the selection of a tick are passed to `emit`
    /// with the tick index; frames replaced before any tick are dropped undecoded. Errors on a
    /// stamp older than the previous frame's ([`Backwards::Frame`]).
    pub fn push(
        &mut self,
        grid: &TickGrid,
        stamp: i64,
        frame: T,
        emit: &mut impl FnMut(usize, T),
    ) -> Result<(), Backwards> {
        if let Some(last) = self.last_stamp
            && stamp < last
        {
            return Err(Backwards::Frame {
                frame: self.frames,
                at_s: seconds(stamp - grid.start),
                previous_s: seconds(last - grid.start),
            });
        }
        self.first_stamp.get_or_insert(stamp);
        self.last_stamp = Some(stamp);
        while grid.tick(self.next_tick) < stamp {
            self.show_held(emit);
        }
        self.held = Some((stamp, self.frames, Some(frame)));
        self.frames += 1;
        Ok(())
    }

    /// Shows the held frame at the remaining ticks, up to `ticks` in all.
    pub fn finish(&mut self, ticks: usize, emit: &mut impl FnMut(usize, T)) {
        while self.next_tick < ticks {
            self.show_held(emit);
        }
        self.shown.truncate(ticks);
    }

    /// Source time of the latest frame.
    #[must_use]
    pub fn last_stamp(&self) -> Option<i64> {
        self.last_stamp
    }

    /// Source times of the first and the latest frame offered.
    #[must_use]
    pub fn span(&self) -> Option<(i64, i64)> {
        self.first_stamp.zip(self.last_stamp)
    }

    /// Frames offered so far.
    #[must_use]
    pub fn frames(&self) -> usize {
        self.frames
    }

    fn show_held(&mut self, emit: &mut impl FnMut(usize, T)) {
        let tick = self.next_tick;
        self.next_tick += 1;
        let shown = match &mut self.held {
            None => Shown::Missing,
            Some((stamp, frame, data)) => match data.take() {
                Some(d) => {
                    emit(tick, d);
                    Shown::New {
                        stamp: *stamp,
                        frame: *frame,
                    }
                }
                None => Shown::Repeat { stamp: *stamp },
            },
        };
        self.shown.push(shown);
    }
}

fn seconds(nanos: i64) -> f64 {
    nanos as f64 / 1e9
}

/// Latest sample at or before `t` (index into `samples`), by binary search.
fn latest_at(samples: &Samples, t: i64) -> Option<usize> {
    let after = samples.partition_point(|(s, _)| *s <= t);
    after.checked_sub(1)
}

/// A numeric stream with its role.
#[derive(Debug, Clone)]
pub struct NumericStream {
    /// Topic (for messages).
    pub topic: String,
    /// Samples in time order.
    pub samples: Samples,
    /// Components per sample.
    pub width: usize,
}

/// One camera as the alignment sees it.
#[derive(Debug, Clone, Copy)]
pub struct Track<'a> {
    /// Its topic or folder, for messages.
    pub topic: &'a str,
    /// What it showed at each tick.
    pub shown: &'a [Shown],
    /// Source times of its first and last frame, where it had any.
    pub span: Option<(i64, i64)>,
}

/// The aligned low-dimensional part of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Aligned {
    /// First kept tick.
    pub first_tick: usize,
    /// Number of kept ticks (frames).
    pub frames: usize,
    /// `frames x state_dim`, row-major.
    pub states: Vec<f64>,
    /// `frames x action_dim`, row-major.
    pub actions: Vec<f64>,
}

/// How actions are made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ActionRule {
    /// Zero-order hold of command streams.
    Commands,
    /// State deltas; the listed state components are absolute.
    FromState {
        /// Indices of absolute components.
        absolute: Vec<usize>,
        /// Indices of angle components (wrapped).
        angles: Vec<usize>,
    },
}

#[allow(
    clippy::too_many_lines,
    reason = "the alignment rule reads best in one piece"
)]
/// Aligns states and actions to the ticks at which every camera shows a frame.
pub fn align(
    grid: &TickGrid,
    ticks: usize,
    cameras: &[Track<'_>],
    state: &[NumericStream],
    action: &[NumericStream],
    rule: &ActionRule,
    max_staleness: i64,
) -> Result<Aligned, Skip> {
    for stream in state.iter().chain(action) {
        if let Some(w) = stream.samples.windows(2).position(|w| w[1].0 < w[0].0) {
            return Err(Skip::NotMonotonic {
                topic: stream.topic.clone(),
                detail: Backwards::Message {
                    message: w + 1,
                    previous: w,
                },
            });
        }
        if stream.samples.is_empty() {
            return Err(Skip::NoMessages {
                topic: stream.topic.clone(),
            });
        }
    }
    let ready = |n: usize| -> bool {
        let t = grid.tick(n);
        cameras
            .iter()
            .all(|c| c.shown.get(n).and_then(Shown::stamp).is_some())
            && state.iter().all(|s| latest_at(&s.samples, t).is_some())
    };
    let Some(first) = (0..ticks).find(|&n| ready(n)) else {
        let relative = |(a, b): (i64, i64)| (seconds(a - grid.start), seconds(b - grid.start));
        let mut streams: Vec<Span> = cameras
            .iter()
            .map(|c| Span {
                topic: c.topic.to_owned(),
                seconds: c.span.map(relative),
            })
            .collect();
        streams.extend(state.iter().map(|s| {
            Span {
                topic: s.topic.clone(),
                seconds: s
                    .samples
                    .first()
                    .zip(s.samples.last())
                    .map(|(a, b)| relative((a.0, b.0))),
            }
        }));
        return Err(Skip::NoCompleteTick {
            ticks_s: (
                0.0,
                seconds(grid.tick(ticks.saturating_sub(1)) - grid.start),
            ),
            streams,
        });
    };
    let frames = ticks - first;
    let mut states = Vec::new();
    for n in first..ticks {
        let t = grid.tick(n);
        for Track { topic, shown, .. } in cameras {
            let stamp = shown.get(n).and_then(Shown::stamp);
            match stamp {
                Some(s) if t - s <= max_staleness => {}
                Some(s) => {
                    return Err(Skip::Stale {
                        what: "camera",
                        topic: (*topic).to_owned(),
                        at_s: seconds(t - grid.start),
                        gap_s: seconds(t - s),
                        allowed_s: seconds(max_staleness),
                    });
                }
                None => {
                    return Err(Skip::FrameMissing {
                        camera: (*topic).to_owned(),
                        tick: n,
                    });
                }
            }
        }
        for stream in state {
            let Some(i) = latest_at(&stream.samples, t) else {
                unreachable!("first tick has every state stream")
            };
            let (s, values) = &stream.samples[i];
            if t - s > max_staleness {
                return Err(Skip::Stale {
                    what: "state topic",
                    topic: stream.topic.clone(),
                    at_s: seconds(t - grid.start),
                    gap_s: seconds(t - s),
                    allowed_s: seconds(max_staleness),
                });
            }
            states.extend_from_slice(values);
        }
    }
    let state_dim = states.len() / frames;
    let actions = match rule {
        ActionRule::Commands => {
            let mut actions = Vec::new();
            for n in first..ticks {
                let t = grid.tick(n);
                for stream in action {
                    let i = latest_at(&stream.samples, t).unwrap_or(0);
                    actions.extend_from_slice(&stream.samples[i].1);
                }
            }
            actions
        }
        ActionRule::FromState { absolute, angles } => {
            let mut actions = vec![0.0; states.len()];
            for f in 0..frames {
                let next = (f + 1).min(frames - 1);
                for c in 0..state_dim {
                    let now = states[f * state_dim + c];
                    let then = states[next * state_dim + c];
                    actions[f * state_dim + c] = if absolute.contains(&c) {
                        then
                    } else if next == f {
                        0.0
                    } else if angles.contains(&c) {
                        wrap_angle(then - now)
                    } else {
                        then - now
                    };
                }
            }
            actions
        }
    };
    Ok(Aligned {
        first_tick: first,
        frames,
        states,
        actions,
    })
}

/// Wraps an angle difference to [-pi, pi].
#[must_use]
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut x = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if x <= -std::f64::consts::PI {
        x += two_pi;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn select(stamps: &[i64], ticks_end: i64) -> (Vec<Shown>, Vec<(usize, i64)>) {
        let grid = TickGrid {
            start: stamps[0],
            period: 200 * MS,
        };
        let mut selector = CameraSelector::default();
        let mut emitted = Vec::new();
        for &s in stamps {
            selector
                .push(&grid, s, s, &mut |tick, data| emitted.push((tick, data)))
                .unwrap();
        }
        let ticks = grid.ticks_until(ticks_end);
        selector.finish(ticks, &mut |tick, data| emitted.push((tick, data)));
        (selector.shown, emitted)
    }

    #[test]
    fn fifteen_hertz_camera_gives_one_frame_per_tick() {
        let stamps: Vec<i64> = (0..120).map(|k| k * 1_000_000_000 / 15).collect();
        let (shown, emitted) = select(&stamps, *stamps.last().unwrap());
        assert_eq!(shown.len(), 40);
        assert_eq!(emitted.len(), 40);
        // Tick n shows frame 3n exactly (stamps coincide with ticks).
        assert!(
            emitted
                .iter()
                .enumerate()
                .all(|(n, (tick, s))| *tick == n && *s == stamps[3 * n])
        );
    }

    #[test]
    fn a_gap_repeats_the_last_frame() {
        // 10 Hz with frames 3.1..3.5 s missing.
        let stamps: Vec<i64> = (0..80)
            .filter(|k| !(31..=35).contains(k))
            .map(|k| k * 100 * MS)
            .collect();
        let (shown, emitted) = select(&stamps, *stamps.last().unwrap());
        assert_eq!(shown.len(), 40);
        assert_eq!(emitted.len(), 38);
        assert_eq!(shown[16], Shown::Repeat { stamp: 3000 * MS });
        assert_eq!(shown[17], Shown::Repeat { stamp: 3000 * MS });
    }

    #[test]
    fn non_monotonic_frames_are_refused() {
        let grid = TickGrid {
            start: 0,
            period: 200 * MS,
        };
        let mut selector = CameraSelector::default();
        selector.push(&grid, 100 * MS, (), &mut |_, ()| {}).unwrap();
        let error = selector
            .push(&grid, 50 * MS, (), &mut |_, ()| {})
            .unwrap_err();
        assert!(
            matches!(error, Backwards::Frame { frame: 1, .. }),
            "{error:?}"
        );
        assert!(
            error.to_string().contains("before the previous frame"),
            "{error}"
        );
    }

    fn stream(topic: &str, period_ms: i64, start_ms: i64, count: i64) -> NumericStream {
        NumericStream {
            topic: topic.into(),
            samples: (0..count)
                .map(|k| ((start_ms + k * period_ms) * MS, vec![k as f64]))
                .collect(),
            width: 1,
        }
    }

    #[test]
    fn states_hold_and_dropouts_fail() {
        let grid = TickGrid {
            start: 0,
            period: 200 * MS,
        };
        let shown: Vec<Shown> = (0..5)
            .map(|n| Shown::New {
                stamp: n * 200 * MS,
                frame: n as usize,
            })
            .collect();
        let cams = [Track {
            topic: "/cam",
            shown: shown.as_slice(),
            span: Some((0, 800 * MS)),
        }];
        let state = [stream("/state", 20, 0, 50)];
        let aligned = align(
            &grid,
            5,
            &cams,
            &state,
            &[],
            &ActionRule::FromState {
                absolute: vec![],
                angles: vec![],
            },
            500 * MS,
        )
        .unwrap();
        assert_eq!(aligned.states, vec![0.0, 10.0, 20.0, 30.0, 40.0]);
        assert_eq!(aligned.actions, vec![10.0, 10.0, 10.0, 10.0, 0.0]);
        // A state stream that stops at 0.3 s is stale by 0.5 s at tick 0.8 s.
        let short = [stream("/state", 20, 0, 16)];
        let error = align(
            &grid,
            5,
            &cams,
            &short,
            &[],
            &ActionRule::Commands,
            400 * MS,
        )
        .unwrap_err();
        let Skip::Stale {
            what, topic, gap_s, ..
        } = &error
        else {
            panic!("{error:?}")
        };
        assert_eq!((*what, topic.as_str()), ("state topic", "/state"));
        assert!(*gap_s > 0.4, "{error}");
        // A late state stream drops the leading ticks.
        let late = [stream("/state", 20, 250, 50)];
        let aligned = align(
            &grid,
            5,
            &cams,
            &late,
            &[stream("/cmd", 200, 0, 5)],
            &ActionRule::Commands,
            500 * MS,
        )
        .unwrap();
        assert_eq!((aligned.first_tick, aligned.frames), (2, 3));
    }

    #[test]
    fn angles_wrap() {
        assert!((wrap_angle(6.2) - (6.2 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-12);
    }
}
