//! Ingest recipes: which MCAP topic is which camera, state, action, instruction and episode
//! boundary, read from TOML (examples in `datasets/`), or inferred from the message types of a
//! log when no recipe is given. [`Recipe::to_toml`] writes either kind out for editing.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::cdr::canonical_type;
use crate::error::{IngestError, RecipeError};
use crate::skip::Skip;

/// A whole recipe file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// How ROS 2 MCAP logs map onto the dataset.
    #[serde(default)]
    pub mcap: McapRecipe,
    /// Overrides for BridgeData raw folders.
    #[serde(default)]
    pub bridge: BridgeRecipe,
    /// Options and overrides for RLDS (TFDS `TFRecord`) datasets.
    #[serde(default)]
    pub rlds: RldsRecipe,
    /// Overrides for HDF5 episode files (ALOHA, robomimic, LIBERO).
    #[serde(default)]
    pub hdf5: Hdf5Recipe,
}

/// Which clock orders and aligns messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeBase {
    /// `header.stamp` (acquisition time) where the message has a header and it is non-zero,
    /// otherwise the MCAP log time minus `log_time_latency_s`.
    #[default]
    Header,
    /// MCAP log time for every message.
    Log,
}

/// The MCAP part of a recipe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct McapRecipe {
    /// Clock used for alignment.
    #[serde(default)]
    pub time: TimeBase,
    /// A camera or state sample older than this at a control tick fails the episode
    /// (a dropout); younger ones are held (zero-order hold).
    #[serde(default = "default_staleness")]
    pub max_staleness_s: f64,
    /// Transport latency subtracted from log times of messages without a header stamp.
    #[serde(default = "default_latency")]
    pub log_time_latency_s: f64,
    /// Camera topics, in column order.
    #[serde(default)]
    pub cameras: Vec<CameraTopic>,
    /// State topics; their components are concatenated in this order.
    #[serde(default)]
    pub state: Vec<StreamTopic>,
    /// Action topics, concatenated; empty with `action_from_state` = true derives actions.
    #[serde(default)]
    pub action: Vec<StreamTopic>,
    /// Derive actions from state deltas (Bridge's rule): `a_t = s_{t+1} - s_t`, except the
    /// components named in `absolute_action_components`, which take `s_{t+1}`.
    #[serde(default)]
    pub action_from_state: bool,
    /// State components copied, not differenced, into derived actions.
    #[serde(default = "default_absolute")]
    pub absolute_action_components: Vec<String>,
    /// Where the instruction comes from.
    #[serde(default)]
    pub instruction: InstructionSource,
    /// How a file is cut into episodes.
    #[serde(default)]
    pub episodes: EpisodeSource,
    /// Where the scene id comes from.
    #[serde(default)]
    pub scene: SceneSource,
    /// Teleop or scripted; a metadata key `source_kind` overrides it per file.
    #[serde(default = "default_kind")]
    pub source_kind: String,
}

impl Default for McapRecipe {
    fn default() -> Self {
        Self {
            time: TimeBase::Header,
            max_staleness_s: default_staleness(),
            log_time_latency_s: default_latency(),
            cameras: Vec::new(),
            state: Vec::new(),
            action: Vec::new(),
            action_from_state: false,
            absolute_action_components: default_absolute(),
            instruction: InstructionSource::default(),
            episodes: EpisodeSource::default(),
            scene: SceneSource::default(),
            source_kind: default_kind(),
        }
    }
}

fn default_staleness() -> f64 {
    0.5
}
fn default_latency() -> f64 {
    0.005
}
fn default_absolute() -> Vec<String> {
    vec!["gripper".to_owned()]
}
fn default_kind() -> String {
    "teleop".to_owned()
}

/// One camera.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTopic {
    /// Column name suffix: `observation.images.<name>`.
    pub name: String,
    /// `sensor_msgs/Image` or `sensor_msgs/CompressedImage` topic.
    pub topic: String,
}

/// One numeric stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamTopic {
    /// The topic.
    pub topic: String,
    /// Component names; default from the type (`x y z roll pitch yaw` for a pose,
    /// `vx vy vz wx wy wz` for a twist, joint names for a joint state, the topic's last
    /// path element for a scalar).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub names: Option<Vec<String>>,
    /// For `JointState`: `position` (default), `velocity` or `effort`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// Multiplies every value (e.g. 0.2 turns a velocity into a per-tick displacement at 5 Hz).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
}

impl StreamTopic {
    /// A stream with default names and no scaling.
    #[must_use]
    pub fn topic(topic: &str) -> Self {
        Self {
            topic: topic.to_owned(),
            names: None,
            field: None,
            scale: None,
        }
    }
}

/// Instruction sources, tried in order: topic, metadata, sidecar file.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstructionSource {
    /// A `std_msgs/String` topic; the first message inside the episode is its instruction.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topic: Option<String>,
    /// A key looked up (case-insensitively) in the MCAP metadata records. Default: the
    /// common names, in this order: `language_instruction` (RLDS / Open X-Embodiment),
    /// `natural_language_instruction`, `instruction`, `task`, `lang`, `prompt`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metadata_key: Option<String>,
    /// Only this metadata record (by name, e.g. `episode`) is searched; default: every one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metadata_record: Option<String>,
    /// A text file next to the log, `{stem}` replaced by the file stem (default
    /// `{stem}.lang.txt`); lang.txt rules: the first non-empty line that is not a
    /// `confidence:` line is the instruction, later ones are variants.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sidecar: Option<String>,
}

/// Episode boundaries. Default: one file is one episode.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeSource {
    /// A `std_msgs/String` topic carrying start and end markers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boundary_topic: Option<String>,
    /// Text of a start marker (default `episode_start`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<String>,
    /// Text of an end marker (default `episode_end`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<String>,
    /// Name of MCAP metadata records that each describe one episode with `start_ns` and
    /// `end_ns` (and optionally `instruction`, `scene`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metadata_name: Option<String>,
}

/// Scene id sources, tried in order: metadata key, path pattern, fixed value.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSource {
    /// A metadata key (default `scene`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metadata_key: Option<String>,
    /// A pattern matched against the end of the file path, `/`-separated: `*` matches one
    /// path element, `{scene}` captures it, e.g. `{scene}/*.mcap` or `{scene}/*/*.mcap`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path_pattern: Option<String>,
    /// The same scene for every file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<String>,
}

/// The BridgeData part of a recipe.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeRecipe {
    /// Camera folders to read (`images0` ...); default: the `images{k}` folders every
    /// trajectory of the run has, named `image_0`, `image_1`, ... in that order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<String>,
}

/// The RLDS part of a recipe: which split is read, the step rate, and the step features
/// that are the cameras, state, action and instruction (default: inferred from
/// `features.json`). Keys are step keys without `steps/`: `observation/image_0`, `action`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RldsRecipe {
    /// The split read (`train`, `val`, `test`); the other splits' shards are not read.
    #[serde(default = "default_split")]
    pub split: String,
    /// Steps per second. Default: the table of known datasets; a dataset not in it needs
    /// this (RLDS steps carry no timestamps).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_fps: Option<u32>,
    /// Image features, in column order (`image_0`, `image_1`, ... in the dataset).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<String>,
    /// Numeric features concatenated into the state.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub state: Vec<String>,
    /// Numeric features concatenated into the action.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub action: Vec<String>,
    /// The instruction feature: a text per step, or an int array of Unicode code points.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instruction: Option<String>,
}

impl Default for RldsRecipe {
    fn default() -> Self {
        Self {
            split: default_split(),
            source_fps: None,
            cameras: Vec::new(),
            state: Vec::new(),
            action: Vec::new(),
            instruction: None,
        }
    }
}

fn default_split() -> String {
    "train".to_owned()
}

/// The HDF5 part of a recipe: every field is optional; the layout's defaults apply.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hdf5Recipe {
    /// The rate the files were recorded at, in Hz (default: ALOHA 50; robomimic and LIBERO
    /// the `control_freq` in `env_args`, else robosuite's 20).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_fps: Option<u32>,
    /// Camera keys in column order, from the episode's group (`obs/agentview_rgb`,
    /// `observations/images/top`); default: every image array.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<String>,
    /// State keys, concatenated in this order (`obs/robot0_eef_pos`, `observations/qpos`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub state: Vec<String>,
    /// The action key (`actions`, `action`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action: Option<String>,
    /// One instruction for every episode (default: LIBERO's `problem_info`, else unlabeled).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instruction: Option<String>,
    /// Turn frames by 180 degrees (default: LIBERO yes, as its images are stored upside
    /// down; robomimic and ALOHA no).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotate_180: Option<bool>,
}

impl Recipe {
    /// Reads a TOML recipe.
    pub fn read(path: &Path) -> Result<Self, IngestError> {
        let text = std::fs::read_to_string(path).map_err(|cause| IngestError::Io {
            action: "read",
            path: path.to_path_buf(),
            cause,
        })?;
        let recipe: Self = toml::from_str(&text).map_err(|e| IngestError::Recipe {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        recipe
            .check()
            .map_err(|reason| IngestError::InvalidRecipe {
                path: path.to_path_buf(),
                reason,
            })?;
        Ok(recipe)
    }

    /// TOML text of this recipe, for `--print-config`.
    #[must_use]
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// True when the MCAP part names topics (otherwise they are inferred per file).
    #[must_use]
    pub fn maps_mcap_topics(&self) -> bool {
        !self.mcap.cameras.is_empty()
    }

    fn check(&self) -> Result<(), RecipeError> {
        let m = &self.mcap;
        if m.max_staleness_s.is_nan() || m.max_staleness_s <= 0.0 {
            return Err(RecipeError::StalenessNotPositive);
        }
        if !m.cameras.is_empty() && m.state.is_empty() {
            return Err(RecipeError::NoState);
        }
        if !m.cameras.is_empty() && m.action.is_empty() && !m.action_from_state {
            return Err(RecipeError::NoAction);
        }
        let mut names: Vec<&str> = m.cameras.iter().map(|c| c.name.as_str()).collect();
        names.sort_unstable();
        if names.windows(2).any(|w| w[0] == w[1]) {
            return Err(RecipeError::SharedCameraName);
        }
        if self.rlds.source_fps == Some(0) {
            return Err(RecipeError::ZeroSourceFps);
        }
        if self.rlds.split.is_empty() {
            return Err(RecipeError::EmptySplit);
        }
        if !["teleop", "scripted"].contains(&m.source_kind.as_str()) {
            return Err(RecipeError::SourceKind {
                kind: m.source_kind.clone(),
            });
        }
        Ok(())
    }
}

/// A channel as ingest sees it: topic and message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name as written (`pkg/msg/Type` or `pkg/Type`).
    pub schema_name: String,
}

impl TopicInfo {
    fn kind(&self) -> String {
        canonical_type(&self.schema_name)
    }
}

/// Infers a mapping from the topics of one log: every image topic is a camera (a raw topic
/// whose `/compressed` twin exists is left out), the end-effector pose (else the joint state)
/// plus a gripper scalar is the state, a twist command plus the gripper scalar is the action
/// (else actions are derived from the state; a twist is scaled by `1/fps` into a per-tick
/// displacement, BridgeData's unit), and String topics named like an instruction or
/// an episode boundary are used as such.
///
/// # Errors
/// [`Skip::NoCameraTopic`] or [`Skip::NoStateTopic`] when no topic can have that role.
pub fn infer(topics: &[TopicInfo], base: &McapRecipe, fps: u32) -> Result<McapRecipe, Skip> {
    let inferred = infer_partial(topics, base, fps);
    match inferred.missing.into_iter().next() {
        Some(reason) => Err(reason),
        None => Ok(inferred.recipe),
    }
}

/// A mapping inferred as far as the topics allow, and why it is not complete.
#[derive(Debug, Clone, PartialEq)]
pub struct Inferred {
    /// Every role a topic could take; no cameras or no state where [`Self::missing`] says.
    pub recipe: McapRecipe,
    /// The roles no topic can take ([`Skip::NoCameraTopic`], [`Skip::NoStateTopic`]); empty
    /// when the mapping is complete.
    pub missing: Vec<Skip>,
}

/// [`infer`]'s rule, kept going past a missing role: what `--print-config` shows for a log
/// that ingest would skip.
#[allow(
    clippy::too_many_lines,
    reason = "one inference rule per role, in order"
)]
#[must_use]
pub fn infer_partial(topics: &[TopicInfo], base: &McapRecipe, fps: u32) -> Inferred {
    let mut missing = Vec::new();
    let of_kind = |kind: &str| -> Vec<&TopicInfo> {
        let mut found: Vec<&TopicInfo> = topics.iter().filter(|t| t.kind() == kind).collect();
        found.sort_by(|a, b| a.topic.cmp(&b.topic));
        found
    };
    let has = |topic: &str| topics.iter().any(|t| t.topic == topic);
    let mut camera_topics: Vec<&TopicInfo> = of_kind("sensor_msgs/CompressedImage");
    for raw in of_kind("sensor_msgs/Image") {
        if !has(&format!("{}/compressed", raw.topic)) {
            camera_topics.push(raw);
        }
    }
    // Depth streams are not RGB cameras.
    camera_topics.retain(|t| !t.topic.contains("depth"));
    camera_topics.sort_by(|a, b| a.topic.cmp(&b.topic));
    if camera_topics.is_empty() {
        let listing: Vec<String> = topics
            .iter()
            .map(|t| format!("{} ({})", t.topic, t.kind()))
            .collect();
        missing.push(Skip::NoCameraTopic {
            count: topics.len(),
            listing: shorten(&listing, 6),
        });
    }
    let score = |topic: &str, good: &[&str]| -> usize {
        good.iter().filter(|g| topic.contains(*g)).count()
    };
    let pick = |candidates: Vec<&TopicInfo>, good: &[&str]| -> Option<String> {
        candidates
            .into_iter()
            .max_by_key(|t| {
                (
                    score(&t.topic.to_lowercase(), good),
                    std::cmp::Reverse(t.topic.clone()),
                )
            })
            .map(|t| t.topic.clone())
    };
    let scalars: Vec<&TopicInfo> = topics
        .iter()
        .filter(|t| matches!(t.kind().as_str(), "std_msgs/Float32" | "std_msgs/Float64"))
        .filter(|t| t.topic.to_lowercase().contains("gripper"))
        .collect();
    let gripper_state = pick(
        scalars
            .iter()
            .copied()
            .filter(|t| !is_command(&t.topic))
            .collect(),
        &["state", "width", "pos"],
    );
    let gripper_command = pick(
        scalars
            .iter()
            .copied()
            .filter(|t| is_command(&t.topic))
            .collect(),
        &["cmd", "command"],
    );
    let gripper = |topic: String| StreamTopic {
        names: Some(vec!["gripper".to_owned()]),
        ..StreamTopic::topic(&topic)
    };
    // Joint commands are actions, never the state.
    let joint_states: Vec<&TopicInfo> = of_kind("sensor_msgs/JointState")
        .into_iter()
        .filter(|t| !is_command(&t.topic))
        .collect();
    let mut state = Vec::new();
    if let Some(pose) = pick(
        of_kind("geometry_msgs/PoseStamped")
            .into_iter()
            .filter(|t| !is_command(&t.topic))
            .collect(),
        &["eef", "ee_", "tcp", "tool", "pose"],
    ) {
        state.push(StreamTopic::topic(&pose));
    } else if let Some(joints) = pick(joint_states, &["joint_states"]) {
        state.push(StreamTopic::topic(&joints));
    } else {
        missing.push(Skip::NoStateTopic);
    }
    // Without a gripper state topic, the last gripper command stands in for it.
    if let Some(g) = gripper_state.clone().or_else(|| gripper_command.clone()) {
        state.push(gripper(g));
    }
    // Recorded commands first, state deltas only when there is none. In order: a numeric
    // array named like an action (the commanded end-effector delta with the gripper), a
    // velocity command, joint commands.
    let arrays: Vec<&TopicInfo> = of_kind("std_msgs/Float64MultiArray")
        .into_iter()
        .chain(of_kind("std_msgs/Float32MultiArray"))
        .filter(|t| is_action(&t.topic))
        .collect();
    let twists: Vec<&TopicInfo> = of_kind("geometry_msgs/TwistStamped")
        .into_iter()
        .chain(of_kind("geometry_msgs/Twist"))
        .collect();
    let joint_commands: Vec<&TopicInfo> = of_kind("sensor_msgs/JointState")
        .into_iter()
        .filter(|t| is_command(&t.topic))
        .collect();
    let mut action = Vec::new();
    if let Some(array) = pick(arrays, &["action", "command", "cmd"]) {
        action.push(StreamTopic::topic(&array));
    } else if let Some(twist) = pick(twists, &["cmd", "command", "twist"]) {
        // A twist is a velocity; scaled by the control period it becomes the per-tick
        // displacement BridgeData's actions use, so MCAP and Bridge episodes agree.
        action.push(StreamTopic {
            scale: Some(1.0 / f64::from(fps.max(1))),
            ..StreamTopic::topic(&twist)
        });
        if let Some(g) = gripper_command.clone().or(gripper_state) {
            action.push(gripper(g));
        }
    } else if let Some(joints) = pick(joint_commands, &["joint_command", "command"]) {
        action.push(StreamTopic::topic(&joints));
        if let Some(g) = gripper_command.clone().or(gripper_state) {
            action.push(gripper(g));
        }
    }
    let strings = of_kind("std_msgs/String");
    let instruction_topic = pick(
        strings
            .iter()
            .copied()
            .filter(|t| score(&t.topic.to_lowercase(), &["instruction", "task", "lang"]) > 0)
            .collect(),
        &["instruction", "language"],
    );
    let boundary_topic = pick(
        strings
            .iter()
            .copied()
            .filter(|t| score(&t.topic.to_lowercase(), &["episode", "boundary"]) > 0)
            .collect(),
        &["boundary"],
    );
    let recipe = McapRecipe {
        cameras: camera_topics
            .iter()
            .enumerate()
            .map(|(i, t)| CameraTopic {
                name: format!("image_{i}"),
                topic: t.topic.clone(),
            })
            .collect(),
        state,
        action_from_state: action.is_empty(),
        action,
        instruction: InstructionSource {
            topic: base.instruction.topic.clone().or(instruction_topic),
            ..base.instruction.clone()
        },
        episodes: if base.episodes == EpisodeSource::default() {
            EpisodeSource {
                boundary_topic,
                ..EpisodeSource::default()
            }
        } else {
            base.episodes.clone()
        },
        ..base.clone()
    };
    Inferred { recipe, missing }
}

/// A topic named like an action: `/action`, `/actions`, `/robot/command`, `/cmd`.
fn is_action(topic: &str) -> bool {
    let t = topic.to_lowercase();
    t.contains("action") || is_command(topic)
}

fn is_command(topic: &str) -> bool {
    let t = topic.to_lowercase();
    t.contains("cmd") || t.contains("command") || t.contains("goal") || t.contains("target")
}

fn shorten(items: &[String], keep: usize) -> String {
    if items.len() <= keep {
        items.join(", ")
    } else {
        format!(
            "{}, ... {} more",
            items[..keep].join(", "),
            items.len() - keep
        )
    }
}

/// Matches `pattern` (see [`SceneSource::path_pattern`]) against the end of `path` and returns
/// the element captured by `{name}`.
#[must_use]
pub fn match_path_pattern(pattern: &str, path: &Path, name: &str) -> Option<String> {
    let capture = format!("{{{name}}}");
    let parts: Vec<&str> = pattern.split('/').filter(|p| !p.is_empty()).collect();
    let elements: Vec<String> = path
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if elements.len() < parts.len() {
        return None;
    }
    let tail = &elements[elements.len() - parts.len()..];
    let mut found = None;
    for (part, element) in parts.iter().zip(tail) {
        if *part == capture {
            found = Some(element.clone());
        } else if *part != "*" && !glob_one(part, element) {
            return None;
        }
    }
    found
}

/// `*` inside one element (`*.mcap`).
fn glob_one(pattern: &str, text: &str) -> bool {
    match pattern.split_once('*') {
        None => pattern == text,
        Some((prefix, suffix)) => {
            text.len() >= prefix.len() + suffix.len()
                && text.starts_with(prefix)
                && text.ends_with(suffix)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn topic(topic: &str, schema: &str) -> TopicInfo {
        TopicInfo {
            topic: topic.into(),
            schema_name: schema.into(),
        }
    }

    #[test]
    fn inference_maps_the_usual_teleop_topics() {
        let topics = [
            topic("/camera/color/image_raw", "sensor_msgs/msg/Image"),
            topic(
                "/camera/color/image_raw/compressed",
                "sensor_msgs/msg/CompressedImage",
            ),
            topic("/joint_states", "sensor_msgs/msg/JointState"),
            topic("/eef_pose", "geometry_msgs/msg/PoseStamped"),
            topic("/cmd_twist", "geometry_msgs/msg/TwistStamped"),
            topic("/gripper_cmd", "std_msgs/msg/Float32"),
            topic("/task/instruction", "std_msgs/msg/String"),
            topic("/episode_boundary", "std_msgs/String"),
        ];
        let recipe = infer(&topics, &McapRecipe::default(), 5).unwrap();
        assert_eq!(recipe.cameras.len(), 1);
        assert_eq!(
            recipe.cameras[0].topic,
            "/camera/color/image_raw/compressed"
        );
        assert_eq!(recipe.state[0].topic, "/eef_pose");
        assert_eq!(recipe.state[1].topic, "/gripper_cmd");
        assert_eq!(recipe.action[0].topic, "/cmd_twist");
        assert!(!recipe.action_from_state);
        assert_eq!(
            recipe.instruction.topic.as_deref(),
            Some("/task/instruction")
        );
        assert_eq!(
            recipe.episodes.boundary_topic.as_deref(),
            Some("/episode_boundary")
        );
        let text = Recipe {
            mcap: recipe.clone(),
            ..Recipe::default()
        }
        .to_toml();
        let back: Recipe = toml::from_str(&text).unwrap();
        assert_eq!(back.mcap, recipe);
    }

    #[test]
    fn inference_without_a_camera_says_what_it_saw() {
        let topics = [
            topic("/topic", "std_msgs/msg/String"),
            topic("/rosout", "rcl_interfaces/msg/Log"),
        ];
        let error = infer(&topics, &McapRecipe::default(), 5).unwrap_err();
        let Skip::NoCameraTopic { count, listing } = &error else {
            panic!("{error:?}")
        };
        assert_eq!(*count, 2);
        assert!(listing.contains("/rosout (rcl_interfaces/Log)"), "{error}");
    }

    #[test]
    fn path_patterns_capture_one_element() {
        let path = Path::new("/data/kitchen3/day1/ep_001.mcap");
        assert_eq!(
            match_path_pattern("{scene}/*/*.mcap", path, "scene").as_deref(),
            Some("kitchen3")
        );
        assert_eq!(
            match_path_pattern("{scene}/*.mcap", path, "scene").as_deref(),
            Some("day1")
        );
        assert_eq!(match_path_pattern("{scene}/*/*.bag", path, "scene"), None);
    }

    #[test]
    fn recipes_are_checked() {
        let bad: Result<Recipe, _> = toml::from_str("[mcap]\nunknown = 1\n");
        assert!(bad.is_err());
        let recipe: Recipe =
            toml::from_str("[mcap]\n[[mcap.cameras]]\nname = \"a\"\ntopic = \"/a\"\n").unwrap();
        let error = recipe.check().unwrap_err();
        assert_eq!(error, RecipeError::NoState);
        assert!(error.to_string().contains("state"), "{error}");
    }
}
