//! ROS 2 logs as records (schemas, channels, messages, metadata), from an MCAP file or a
//! rosbag2 bag: the topic mapping (the recipe's or inferred), the layout the scan reports, and
//! the episodes, cut, mapped and aligned to the control rate.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use grifdata_format::{SourceKind, SourceRange};
use mcap::records::Record;

use super::lang::task_and_variants;
use super::numeric::{self, Census, Part};
use super::{EpisodeHandle, EpisodePlan, Layout, Scanned, Sink};
use crate::align::{self, ActionRule, CameraSelector, NumericStream, TickGrid};
use crate::cdr::{self, RosMessage};
use crate::frame::FrameInput;
use crate::log_error::LogError;
use crate::recipe::{
    self, CameraTopic, InstructionSource, McapRecipe, Recipe, StreamTopic, TimeBase, TopicInfo,
};
use crate::skip::Skip;

/// A metadata record.
pub type MetadataRecord = (String, BTreeMap<String, String>);

/// What a pass over a log's records ended with.
#[derive(Debug)]
pub(crate) enum PassEnd {
    /// Every record was read, or the caller stopped the pass; `offset` bytes consumed.
    Done {
        /// Bytes consumed.
        offset: u64,
    },
    /// The file ends inside a record (a recorder that crashed): what came before is whole.
    Cut {
        /// Bytes consumed: the start of the record cut short.
        offset: u64,
        /// The reader's error.
        cause: LogError,
    },
    /// Corrupt data before the end: reading stopped there.
    Corrupt {
        /// Where reading stopped.
        offset: u64,
        /// The reader's error.
        cause: LogError,
    },
}

impl PassEnd {
    /// Bytes consumed.
    pub(crate) fn offset(&self) -> u64 {
        match self {
            Self::Done { offset } | Self::Cut { offset, .. } | Self::Corrupt { offset, .. } => {
                *offset
            }
        }
    }

    /// The same end `skipped` bytes further on, its error in `path` (a file of a bag folder).
    pub(crate) fn after(self, skipped: u64, path: &Path) -> Self {
        match self {
            Self::Done { offset } => Self::Done {
                offset: offset + skipped,
            },
            Self::Cut { offset, cause } => Self::Cut {
                offset: offset + skipped,
                cause: cause.in_file(path),
            },
            Self::Corrupt { offset, cause } => Self::Corrupt {
                offset: offset + skipped,
                cause: cause.in_file(path),
            },
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Camera(usize),
    State(usize),
    Action(usize),
    Instruction,
    Boundary,
}

struct Channel {
    topic: String,
    schema: String,
    encoding: String,
    roles: Vec<Role>,
}

struct Episode {
    handle: EpisodeHandle,
    start_log: u64,
    end_log: u64,
    grid: Option<TickGrid>,
    selectors: Vec<CameraSelector<(FrameInput, String)>>,
    before_grid: Vec<Option<(i64, FrameInput, String)>>,
    state: Vec<Part>,
    action: Vec<Part>,
    instruction: Option<String>,
    failure: Option<Skip>,
    messages: u64,
}

/// Metadata keys that hold an episode's instruction, in the order they are tried
/// (case-insensitively) when the recipe names none.
pub const METADATA_INSTRUCTION_KEYS: &[&str] = &[
    "language_instruction",
    "natural_language_instruction",
    "instruction",
    "task",
    "lang",
    "prompt",
];

/// The metadata record in which rosbag2's mcap storage keeps its own `metadata.yaml`
/// (`serialized_metadata`): a description of the bag, never an instruction.
const ROSBAG2_METADATA_RECORD: &str = "rosbag2";

/// What a first pass over a log learns.
#[derive(Debug, Clone)]
pub(crate) struct LogScan {
    /// Channels and their schema names.
    pub(crate) topics: Vec<TopicInfo>,
    /// Metadata records.
    pub(crate) metadata: Vec<MetadataRecord>,
    /// `blake3:` hash of the log's bytes.
    pub(crate) content_hash: String,
    /// Size in bytes.
    pub(crate) size: u64,
}

/// Something that feeds a log's records (schemas, channels, messages, metadata) in log
/// order, and its bytes: the MCAP file reader, the rosbag2 `SQLite` reader.
pub(crate) type Feed<'f> = dyn FnMut(&mut dyn FnMut(&[u8]), &mut dyn FnMut(Record<'_>) -> bool) -> Result<PassEnd, LogError>
    + 'f;

/// Feeds a log's records from its start until the callback returns false (the scan's look
/// at the first messages).
pub(crate) type Peek<'f> =
    dyn FnMut(&mut dyn FnMut(Record<'_>) -> bool) -> Result<PassEnd, LogError> + 'f;

/// The topic mapping of a log: the recipe's when it names topics, else inferred from the
/// log's topics. The one place a mapping is decided: the run and `--print-config` both get
/// it from a source's scan.
///
/// # Errors
/// When no topic can be the camera or the state.
pub fn mapping(
    topics: &[TopicInfo],
    recipe: Option<&Recipe>,
    fps: u32,
) -> Result<McapRecipe, Skip> {
    let base = recipe.map(|r| r.mcap.clone()).unwrap_or_default();
    if recipe.is_some_and(Recipe::maps_mcap_topics) {
        Ok(base)
    } else {
        recipe::infer(topics, &base, fps)
    }
}

/// The mapping of a log that cannot be mapped whole, inferred as far as its topics allow,
/// in words (what is there, then what is missing), with the partial mapping; `None` when the
/// mapping is complete or comes from the recipe.
pub(crate) fn partial_mapping(
    topics: &[TopicInfo],
    metadata: &[MetadataRecord],
    path: &Path,
    recipe: Option<&Recipe>,
    fps: u32,
) -> Option<(String, McapRecipe)> {
    if recipe.is_some_and(Recipe::maps_mcap_topics) {
        return None;
    }
    let base = recipe.map(|r| r.mcap.clone()).unwrap_or_default();
    let inferred = recipe::infer_partial(topics, &base, fps);
    if inferred.missing.is_empty() {
        return None;
    }
    let missing: Vec<String> = inferred
        .missing
        .iter()
        .map(|m| format!("{m} ({})", m.fix()))
        .collect();
    let words = format!(
        "inferred as far as the topics allow: {}; instruction {}; missing: {}",
        describe(&inferred.recipe),
        instruction_origin(&inferred.recipe, metadata, path),
        missing.join("; ")
    );
    Some((words, inferred.recipe))
}

/// A log's scan for the run: its mapping, its layout (cameras by topic; state and action
/// names from the first message of each mapped stream) and the mapping in words.
pub(crate) fn scanned(
    path: &Path,
    scan: LogScan,
    recipe: Option<&Recipe>,
    fps: u32,
    peek: &mut Peek<'_>,
) -> Result<Scanned, Skip> {
    let map = mapping(&scan.topics, recipe, fps)?;
    let names = first_names(&map, peek);
    let origin = if recipe.is_some_and(Recipe::maps_mcap_topics) {
        "mapping from the recipe"
    } else {
        "inferred mapping"
    };
    let mut words = format!(
        "{origin}: {}; instruction {}",
        describe(&map),
        instruction_origin(&map, &scan.metadata, path)
    );
    for line in &names.sources {
        words.push_str("; ");
        words.push_str(line);
    }
    Ok(Scanned {
        content_hash: scan.content_hash.clone(),
        size: scan.size,
        layout: Layout {
            cameras: map.cameras.iter().map(|c| c.topic.clone()).collect(),
            state_names: names.state,
            action_names: names.action,
        },
        mapping: words,
        recipe: Some(map),
        detail: Box::new(scan),
    })
}

/// State and action component names from the start of each mapped stream (its first
/// message, or for a topic read by name the union over its census window), and for each
/// topic read by name where its components come from; `None` for a part whose streams do
/// not all have a decodable message.
fn first_names(map: &McapRecipe, peek: &mut Peek<'_>) -> FirstNames {
    let specs: Vec<(bool, usize, &StreamTopic)> = map
        .state
        .iter()
        .enumerate()
        .map(|(i, s)| (true, i, s))
        .chain(
            map.action
                .iter()
                .enumerate()
                .filter(|_| !map.action_from_state)
                .map(|(i, s)| (false, i, s)),
        )
        .collect();
    let mut censuses: Vec<Census> = vec![Census::default(); specs.len()];
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, (String, String, String, Option<String>)> = HashMap::new();
    let mut on_record = |record: Record<'_>| -> bool {
        match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let caller = c.metadata.get("callerid").cloned();
                channels.insert(c.id, (c.topic, schema, c.message_encoding, caller));
            }
            Record::Message { header, data } => {
                let Some((topic, schema, encoding, caller)) = channels.get(&header.channel_id)
                else {
                    return true;
                };
                let mut decoded = None;
                for ((_, _, spec), census) in specs.iter().zip(censuses.iter_mut()) {
                    if &spec.topic != topic || census.complete_at(header.log_time) {
                        continue;
                    }
                    if decoded.is_none() {
                        decoded = Some(cdr::decode_as(encoding, schema, &data));
                    }
                    if let Some(Ok(Some(message))) = &decoded
                        && let Some(reading) = numeric::reading(message, spec)
                    {
                        census.take(&reading, header.log_time, caller.as_deref());
                    }
                }
                return !censuses.iter().all(|c| c.complete_at(header.log_time));
            }
            _ => {}
        }
        true
    };
    if !specs.is_empty() {
        let _ = peek(&mut on_record);
    }
    let mut state: Vec<Option<Vec<String>>> = vec![None; map.state.len()];
    let mut action: Vec<Option<Vec<String>>> = vec![None; map.action.len()];
    let mut sources = Vec::new();
    for ((is_state, i, spec), census) in specs.iter().zip(&censuses) {
        if !census.seen() {
            continue;
        }
        let slot = if *is_state {
            &mut state[*i]
        } else {
            &mut action[*i]
        };
        *slot = Some(census.names(spec));
        if let Some(words) = census.describe(spec) {
            let part = if *is_state { "state" } else { "action" };
            sources.push(format!("{part} {}: {words}", spec.topic));
        }
    }
    let join = |parts: Vec<Option<Vec<String>>>| -> Option<Vec<String>> {
        parts.into_iter().try_fold(Vec::new(), |mut all, part| {
            all.extend(part?);
            Some(all)
        })
    };
    let state_names = join(state);
    let action_names = if map.action_from_state {
        state_names.clone()
    } else {
        join(action)
    };
    FirstNames {
        state: state_names,
        action: action_names,
        sources,
    }
}

/// What the scan learns of the numeric parts from the start of a log.
struct FirstNames {
    state: Option<Vec<String>>,
    action: Option<Vec<String>>,
    /// For each topic read by name: where its components come from, in words.
    sources: Vec<String>,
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
                name: super::camera_name(k),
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

fn describe(r: &McapRecipe) -> String {
    let list = |streams: &[StreamTopic]| -> String {
        streams
            .iter()
            .map(|s| s.topic.as_str())
            .collect::<Vec<_>>()
            .join(" + ")
    };
    let or_none = |text: String| {
        if text.is_empty() {
            "none".to_owned()
        } else {
            text
        }
    };
    let mut parts = vec![
        format!(
            "cameras {}",
            or_none(
                r.cameras
                    .iter()
                    .map(|c| format!("{}={}", c.name, c.topic))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        ),
        format!("state {}", or_none(list(&r.state))),
    ];
    if r.action_from_state {
        parts.push("action from state deltas (no recorded command topic)".into());
    } else {
        parts.push(format!("action (recorded commands) {}", list(&r.action)));
    }
    if let Some(t) = &r.episodes.boundary_topic {
        parts.push(format!("episodes cut by {t}"));
    }
    parts.join("; ")
}

/// Where a log's instruction will come from, in words, as far as the scan can tell.
fn instruction_origin(map: &McapRecipe, metadata: &[MetadataRecord], path: &Path) -> String {
    if let Some(topic) = &map.instruction.topic {
        return format!("topic {topic}");
    }
    if let Some((_, record, key)) = metadata_instruction(&map.instruction, metadata) {
        return format!("metadata record '{record}', key '{key}'");
    }
    let (sidecar, pattern) = sidecar_path(&map.instruction, path);
    if sidecar.is_file() {
        return format!("sidecar files {pattern}");
    }
    "none (no topic, metadata key or sidecar file: unlabeled)".into()
}

/// The instruction in the metadata: (text, record name, key as written).
fn metadata_instruction(
    source: &InstructionSource,
    metadata: &[MetadataRecord],
) -> Option<(String, String, String)> {
    let keys: Vec<&str> = match &source.metadata_key {
        Some(key) => vec![key.as_str()],
        None => METADATA_INSTRUCTION_KEYS.to_vec(),
    };
    for wanted in keys {
        for (record, entries) in metadata {
            if source.metadata_record.as_ref().is_some_and(|r| r != record) {
                continue;
            }
            for (key, value) in entries {
                if key.eq_ignore_ascii_case(wanted) && !value.trim().is_empty() {
                    return Some((value.trim().to_owned(), record.clone(), key.clone()));
                }
            }
        }
    }
    None
}

/// The sidecar instruction file of a log, and the pattern it came from.
fn sidecar_path(source: &InstructionSource, path: &Path) -> (std::path::PathBuf, String) {
    let pattern = source
        .sidecar
        .clone()
        .unwrap_or_else(|| "{stem}.lang.txt".to_owned());
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    (
        path.with_file_name(pattern.replace("{stem}", &stem)),
        pattern,
    )
}

struct FileReader<'p> {
    path: &'p Path,
    recipe: McapRecipe,
    metadata: Vec<MetadataRecord>,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, Channel>,
    current: Option<Episode>,
    episodes_started: usize,
    outside_messages: u64,
    latency_ns: i64,
}

impl<'p> FileReader<'p> {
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

    fn roles_of(&self, topic: &str) -> Vec<Role> {
        let r = &self.recipe;
        let mut roles = Vec::new();
        for (i, c) in r.cameras.iter().enumerate() {
            if c.topic == topic {
                roles.push(Role::Camera(i));
            }
        }
        for (i, s) in r.state.iter().enumerate() {
            if s.topic == topic {
                roles.push(Role::State(i));
            }
        }
        if !r.action_from_state {
            for (i, s) in r.action.iter().enumerate() {
                if s.topic == topic {
                    roles.push(Role::Action(i));
                }
            }
        }
        if r.instruction.topic.as_deref() == Some(topic) {
            roles.push(Role::Instruction);
        }
        if r.episodes.boundary_topic.as_deref() == Some(topic) {
            roles.push(Role::Boundary);
        }
        roles
    }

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

    #[allow(clippy::too_many_arguments, reason = "one message with its context")]
    #[allow(
        clippy::too_many_lines,
        reason = "one dispatch over the roles of a message"
    )]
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
        if roles.contains(&Role::Boundary) {
            if let RosMessage::Text(text) = &message {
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
                return;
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
                    let single = roles.len() == 1;
                    let take = |data: &mut Vec<u8>| {
                        if single {
                            std::mem::take(data)
                        } else {
                            data.clone()
                        }
                    };
                    let input = match &mut message {
                        RosMessage::Image {
                            height,
                            width,
                            encoding,
                            is_bigendian,
                            step,
                            data,
                            ..
                        } => {
                            if let Some(problem) = crate::frame::raw_image_problem(
                                *width,
                                *height,
                                encoding,
                                *step,
                                data.len(),
                            ) {
                                ctx.problem(ctx.problem_at(
                                    &format!("topic {topic} message {sequence} (stamp {stamp} ns)"),
                                    Skip::BadImage(problem),
                                    false,
                                ));
                                continue;
                            }
                            FrameInput::Raw {
                                width: *width,
                                height: *height,
                                encoding: encoding.clone(),
                                step: *step,
                                is_bigendian: *is_bigendian,
                                data: take(data),
                            }
                        }
                        RosMessage::CompressedImage { data, .. } => FrameInput::Encoded(take(data)),
                        _ => continue,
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

    #[allow(
        clippy::too_many_lines,
        reason = "the steps of closing an episode, in order"
    )]
    fn finish_episode(&mut self, mut episode: Episode, ctx: &mut dyn Sink, end: Option<u64>) {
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
        let label = super::episode_label(&range);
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

    fn metadata_value(&self, key: &str) -> Option<String> {
        self.metadata
            .iter()
            .find_map(|(_, m)| m.get(key).cloned())
            .filter(|v| !v.trim().is_empty())
    }

    /// The episode's instruction and variants, from the first source that has one: the
    /// topic, the metadata, the sidecar file. Says once per kind of origin where it came
    /// from, and once when text metadata was there but none of it was used.
    fn instruction(
        &self,
        from_topic: Option<String>,
        ctx: &dyn Sink,
    ) -> (Option<String>, Vec<String>) {
        let file = self.path.display();
        if from_topic.is_some() {
            if let Some(topic) = &self.recipe.instruction.topic {
                ctx.note_once(
                    format!("instruction-topic:{topic}"),
                    format!("{file}: instructions from topic {topic}"),
                );
            }
            return (from_topic, Vec::new());
        }
        if let Some((value, record, key)) =
            metadata_instruction(&self.recipe.instruction, &self.metadata)
        {
            ctx.note_once(
                format!("instruction-metadata:{record}/{key}"),
                format!("{file}: instructions from metadata record '{record}', key '{key}'"),
            );
            return (Some(value), Vec::new());
        }
        let (sidecar, pattern) = sidecar_path(&self.recipe.instruction, self.path);
        if let Ok(text) = std::fs::read_to_string(&sidecar) {
            if let Some((first, variants)) = task_and_variants(&text) {
                ctx.note_once(
                    format!("instruction-sidecar:{pattern}"),
                    format!("{file}: instructions from sidecar files {pattern}"),
                );
                return (Some(first), variants);
            }
            ctx.note(format!("{}: no instruction line in it", sidecar.display()));
        }
        // Keys with another use (the scene, the source kind, rosbag2's own description of
        // the bag) are no candidates.
        let scene_key = self.recipe.scene.metadata_key.as_deref().unwrap_or("scene");
        let text_keys: Vec<String> = self
            .metadata
            .iter()
            .filter(|(record, _)| record != ROSBAG2_METADATA_RECORD)
            .flat_map(|(record, entries)| {
                entries
                    .iter()
                    .filter(|(k, v)| {
                        v.chars().any(char::is_alphabetic)
                            && !k.eq_ignore_ascii_case(scene_key)
                            && !k.eq_ignore_ascii_case("source_kind")
                    })
                    .map(move |(k, _)| format!("{record}/{k}"))
            })
            .collect();
        if text_keys.is_empty() {
            ctx.note_once(
                "instruction-none".into(),
                format!(
                    "{file}: no instruction (no topic, metadata key or sidecar file): unlabeled"
                ),
            );
        } else {
            ctx.note_once(
                "instruction-unused-metadata".into(),
                format!(
                    "{file}: no instruction found, but its metadata has text under {}; if one \
                     of them is the instruction, name it in a recipe ([mcap.instruction] \
                     metadata_record and metadata_key): unlabeled",
                    text_keys.join(", ")
                ),
            );
        }
        (None, Vec::new())
    }

    fn scene(&self) -> Option<String> {
        let s = &self.recipe.scene;
        let key = s.metadata_key.as_deref().unwrap_or("scene");
        self.metadata_value(key)
            .or_else(|| {
                s.path_pattern
                    .as_deref()
                    .and_then(|p| recipe::match_path_pattern(p, self.path, "scene"))
            })
            .or_else(|| s.value.clone())
    }

    fn source_kind(&self) -> SourceKind {
        let kind = self
            .metadata_value("source_kind")
            .unwrap_or_else(|| self.recipe.source_kind.clone());
        if kind.eq_ignore_ascii_case("scripted") {
            SourceKind::Scripted
        } else {
            SourceKind::Teleop
        }
    }
}

fn mapped_topics(r: &McapRecipe) -> Vec<String> {
    let mut out: Vec<String> = r.cameras.iter().map(|c| c.topic.clone()).collect();
    out.extend(r.state.iter().map(|s| s.topic.clone()));
    if !r.action_from_state {
        out.extend(r.action.iter().map(|s| s.topic.clone()));
    }
    out.sort();
    out.dedup();
    out
}

fn push_frame(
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

fn push_numeric(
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
