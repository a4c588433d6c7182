//! From messages to an episode's data: a camera message's pixels as a frame input, frames
//! offered to their camera's selector on the tick grid (the grid starts at the first
//! camera's first frame; other cameras' earlier frames wait for it), state and action
//! readings pushed to their parts, and a finished episode aligned to the control rate and
//! handed to the sink as its plan.

use grifdata_format::SourceRange;

use super::episode::{Episode, FileReader};
use crate::align::{self, ActionRule, NumericStream, TickGrid};
use crate::cdr::RosMessage;
use crate::frame::{FrameError, FrameInput};
use crate::recipe::StreamTopic;
use crate::skip::Skip;
use crate::source::numeric::{self, Part};
use crate::source::{EpisodeHandle, EpisodePlan, Sink};

/// Closing an episode: its frames, state and actions aligned into its plan.
impl FileReader<'_> {
    /// Ends `episode` (at `end` when a marker ended it): its cameras' last frames shown, its
    /// state and actions aligned to the ticks, and its plan, or the reason it is skipped,
    /// handed to the sink.
    #[allow(
        clippy::too_many_lines,
        reason = "the steps of closing an episode, in order"
    )]
    pub(super) fn finish_episode(
        &mut self,
        mut episode: Episode,
        ctx: &mut dyn Sink,
        end: Option<u64>,
    ) {
        let range = if self.recipe.episodes.boundary_topic.is_some()
            || self.recipe.episodes.metadata_name.is_some()
        {
            SourceRange::Time {
                start_nanos: episode.start_log,
                end_nanos: end.unwrap_or(episode.end_log),
            }
        } else {
            SourceRange::Whole
        };
        let label = crate::source::episode_label(&range);
        let fail = |ctx: &dyn Sink, reason: Skip| ctx.problem_at(&label, reason, true);
        if let Some(failure) = episode.failure.take() {
            let p = fail(ctx, failure);
            ctx.end(episode.handle, Err(p));
            return;
        }
        let Some(grid) = episode.grid else {
            let topic = self
                .recipe
                .cameras
                .first()
                .map_or(String::new(), |c| c.topic.clone());
            let p = fail(ctx, Skip::NoCamera { topic });
            ctx.end(episode.handle, Err(p));
            return;
        };
        let last = episode.selectors[0].last_stamp().unwrap_or(grid.start);
        let ticks = grid.ticks_until(last);
        let mut handle = episode.handle;
        for (camera, selector) in episode.selectors.iter_mut().enumerate() {
            selector.finish(ticks, &mut |tick, (input, label)| {
                ctx.frame(&mut handle, camera, tick, input, label);
            });
        }
        let cameras: Vec<align::Track<'_>> = self
            .recipe
            .cameras
            .iter()
            .zip(&episode.selectors)
            .map(|(c, s)| align::Track {
                topic: c.topic.as_str(),
                shown: s.shown.as_slice(),
                span: s.span(),
            })
            .collect();
        let (state_names, state_streams) =
            self.finish_parts(&self.recipe.state, std::mem::take(&mut episode.state), ctx);
        let (command_names, action_streams) = self.finish_parts(
            &self.recipe.action,
            std::mem::take(&mut episode.action),
            ctx,
        );
        let rule = if self.recipe.action_from_state {
            let absolute = state_names
                .iter()
                .enumerate()
                .filter(|(_, n)| self.recipe.absolute_action_components.contains(n))
                .map(|(i, _)| i)
                .collect();
            let angles = state_names
                .iter()
                .enumerate()
                .filter(|(_, n)| ["roll", "pitch", "yaw"].contains(&n.as_str()))
                .map(|(i, _)| i)
                .collect();
            ActionRule::FromState { absolute, angles }
        } else {
            ActionRule::Commands
        };
        let staleness = (self.recipe.max_staleness_s * 1e9) as i64;
        let aligned = align::align(
            &grid,
            ticks,
            &cameras,
            &state_streams,
            &action_streams,
            &rule,
            staleness,
        );
        let aligned = match aligned {
            Ok(a) => a,
            Err(e) => {
                let p = fail(ctx, e);
                ctx.end(handle, Err(p));
                return;
            }
        };
        let action_names = if self.recipe.action_from_state {
            state_names.clone()
        } else {
            command_names
        };
        let state_dim = aligned.states.len() / aligned.frames.max(1);
        let action_dim = aligned.actions.len() / aligned.frames.max(1);
        if state_names.len() != state_dim || action_names.len() != action_dim {
            let p = fail(
                ctx,
                Skip::NamesMismatch {
                    state_names: state_names.len(),
                    state_dim,
                    action_names: action_names.len(),
                    action_dim,
                },
            );
            ctx.end(handle, Err(p));
            return;
        }
        let (instruction, variants) = self.instruction(episode.instruction.take(), ctx);
        let plan = EpisodePlan {
            range,
            source_kind: self.source_kind(),
            scene_id: self.scene(),
            instruction,
            instruction_variants: variants,
            cameras: self.recipe.cameras.iter().map(|c| c.name.clone()).collect(),
            state_names,
            action_names,
            first_tick: aligned.first_tick,
            frames: aligned.frames,
            shown: episode.selectors.iter().map(|s| s.shown.clone()).collect(),
            states: aligned.states.iter().map(|v| *v as f32).collect(),
            actions: aligned.actions.iter().map(|v| *v as f32).collect(),
        };
        ctx.end(handle, Ok(plan));
    }

    /// The names and streams of an episode's parts, in the recipe's order; names the
    /// recipe's `names` leave out are said once per topic.
    fn finish_parts(
        &self,
        specs: &[StreamTopic],
        parts: Vec<Part>,
        ctx: &dyn Sink,
    ) -> (Vec<String>, Vec<NumericStream>) {
        let (mut names, mut streams) = (Vec::new(), Vec::new());
        for (spec, part) in specs.iter().zip(parts) {
            let done = part.finish(spec);
            if !done.left_out.is_empty() {
                ctx.note_once(
                    format!("left-out-names:{}", spec.topic),
                    format!(
                        "{}: {} also carries {}, which the recipe's names leave out: not ingested",
                        self.path.display(),
                        spec.topic,
                        done.left_out.join(", ")
                    ),
                );
            }
            names.extend(done.names);
            streams.extend(done.streams);
        }
        (names, streams)
    }
}

/// The frame a camera message holds: a raw image's pixels with their layout, or a compressed
/// image's bytes, moved out of the message when `single` (its topic has no other role) and
/// copied otherwise. `None` for a message that is no image; the problem for a raw image
/// whose size, step or encoding cannot be read.
pub(super) fn frame_input(
    message: &mut RosMessage,
    single: bool,
) -> Option<Result<FrameInput, FrameError>> {
    let take = |data: &mut Vec<u8>| {
        if single {
            std::mem::take(data)
        } else {
            data.clone()
        }
    };
    match message {
        RosMessage::Image {
            height,
            width,
            encoding,
            is_bigendian,
            step,
            data,
            ..
        } => {
            if let Some(problem) =
                crate::frame::raw_image_problem(*width, *height, encoding, *step, data.len())
            {
                return Some(Err(problem));
            }
            Some(Ok(FrameInput::Raw {
                width: *width,
                height: *height,
                encoding: encoding.clone(),
                step: *step,
                is_bigendian: *is_bigendian,
                data: take(data),
            }))
        }
        RosMessage::CompressedImage { data, .. } => Some(Ok(FrameInput::Encoded(take(data)))),
        _ => None,
    }
}

/// Offers a frame of camera `camera` to its selector; the first camera's first frame starts
/// the tick grid, and another camera's frames before it are held until then. A frame stamped
/// before the previous one fails the episode.
pub(super) fn push_frame(
    episode: &mut Episode,
    camera: usize,
    topic: &str,
    stamp: i64,
    input: FrameInput,
    label: String,
    ctx: &mut dyn Sink,
) {
    let fps = ctx.fps();
    if episode.grid.is_none() {
        if camera != 0 {
            episode.before_grid[camera] = Some((stamp, input, label));
            return;
        }
        episode.grid = Some(TickGrid {
            start: stamp,
            period: 1_000_000_000 / i64::from(fps),
        });
    }
    let Some(grid) = episode.grid else { return };
    let mut handle = std::mem::replace(&mut episode.handle, EpisodeHandle::placeholder());
    if camera == 0 {
        // Frames of other cameras that came before the grid existed.
        for (other, held) in episode.before_grid.iter_mut().enumerate() {
            if let Some((s, i, l)) = held.take() {
                let mut emit_other = |tick: usize, (input, label): (FrameInput, String)| {
                    ctx.frame(&mut handle, other, tick, input, label);
                };
                let _ = episode.selectors[other].push(&grid, s, (i, l), &mut emit_other);
            }
        }
    }
    let mut emit = |tick: usize, (input, label): (FrameInput, String)| {
        ctx.frame(&mut handle, camera, tick, input, label);
    };
    if let Err(e) = episode.selectors[camera].push(&grid, stamp, (input, label), &mut emit)
        && episode.failure.is_none()
    {
        episode.failure = Some(Skip::NotMonotonic {
            topic: topic.to_owned(),
            detail: e,
        });
    }
    episode.handle = handle;
}

/// Pushes a state (`state`) or action reading of part `i` to the episode; a reading that
/// cannot be taken fails the episode.
pub(super) fn push_numeric(
    episode: &mut Episode,
    state: bool,
    i: usize,
    spec: &StreamTopic,
    message: &RosMessage,
    stamp: i64,
) {
    let Some(reading) = numeric::reading(message, spec) else {
        return;
    };
    let part = if state {
        &mut episode.state[i]
    } else {
        &mut episode.action[i]
    };
    if let Err(reason) = part.push(spec, reading, stamp)
        && episode.failure.is_none()
    {
        episode.failure = Some(reason);
    }
}
