//! ROS 2 MCAP logs: read linearly with the `mcap` crate's sans-io reader (chunked or not, zstd
//! or lz4, with or without a summary, so a file from a crashed recorder still ingests up to its
//! last whole message), cut into episodes, aligned to the control rate.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use grifdata_format::{SourceKind, SourceRange};
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::align::{self, ActionRule, CameraSelector, NumericStream, TickGrid};
use crate::cdr::{self, RosMessage};
use crate::frame::FrameInput;
use crate::recipe::{self, McapRecipe, StreamTopic, TimeBase, TopicInfo};
use crate::run::{EpisodeHandle, EpisodePlan, SourceContext};

/// A metadata record.
pub type MetadataRecord = (String, BTreeMap<String, String>);

/// What a pass over a file ended with.
#[derive(Debug)]
pub(crate) struct PassEnd {
    /// Bytes consumed.
    pub(crate) offset: u64,
    /// The error that stopped it, if any, and whether it was a clean truncation (EOF).
    pub(crate) error: Option<(String, bool)>,
}

/// Feeds every record of `path` to `on_record` (streaming, 1 MiB reads).
fn for_each_record(
    path: &Path,
    emit_chunks: bool,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, String> {
    let mut file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let end = records_of(&mut file, emit_chunks, on_bytes, on_record)?;
    // Whatever stopped the records, the caller sees every byte (the content hash needs them).
    let mut rest = vec![0; 1 << 20];
    loop {
        match file.read(&mut rest) {
            Ok(0) => break,
            Ok(n) => on_bytes(&rest[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("read failed: {e}")),
        }
    }
    Ok(end)
}

fn records_of(
    file: &mut std::fs::File,
    emit_chunks: bool,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, String> {
    // Chunk CRCs are checked before a chunk's messages are used, so a corrupt chunk
    // contributes nothing; a file cut short keeps every whole chunk before the cut.
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_emit_chunks(emit_chunks)
        .with_prevalidate_chunk_crcs(!emit_chunks)
        .with_record_length_limit(1 << 30);
    let mut reader = LinearReader::new_with_options(options);
    let mut offset = 0_u64;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let buffer = reader.insert(need.max(1 << 20));
                let n = loop {
                    match file.read(buffer) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(format!("read failed at byte {offset}: {e}")),
                    }
                };
                on_bytes(&buffer[..n]);
                reader.notify_read(n);
                offset += n as u64;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(record) => {
                        if !on_record(record) {
                            return Ok(PassEnd {
                                offset,
                                error: None,
                            });
                        }
                    }
                    Err(e) => {
                        return Ok(PassEnd {
                            offset,
                            error: Some((
                                format!("record with opcode {opcode:#04x} cannot be parsed: {e}"),
                                false,
                            )),
                        });
                    }
                }
            }
            Err(e) => {
                let eof = matches!(e, mcap::McapError::UnexpectedEof);
                return Ok(PassEnd {
                    offset,
                    error: Some((e.to_string(), eof)),
                });
            }
        }
    }
    Ok(PassEnd {
        offset,
        error: None,
    })
}

/// What a first pass over a file learns.
#[derive(Debug, Clone)]
pub struct Scan {
    /// Channels and their schema names.
    pub topics: Vec<TopicInfo>,
    /// Metadata records.
    pub metadata: Vec<MetadataRecord>,
    /// `sha256:` of the file's bytes.
    pub content_hash: String,
    /// File size.
    pub size: u64,
}

/// Topics, metadata and content hash of a file in one read. Channels come from the summary
/// section when present (no chunk is decompressed); otherwise a second pass decompresses.
pub fn scan(path: &Path) -> Result<Scan, String> {
    use sha2::{Digest, Sha256};
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: BTreeMap<u16, (String, u16)> = BTreeMap::new();
    let mut metadata = Vec::new();
    let mut hasher = Sha256::new();
    let mut size = 0_u64;
    for emit_chunks in [true, false] {
        let mut on_record = |record: Record<'_>| {
            match record {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name);
                }
                Record::Channel(c) => {
                    channels.insert(c.id, (c.topic, c.schema_id));
                }
                Record::Metadata(m) if emit_chunks => {
                    metadata.push((m.name, m.metadata));
                }
                _ => {}
            }
            true
        };
        let mut on_bytes = |bytes: &[u8]| {
            if emit_chunks {
                hasher.update(bytes);
                size += bytes.len() as u64;
            }
        };
        for_each_record(path, emit_chunks, &mut on_bytes, &mut on_record)?;
        if !channels.is_empty() {
            break;
        }
    }
    let content_hash = grifdata_format::manifest::hash_string(&hasher.finalize());
    let topics = channels
        .values()
        .map(|(topic, schema)| TopicInfo {
            topic: topic.clone(),
            schema_name: schemas.get(schema).cloned().unwrap_or_default(),
        })
        .collect();
    Ok(Scan {
        topics,
        metadata,
        content_hash,
        size,
    })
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

/// One stream's names, decided by its first message.
#[derive(Default, Clone)]
struct StreamSlot {
    names: Option<Vec<String>>,
}

struct Episode {
    handle: EpisodeHandle,
    start_log: u64,
    end_log: u64,
    grid: Option<TickGrid>,
    selectors: Vec<CameraSelector<(FrameInput, String)>>,
    before_grid: Vec<Option<(i64, FrameInput, String)>>,
    state: Vec<NumericStream>,
    action: Vec<NumericStream>,
    state_slots: Vec<StreamSlot>,
    action_slots: Vec<StreamSlot>,
    instruction: Option<String>,
    failure: Option<String>,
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

/// Something that feeds a log's records (schemas, channels, messages, metadata) in log
/// order: the MCAP file reader here, the rosbag2 `SQLite` reader in [`crate::rosbag2`].
pub(crate) type Feed<'f> = dyn FnMut(&mut dyn FnMut(&[u8]), &mut dyn FnMut(Record<'_>) -> bool) -> Result<PassEnd, String>
    + 'f;

/// Reads one MCAP file into episodes, after its [`scan`].
pub fn read(path: &Path, scanned: Scan, ctx: &mut SourceContext<'_>) {
    read_records(path, scanned, ctx, &mut |on_bytes, on_record| {
        for_each_record(path, false, on_bytes, on_record)
    });
}

/// Reads one log into episodes from its records, after its scan: the topic mapping (the
/// recipe's or inferred), then the episodes.
pub(crate) fn read_records(
    path: &Path,
    scanned: Scan,
    ctx: &mut SourceContext<'_>,
    feed: &mut Feed<'_>,
) {
    let Scan {
        topics, metadata, ..
    } = scanned;
    let base = ctx.recipe.map(|r| r.mcap.clone()).unwrap_or_default();
    let recipe = if ctx.recipe.is_some_and(recipe::Recipe::maps_mcap_topics) {
        base
    } else {
        match recipe::infer(&topics, &base, ctx.fps) {
            Ok(r) => {
                let description = describe(&r);
                ctx.note_once(
                    description.clone(),
                    format!("{}: inferred mapping: {description}", path.display()),
                );
                r
            }
            Err(e) => {
                ctx.problem(ctx.problem_at("topics", e, "", true));
                return;
            }
        }
    };
    let mut reader = FileReader::new(path, recipe, &topics, metadata, ctx);
    reader.run(ctx, feed);
}

fn describe(r: &McapRecipe) -> String {
    let list = |streams: &[StreamTopic]| -> String {
        streams
            .iter()
            .map(|s| s.topic.as_str())
            .collect::<Vec<_>>()
            .join(" + ")
    };
    let mut parts = vec![
        format!(
            "cameras {}",
            r.cameras
                .iter()
                .map(|c| format!("{}={}", c.name, c.topic))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        format!("state {}", list(&r.state)),
    ];
    if r.action_from_state {
        parts.push("action from state deltas (no recorded command topic)".into());
    } else {
        parts.push(format!("action (recorded commands) {}", list(&r.action)));
    }
    if let Some(t) = &r.instruction.topic {
        parts.push(format!("instruction {t}"));
    }
    if let Some(t) = &r.episodes.boundary_topic {
        parts.push(format!("episodes cut by {t}"));
    }
    parts.join("; ") + " (print the inferred recipe, edit it and pass it to change this)"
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
        ctx: &SourceContext<'_>,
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

    fn run(&mut self, ctx: &mut SourceContext<'_>, feed: &mut Feed<'_>) {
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
                    episode.failure = Some(e);
                    self.finish_episode(episode, ctx, None);
                }
                return;
            }
            Ok(PassEnd {
                offset,
                error: Some((message, eof)),
            }) => {
                if eof {
                    // A recorder that crashed: keep what was whole, say so.
                    let kept = self.current.as_ref().map_or(0, |e| e.messages);
                    ctx.problem(ctx.problem_at(
                        &format!("data after byte {offset}"),
                        format!("the file ends inside a record ({message}); the last episode keeps the {kept} mapped messages before the cut"),
                        "the rest of the log is lost; re-export it from the recorder if it still exists",
                        false,
                    ));
                } else if let Some(mut episode) = self.current.take() {
                    episode.failure = Some(format!("corrupt data near byte {offset}: {message}"));
                    self.finish_episode(episode, ctx, None);
                } else {
                    ctx.problem(ctx.problem_at(
                        &format!("data near byte {offset}"),
                        format!("corrupt: {message}"),
                        "reading stopped here",
                        false,
                    ));
                }
            }
            Ok(_) => {}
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
            ctx.problem(ctx.problem_at(
                "episodes",
                "no episode found".into(),
                if by_boundary {
                    "the boundary topic carried no start marker; check mcap.episodes.start"
                } else {
                    "check mcap.episodes.metadata_name"
                },
                true,
            ));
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

    fn start_episode(&mut self, ctx: &mut SourceContext<'_>, log_time: u64) {
        self.episodes_started += 1;
        let cameras = self.recipe.cameras.len();
        let streams = |n: &[StreamTopic]| -> Vec<NumericStream> {
            n.iter()
                .map(|s| NumericStream {
                    topic: s.topic.clone(),
                    samples: Vec::new(),
                    width: 0,
                })
                .collect()
        };
        self.current = Some(Episode {
            handle: ctx.begin(),
            start_log: log_time,
            end_log: log_time,
            grid: None,
            selectors: (0..cameras).map(|_| CameraSelector::default()).collect(),
            before_grid: vec![None; cameras],
            state: streams(&self.recipe.state),
            action: if self.recipe.action_from_state {
                Vec::new()
            } else {
                streams(&self.recipe.action)
            },
            state_slots: vec![StreamSlot::default(); self.recipe.state.len()],
            action_slots: vec![StreamSlot::default(); self.recipe.action.len()],
            instruction: None,
            failure: None,
            messages: 0,
        });
    }

    fn on_record(
        &mut self,
        record: Record<'_>,
        ctx: &mut SourceContext<'_>,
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
                if channel.encoding != "cdr" {
                    let topic = channel.topic.clone();
                    let encoding = channel.encoding.clone();
                    if let Some(e) = self.current.as_mut()
                        && e.failure.is_none()
                    {
                        e.failure = Some(format!(
                            "mapped topic {topic} is encoded as {encoding:?}; grifdata reads ROS 2 CDR"
                        ));
                    }
                    return;
                }
                let decoded = match cdr::decode(&channel.schema, &data) {
                    Ok(Some(m)) => m,
                    Ok(None) => {
                        let (topic, schema) = (channel.topic.clone(), channel.schema.clone());
                        if let Some(e) = self.current.as_mut()
                            && e.failure.is_none()
                        {
                            e.failure = Some(format!(
                                "mapped topic {topic} has type {schema}, which grifdata cannot map \
                                 (Image, CompressedImage, JointState, PoseStamped, TwistStamped, \
                                 Twist, Float32, Float64, Float32MultiArray, Float64MultiArray, String)"
                            ));
                        }
                        return;
                    }
                    Err(e) => {
                        ctx.problem(ctx.problem_at(
                            &format!(
                                "topic {} message {} (log time {} ns)",
                                channel.topic, header.sequence, header.log_time
                            ),
                            format!("cannot be decoded: {e}"),
                            "the message is skipped",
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
        ctx: &mut SourceContext<'_>,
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
        let stamp = match (time_base, message_stamp(&message)) {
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
                            if let Some(problem) =
                                raw_image_problem(*width, *height, encoding, *step, data.len())
                            {
                                ctx.problem(ctx.problem_at(
                                    &format!("topic {topic} message {sequence} (stamp {stamp} ns)"),
                                    problem,
                                    "the frame is dropped",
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
                    push_frame(episode, camera, stamp, input, label, ctx, ctx.fps);
                }
                Role::State(i) => {
                    let spec = &recipe.state[i];
                    push_numeric(episode, true, i, spec, &message, stamp);
                }
                Role::Action(i) => {
                    let spec = &recipe.action[i];
                    push_numeric(episode, false, i, spec, &message, stamp);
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
    fn finish_episode(
        &mut self,
        mut episode: Episode,
        ctx: &mut SourceContext<'_>,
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
        let label = crate::run::episode_label(&range);
        let fail = |ctx: &SourceContext<'_>, message: String, fix: &str| {
            ctx.problem_at(&label, message, fix, true)
        };
        if let Some(failure) = episode.failure.take() {
            let p = fail(
                ctx,
                failure,
                "fix the recipe or the log; the episode is skipped",
            );
            ctx.end(episode.handle, Err(p));
            return;
        }
        let Some(grid) = episode.grid else {
            let camera = self.recipe.cameras.first().map_or("", |c| c.topic.as_str());
            let p = fail(
                ctx,
                format!(
                    "no message on the camera topic {camera} in this episode (an empty episode or a missing topic)"
                ),
                "check [[mcap.cameras]] topic names against `mcap info`; the episode is skipped",
            );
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
        let cameras: Vec<(&str, &[align::Shown])> = self
            .recipe
            .cameras
            .iter()
            .zip(&episode.selectors)
            .map(|(c, s)| (c.topic.as_str(), s.shown.as_slice()))
            .collect();
        let state_names = names_of(&self.recipe.state, &episode.state_slots);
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
            &episode.state,
            &episode.action,
            &rule,
            staleness,
        );
        let aligned = match aligned {
            Ok(a) => a,
            Err(e) => {
                let p = fail(
                    ctx,
                    e,
                    "raise mcap.max_staleness_s or fix the mapping; the episode is skipped",
                );
                ctx.end(handle, Err(p));
                return;
            }
        };
        let action_names = if self.recipe.action_from_state {
            state_names.clone()
        } else {
            names_of(&self.recipe.action, &episode.action_slots)
        };
        let state_dim = aligned.states.len() / aligned.frames.max(1);
        let action_dim = aligned.actions.len() / aligned.frames.max(1);
        if state_names.len() != state_dim || action_names.len() != action_dim {
            let p = fail(
                ctx,
                format!(
                    "{} state names for {state_dim} state values, {} action names for {action_dim} action values",
                    state_names.len(),
                    action_names.len()
                ),
                "make `names` in the recipe match the message sizes",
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

    fn metadata_value(&self, key: &str) -> Option<String> {
        self.metadata
            .iter()
            .find_map(|(_, m)| m.get(key).cloned())
            .filter(|v| !v.trim().is_empty())
    }

    /// The instruction in the metadata: (text, record name, key as written).
    fn metadata_instruction(&self) -> Option<(String, String, String)> {
        let source = &self.recipe.instruction;
        let keys: Vec<&str> = match &source.metadata_key {
            Some(key) => vec![key.as_str()],
            None => METADATA_INSTRUCTION_KEYS.to_vec(),
        };
        for wanted in keys {
            for (record, entries) in &self.metadata {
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

    /// The episode's instruction and variants, from the first source that has one: the
    /// topic, the metadata, the sidecar file. Says once per kind of origin where it came
    /// from, and once when text metadata was there but none of it was used.
    fn instruction(
        &self,
        from_topic: Option<String>,
        ctx: &SourceContext<'_>,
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
        if let Some((value, record, key)) = self.metadata_instruction() {
            ctx.note_once(
                format!("instruction-metadata:{record}/{key}"),
                format!("{file}: instructions from metadata record '{record}', key '{key}'"),
            );
            return (Some(value), Vec::new());
        }
        let pattern = self
            .recipe
            .instruction
            .sidecar
            .as_deref()
            .unwrap_or("{stem}.lang.txt");
        let stem = self
            .path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let sidecar = self.path.with_file_name(pattern.replace("{stem}", &stem));
        if let Ok(text) = std::fs::read_to_string(&sidecar) {
            let mut lines = crate::bridge::instruction_lines(&text);
            if !lines.is_empty() {
                ctx.note_once(
                    format!("instruction-sidecar:{pattern}"),
                    format!("{file}: instructions from sidecar files {pattern}"),
                );
                let first = lines.remove(0);
                return (Some(first), lines);
            }
            ctx.note(format!("{}: no instruction line in it", sidecar.display()));
        }
        // Keys with another use (the scene, the source kind) are no candidates.
        let scene_key = self.recipe.scene.metadata_key.as_deref().unwrap_or("scene");
        let text_keys: Vec<String> = self
            .metadata
            .iter()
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
    stamp: i64,
    input: FrameInput,
    label: String,
    ctx: &mut SourceContext<'_>,
    fps: u32,
) {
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
        episode.failure = Some(format!("camera {camera}: {e}"));
    }
    episode.handle = handle;
}

/// Why a raw image message cannot hold the frame it declares, if it cannot.
fn raw_image_problem(
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    len: usize,
) -> Option<String> {
    let bytes_per_pixel: u64 = match encoding {
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" => 4,
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        other => {
            return Some(format!(
                "unknown image encoding {other:?}; supported: {}",
                crate::frame::RAW_ENCODINGS.join(", ")
            ));
        }
    };
    let row = u64::from(width) * bytes_per_pixel;
    let needed = u64::from(step).max(row) * u64::from(height);
    (width == 0 || height == 0 || (len as u64) < needed).then(|| {
        format!("claims a {width}x{height} {encoding} image (step {step}, {needed} bytes) but carries {len} bytes")
    })
}

fn message_stamp(message: &RosMessage) -> Option<i64> {
    match message {
        RosMessage::Image { stamp_nanos, .. }
        | RosMessage::CompressedImage { stamp_nanos, .. }
        | RosMessage::JointState { stamp_nanos, .. }
        | RosMessage::Pose { stamp_nanos, .. }
        | RosMessage::Twist { stamp_nanos, .. } => Some(*stamp_nanos),
        _ => None,
    }
}

/// Values and default names of a numeric message.
fn values_of(message: &RosMessage, spec: &StreamTopic) -> Option<(Vec<f64>, Vec<String>)> {
    let axes = || -> Vec<String> {
        ["x", "y", "z", "roll", "pitch", "yaw"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect()
    };
    let last = spec
        .topic
        .rsplit('/')
        .find(|s| !s.is_empty())
        .unwrap_or("value")
        .to_owned();
    let (values, names) = match message {
        RosMessage::Pose {
            position,
            orientation,
            ..
        } => {
            let rpy = quaternion_to_rpy(*orientation);
            (
                vec![
                    position[0],
                    position[1],
                    position[2],
                    rpy[0],
                    rpy[1],
                    rpy[2],
                ],
                axes(),
            )
        }
        RosMessage::Twist {
            linear, angular, ..
        }
        | RosMessage::Velocity { linear, angular } => (
            vec![
                linear[0], linear[1], linear[2], angular[0], angular[1], angular[2],
            ],
            axes(),
        ),
        RosMessage::JointState {
            names,
            position,
            velocity,
            effort,
            ..
        } => {
            let values = match spec.field.as_deref().unwrap_or("position") {
                "velocity" => velocity.clone(),
                "effort" => effort.clone(),
                _ => position.clone(),
            };
            let names = if names.len() == values.len() {
                names.clone()
            } else {
                (0..values.len()).map(|i| format!("{last}_{i}")).collect()
            };
            (values, names)
        }
        RosMessage::Float32(v) => (vec![f64::from(*v)], vec![last]),
        RosMessage::Float64Array { values, labels } => {
            // The layout's labels name the elements when there is one per element; a single
            // label names the vector.
            let labelled = labels.iter().all(|l| !l.trim().is_empty());
            let names = if labelled && labels.len() == values.len() && values.len() > 1 {
                labels.clone()
            } else if values.len() == 1 {
                vec![last]
            } else {
                let stem = match labels.as_slice() {
                    [one] if labelled => one.clone(),
                    _ => last,
                };
                (0..values.len()).map(|i| format!("{stem}_{i}")).collect()
            };
            (values.clone(), names)
        }
        _ => return None,
    };
    let scale = spec.scale.unwrap_or(1.0);
    let values = values.into_iter().map(|v| v * scale).collect();
    Some((values, spec.names.clone().unwrap_or(names)))
}

fn push_numeric(
    episode: &mut Episode,
    state: bool,
    i: usize,
    spec: &StreamTopic,
    message: &RosMessage,
    stamp: i64,
) {
    let Some((values, names)) = values_of(message, spec) else {
        return;
    };
    let (streams, slots) = if state {
        (&mut episode.state, &mut episode.state_slots)
    } else {
        (&mut episode.action, &mut episode.action_slots)
    };
    let slot = &mut slots[i];
    let stream = &mut streams[i];
    match &slot.names {
        None => {
            stream.width = values.len();
            slot.names = Some(names);
        }
        Some(_) if stream.width != values.len() => {
            if episode.failure.is_none() {
                episode.failure = Some(format!(
                    "topic {} changes size from {} to {} values",
                    spec.topic,
                    stream.width,
                    values.len()
                ));
            }
            return;
        }
        Some(_) => {}
    }
    stream.samples.push((stamp, values));
}

fn names_of(specs: &[StreamTopic], slots: &[StreamSlot]) -> Vec<String> {
    specs
        .iter()
        .zip(slots)
        .flat_map(|(_, slot)| slot.names.clone().unwrap_or_default())
        .collect()
}

/// Roll, pitch, yaw (x-y-z extrinsic, ROS convention) of a quaternion (x, y, z, w).
#[must_use]
#[allow(
    clippy::many_single_char_names,
    reason = "the textbook formula's names"
)]
pub fn quaternion_to_rpy(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let sin_pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0);
    let pitch = sin_pitch.asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternions_become_rpy() {
        let [r, p, y] = quaternion_to_rpy([1.0, 0.0, 0.0, 0.0]);
        assert!(
            (r.abs() - std::f64::consts::PI).abs() < 1e-12 && p.abs() < 1e-12 && y.abs() < 1e-12
        );
        let half = std::f64::consts::FRAC_PI_4;
        let [_, _, y] = quaternion_to_rpy([0.0, 0.0, half.sin(), half.cos()]);
        assert!((y - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}
