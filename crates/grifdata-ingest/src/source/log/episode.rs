//! The episode state machine of one read of a log: records routed to the roles their
//! channel has under the mapping, episodes begun and ended (one a file, or cut at boundary
//! messages or metadata intervals), messages outside any episode counted, and the end of the
//! pass (cut short, corrupt, cancelled) turned into the right problem.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use mcap::records::Record;

use super::convert::{frame_input, push_frame, push_numeric};
use super::mapping::mapped_topics;
use super::{Feed, LogScan, MetadataRecord, PassEnd, Role};
use crate::align::{CameraSelector, TickGrid};
use crate::cdr::{self, RosMessage};
use crate::frame::FrameInput;
use crate::recipe::{CameraTopic, McapRecipe, StreamTopic, TimeBase, TopicInfo};
use crate::skip::Skip;
use crate::source::numeric::Part;
use crate::source::{EpisodeHandle, Scanned, Sink};

/// A channel of the log: its topic, schema and message encoding, and its roles.
struct Channel {
    topic: String,
    schema: String,
    encoding: String,
    roles: Vec<Role>,
}

/// An episode being read: its time span, its cameras' selections, its state and action
/// samples, and the first reason it cannot be kept.
pub(super) struct Episode {
    pub(super) handle: EpisodeHandle,
    pub(super) start_log: u64,
    pub(super) end_log: u64,
    pub(super) grid: Option<TickGrid>,
    pub(super) selectors: Vec<CameraSelector<(FrameInput, String)>>,
    pub(super) before_grid: Vec<Option<(i64, FrameInput, String)>>,
    pub(super) state: Vec<Part>,
    pub(super) action: Vec<Part>,
    pub(super) instruction: Option<String>,
    pub(super) failure: Option<Skip>,
    pub(super) messages: u64,
}

/// Reads one log into episodes from its records, after its scan, keeping the cameras
/// `cameras` (indices into the mapping's cameras) under the dataset's names.
pub(crate) fn read(
    path: &Path,
    scanned: Scanned,
    cameras: &[usize],
    sink: &mut dyn Sink,
    feed: &mut Feed<'_>,
) {
    let (Ok(scan), Some(mut map)) = (scanned.detail.downcast::<LogScan>(), scanned.recipe) else {
        unreachable!("a log's scan holds its LogScan and its mapping")
    };
    map.cameras = cameras
        .iter()
        .enumerate()
        .filter_map(|(k, &i)| {
            map.cameras.get(i).map(|c| CameraTopic {
                name: crate::source::camera_name(k),
                topic: c.topic.clone(),
            })
        })
        .collect();
    let LogScan {
        topics, metadata, ..
    } = *scan;
    let mut reader = FileReader::new(path, map, &topics, metadata, sink);
    reader.run(sink, feed);
}

/// One read of a log: the mapping it applies, the channels seen so far and the episode
/// being read.
pub(super) struct FileReader<'p> {
    pub(super) path: &'p Path,
    pub(super) recipe: McapRecipe,
    pub(super) metadata: Vec<MetadataRecord>,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, Channel>,
    current: Option<Episode>,
    episodes_started: usize,
    outside_messages: u64,
    latency_ns: i64,
}

impl<'p> FileReader<'p> {
    /// A read of `path` with the mapping `recipe`; says which mapped topics the file lacks.
    fn new(
        path: &'p Path,
        recipe: McapRecipe,
        topics: &[TopicInfo],
        metadata: Vec<MetadataRecord>,
        ctx: &dyn Sink,
    ) -> Self {
        for missing in mapped_topics(&recipe)
            .into_iter()
            .filter(|t| !topics.is_empty() && !topics.iter().any(|x| &x.topic == t))
        {
            ctx.note(format!(
                "{}: mapped topic {missing} is not in the file",
                path.display()
            ));
        }
        Self {
            path,
            latency_ns: (recipe.log_time_latency_s * 1e9) as i64,
            recipe,
            metadata,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            current: None,
            episodes_started: 0,
            outside_messages: 0,
        }
    }

    /// Reads every record `feed` gives into episodes, then ends the last one and says what
    /// the pass ended with (a cut, corrupt data, no episode, messages dropped).
    fn run(&mut self, ctx: &mut dyn Sink, feed: &mut Feed<'_>) {
        let by_boundary = self.recipe.episodes.boundary_topic.is_some();
        let intervals = self.metadata_intervals();
        if !by_boundary && intervals.is_empty() {
            self.start_episode(ctx, 0);
        }
        let mut bytes = 0_u64;
        let mut on_bytes = |b: &[u8]| {
            bytes += b.len() as u64;
        };
        let mut stop = false;
        let end = {
            let mut on_record = |record: Record<'_>| -> bool {
                if ctx.cancelled() {
                    stop = true;
                    return false;
                }
                self.on_record(record, ctx, &intervals);
                true
            };
            feed(&mut on_bytes, &mut on_record)
        };
        ctx.add_bytes(bytes);
        if stop {
            return;
        }
        match end {
            Err(e) => {
                if let Some(mut episode) = self.current.take() {
                    episode.failure = Some(Skip::Unreadable {
                        format: "log",
                        cause: e,
                    });
                    self.finish_episode(episode, ctx, None);
                }
                return;
            }
            Ok(PassEnd::Cut { offset, cause }) => {
                // A recorder that crashed: keep what was whole, say so.
                let kept = self.current.as_ref().map_or(0, |e| e.messages);
                ctx.problem(ctx.problem_at(
                    &format!("data after byte {offset}"),
                    Skip::Truncated {
                        offset,
                        kept,
                        cause,
                    },
                    false,
                ));
            }
            Ok(PassEnd::Corrupt { offset, cause }) => {
                if let Some(mut episode) = self.current.take() {
                    episode.failure = Some(Skip::Corrupt { offset, cause });
                    self.finish_episode(episode, ctx, None);
                } else {
                    ctx.problem(ctx.problem_at(
                        &format!("data near byte {offset}"),
                        Skip::Corrupt { offset, cause },
                        false,
                    ));
                }
            }
            Ok(PassEnd::Done { .. }) => {}
        }
        if let Some(episode) = self.current.take() {
            if by_boundary {
                ctx.note(format!(
                    "{}: the last episode has no end marker; it ends with the file",
                    self.path.display()
                ));
            }
            self.finish_episode(episode, ctx, None);
        }
        if self.episodes_started == 0 {
            ctx.problem(ctx.problem_at("episodes", Skip::NoEpisode { by_boundary }, true));
        }
        if self.outside_messages > 0 {
            ctx.note(format!(
                "{}: {} messages outside any episode were dropped",
                self.path.display(),
                self.outside_messages
            ));
        }
    }

    /// The episodes the recipe's metadata records give (`start_ns`, `end_ns`, the record),
    /// by start; none when the recipe names no such record.
    fn metadata_intervals(&self) -> Vec<(u64, u64, BTreeMap<String, String>)> {
        let Some(name) = &self.recipe.episodes.metadata_name else {
            return Vec::new();
        };
        let mut out: Vec<(u64, u64, BTreeMap<String, String>)> = self
            .metadata
            .iter()
            .filter(|(n, _)| n == name)
            .filter_map(|(_, m)| {
                let start = m.get("start_ns")?.parse().ok()?;
                let end = m.get("end_ns")?.parse().ok()?;
                Some((start, end, m.clone()))
            })
            .collect();
        out.sort_by_key(|(s, _, _)| *s);
        out
    }

    /// Begins an episode at `log_time`, with an empty selection for each camera.
    fn start_episode(&mut self, ctx: &mut dyn Sink, log_time: u64) {
        self.episodes_started += 1;
        let cameras = self.recipe.cameras.len();
        let parts = |specs: &[StreamTopic]| -> Vec<Part> { specs.iter().map(Part::new).collect() };
        self.current = Some(Episode {
            handle: ctx.begin(),
            start_log: log_time,
            end_log: log_time,
            grid: None,
            selectors: (0..cameras).map(|_| CameraSelector::default()).collect(),
            before_grid: vec![None; cameras],
            state: parts(&self.recipe.state),
            action: if self.recipe.action_from_state {
                Vec::new()
            } else {
                parts(&self.recipe.action)
            },
            instruction: None,
            failure: None,
            messages: 0,
        });
    }

    /// One record: a schema or a channel is remembered, a message of a mapped channel is
    /// decoded and taken (one that cannot be decoded fails the episode or is a problem).
    fn on_record(
        &mut self,
        record: Record<'_>,
        ctx: &mut dyn Sink,
        intervals: &[(u64, u64, BTreeMap<String, String>)],
    ) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let roles = self.roles_of(&c.topic);
                let schema = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                self.channels.insert(
                    c.id,
                    Channel {
                        topic: c.topic,
                        schema,
                        encoding: c.message_encoding,
                        roles,
                    },
                );
            }
            Record::Message { header, data } => {
                let Some(channel) = self.channels.get(&header.channel_id) else {
                    return;
                };
                if channel.roles.is_empty() {
                    return;
                }
                if !cdr::is_decodable(&channel.encoding) {
                    let topic = channel.topic.clone();
                    let encoding = channel.encoding.clone();
                    if let Some(e) = self.current.as_mut()
                        && e.failure.is_none()
                    {
                        e.failure = Some(Skip::NotCdr { topic, encoding });
                    }
                    return;
                }
                let decoded = match cdr::decode_as(&channel.encoding, &channel.schema, &data) {
                    Ok(Some(m)) => m,
                    Ok(None) => {
                        let (topic, schema) = (channel.topic.clone(), channel.schema.clone());
                        if let Some(e) = self.current.as_mut()
                            && e.failure.is_none()
                        {
                            e.failure = Some(Skip::UnmappableType { topic, schema });
                        }
                        return;
                    }
                    Err(e) => {
                        ctx.problem(ctx.problem_at(
                            &format!(
                                "topic {} message {} (log time {} ns)",
                                channel.topic, header.sequence, header.log_time
                            ),
                            Skip::Undecodable { cause: e },
                            false,
                        ));
                        return;
                    }
                };
                let roles = channel.roles.clone();
                let topic = channel.topic.clone();
                self.on_message(
                    &roles,
                    &topic,
                    header.log_time,
                    header.sequence,
                    decoded,
                    ctx,
                    intervals,
                );
            }
            _ => {}
        }
    }

    /// Ends and begins episodes at a message: at a boundary topic's start or end marker, or
    /// where its log time enters or leaves a metadata interval. True when the message is a
    /// boundary marker and nothing else.
    fn cut(
        &mut self,
        roles: &[Role],
        message: &RosMessage,
        log_time: u64,
        ctx: &mut dyn Sink,
        intervals: &[(u64, u64, BTreeMap<String, String>)],
    ) -> bool {
        if roles.contains(&Role::Boundary) {
            if let RosMessage::Text(text) = message {
                let start = self
                    .recipe
                    .episodes
                    .start
                    .as_deref()
                    .unwrap_or("episode_start");
                let end = self.recipe.episodes.end.as_deref().unwrap_or("episode_end");
                if text.trim() == start {
                    if let Some(episode) = self.current.take() {
                        self.finish_episode(episode, ctx, None);
                    }
                    self.start_episode(ctx, log_time);
                } else if text.trim() == end
                    && let Some(mut episode) = self.current.take()
                {
                    episode.end_log = log_time;
                    self.finish_episode(episode, ctx, Some(log_time));
                }
            }
            if roles.len() == 1 {
                return true;
            }
        }
        if !intervals.is_empty() {
            let inside = intervals
                .iter()
                .position(|(s, e, _)| (*s..=*e).contains(&log_time));
            let current_start = self.current.as_ref().map(|e| e.start_log);
            match inside {
                Some(i) if current_start != Some(intervals[i].0) => {
                    if let Some(episode) = self.current.take() {
                        self.finish_episode(episode, ctx, None);
                    }
                    self.start_episode(ctx, intervals[i].0);
                    if let Some(e) = self.current.as_mut() {
                        e.end_log = intervals[i].1;
                    }
                }
                Some(_) => {}
                None => {
                    if let Some(episode) = self.current.take() {
                        self.finish_episode(episode, ctx, None);
                    }
                }
            }
        }
        false
    }

    /// One decoded message of a mapped channel: episodes cut first, then each of its roles'
    /// data taken into the current episode (a frame, a state or action reading, the
    /// instruction); a message outside any episode is counted and dropped.
    #[allow(clippy::too_many_arguments, reason = "one message with its context")]
    #[allow(
        clippy::needless_pass_by_value,
        reason = "the decoded message ends here"
    )]
    fn on_message(
        &mut self,
        roles: &[Role],
        topic: &str,
        log_time: u64,
        sequence: u32,
        mut message: RosMessage,
        ctx: &mut dyn Sink,
        intervals: &[(u64, u64, BTreeMap<String, String>)],
    ) {
        // Episode boundaries first.
        if self.cut(roles, &message, log_time, ctx, intervals) {
            return;
        }
        let time_base = self.recipe.time;
        let latency = self.latency_ns;
        let recipe = &self.recipe;
        let Some(episode) = self.current.as_mut() else {
            self.outside_messages += 1;
            return;
        };
        episode.messages += 1;
        if intervals.is_empty() {
            episode.end_log = episode.end_log.max(log_time);
        }
        let stamp = match (time_base, message.stamp()) {
            (TimeBase::Header, Some(s)) if s != 0 => s,
            _ => log_time as i64 - latency,
        };
        for role in roles {
            match *role {
                Role::Camera(camera) => {
                    // A camera topic has one role: its pixels move into the frame, no copy.
                    let input = match frame_input(&mut message, roles.len() == 1) {
                        Some(Ok(input)) => input,
                        Some(Err(problem)) => {
                            ctx.problem(ctx.problem_at(
                                &format!("topic {topic} message {sequence} (stamp {stamp} ns)"),
                                Skip::BadImage(problem),
                                false,
                            ));
                            continue;
                        }
                        None => continue,
                    };
                    let index = episode.selectors[camera].frames()
                        + usize::from(episode.before_grid[camera].is_some());
                    let label = format!(
                        "topic {topic} frame {index} of the episode (sequence {sequence}, stamp {stamp} ns)"
                    );
                    push_frame(episode, camera, topic, stamp, input, label, ctx);
                }
                Role::State(i) => {
                    push_numeric(episode, true, i, &recipe.state[i], &message, stamp);
                }
                Role::Action(i) => {
                    push_numeric(episode, false, i, &recipe.action[i], &message, stamp);
                }
                Role::Instruction => {
                    if let RosMessage::Text(text) = &message
                        && episode.instruction.is_none()
                        && !text.trim().is_empty()
                    {
                        episode.instruction = Some(text.trim().to_owned());
                    }
                }
                Role::Boundary => {}
            }
        }
    }
}
