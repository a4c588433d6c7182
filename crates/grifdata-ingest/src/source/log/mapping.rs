//! The mapping of a log: which topic is which camera, state, action, instruction or episode
//! boundary (the recipe's, or inferred from the log's topics), what the scan reports of it
//! (the layout, with state and action names from the first messages, and the mapping in
//! words, whole or partial), the roles a channel takes under it, and where an episode's
//! instruction, scene and source kind come from (a topic, the metadata, a sidecar file).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use grifdata_format::SourceKind;
use mcap::records::Record;

use super::episode::FileReader;
use super::{LogScan, MetadataRecord, Peek, Role};
use crate::cdr;
use crate::recipe::{self, InstructionSource, McapRecipe, Recipe, StreamTopic, TopicInfo};
use crate::skip::Skip;
use crate::source::lang::task_and_variants;
use crate::source::numeric::{self, Census};
use crate::source::{Layout, Scanned, Sink};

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

/// The mapping in words: cameras, state, action and how episodes are cut.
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
fn sidecar_path(source: &InstructionSource, path: &Path) -> (PathBuf, String) {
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

/// The topics the mapping reads data from (cameras, state, action), sorted, each once.
pub(super) fn mapped_topics(r: &McapRecipe) -> Vec<String> {
    let mut out: Vec<String> = r.cameras.iter().map(|c| c.topic.clone()).collect();
    out.extend(r.state.iter().map(|s| s.topic.clone()));
    if !r.action_from_state {
        out.extend(r.action.iter().map(|s| s.topic.clone()));
    }
    out.sort();
    out.dedup();
    out
}

/// The mapping as the read applies it: the roles of a channel, and an episode's
/// instruction, scene and source kind.
impl FileReader<'_> {
    /// The roles a channel of `topic` has under the mapping (a topic can have several).
    pub(super) fn roles_of(&self, topic: &str) -> Vec<Role> {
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

    /// The first non-empty value of `key` in the log's metadata records.
    fn metadata_value(&self, key: &str) -> Option<String> {
        self.metadata
            .iter()
            .find_map(|(_, m)| m.get(key).cloned())
            .filter(|v| !v.trim().is_empty())
    }

    /// The episode's instruction and variants, from the first source that has one: the
    /// topic, the metadata, the sidecar file. Says once per kind of origin where it came
    /// from, and once when text metadata was there but none of it was used.
    pub(super) fn instruction(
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

    /// The episode's scene: the metadata's (under the recipe's key, else `scene`), else
    /// the one the recipe's path pattern captures, else the recipe's value.
    pub(super) fn scene(&self) -> Option<String> {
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

    /// The episode's source kind: the metadata's `source_kind`, else the recipe's.
    pub(super) fn source_kind(&self) -> SourceKind {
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
