//! RLDS datasets as TFDS writes them (Open X-Embodiment, BridgeData V2's RLDS release): a
//! folder `<name>/<version>/` with `dataset_info.json`, `features.json` and `TFRecord`
//! shards, one `tf.train.Example` per episode.
//!
//! - **Unit.** One shard file is one source: its folder's JSON is read with it, so a shard
//!   can be ingested, sharded (`shard`) and merged on its own and memory stays one record.
//!   The shards are the ones `dataset_info.json` lists for the split (`splits[]`:
//!   `filepathTemplate` and `shardLengths`), never a guessed file pattern; the split is the
//!   recipe's `rlds.split`, `train` by default. Each episode's range is
//!   [`SourceRange::Record`]: its record's position and byte span in the shard, and the
//!   builder's `episode_metadata/file_path` when the record has one.
//! - **Framing.** Each record is a little-endian u64 length, the masked CRC32C of those 8
//!   bytes, the data and the masked CRC32C of the data; both are checked. A broken data CRC
//!   skips its episode and the next record is read; a broken length CRC or a cut ends the
//!   shard; each is a named skip.
//! - **Decoding.** `tf.train.Example` (`prost` derive, no protoc); every feature is
//!   flattened over the steps (`steps/observation/state` holds T x 7 floats); shapes come
//!   from `features.json`. Images are one encoded file per step, told apart by their magic
//!   bytes (several `features.json` name no format).
//! - **Mapping** (recipe overrides, `[rlds]`): cameras are the step images with three
//!   channels and no `depth` in their name; the state the first of [`STATE_KEYS`]; the
//!   action `action`, or the parts of an action dict (`world_vector`, `rotation_delta`,
//!   `open_gripper`, ... but not `terminate_episode`) concatenated, each component named
//!   after its part; the instruction the first of [`INSTRUCTION_KEYS`], a text per step or
//!   an int array of Unicode code points (`language_table`). An instruction that changes
//!   within an episode skips it, by name.
//! - **Rate.** RLDS steps carry no timestamps: the rate is the recipe's `rlds.source_fps`,
//!   else [`KNOWN_RATES`]; a dataset in neither is skipped, never guessed. One step is one
//!   frame, so the run's rate must be the dataset's (as a BridgeData raw folder must be
//!   ingested at 5 fps); a shard at another rate is skipped with the rate to use.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use grifdata_format::{SourceFormat, SourceKind, SourceRange, end_effector_axis_names};
use prost::Message;
use serde_json::Value;

use super::{EpisodePlan, Format, Layout, Scanned, Sink, Unit};
use crate::align::Shown;
use crate::frame::FrameInput;
use crate::log_error::LogError;
use crate::recipe::{Recipe, RldsRecipe};
use crate::skip::Skip;

/// The RLDS format: one `TFRecord` shard of a TFDS dataset folder.
pub struct Rlds;

/// Step features tried, in order, as the state when no recipe names one.
pub const STATE_KEYS: &[&str] = &[
    "observation/state",
    "observation/proprio",
    "observation/robot_state",
    "observation/robot_obs",
    "observation/joint_pos",
    "observation/joint_positions",
    "observation/joint_state",
    "observation/eef_state",
    "observation/cartesian_position",
    "observation/base_pose_tool_reached",
    "observation/effector_translation",
    "observation/end_effector_cartesian_pos",
];

/// Step features tried, in order, as the instruction when no recipe names one.
pub const INSTRUCTION_KEYS: &[&str] = &[
    "language_instruction",
    "observation/natural_language_instruction",
    "natural_language_instruction",
    "observation/instruction",
    "instruction",
];

/// Action-dict parts that are no control: left out of the inferred action.
const NOT_ACTION: &[&str] = &["terminate_episode"];

/// Step rates of known RLDS datasets, by `dataset_info.json` name: (name, steps per
/// second, source). The Open X-Embodiment rates are the "control frequency" column of the
/// OXE dataset spreadsheet, as copied in any4lerobot's `oxe_utils/configs.py`.
pub const KNOWN_RATES: &[(&str, u32, &str)] = &[
    (
        "bridge_dataset",
        5,
        "BridgeData V2 (Walke et al. 2023) is collected at 5 Hz",
    ),
    ("bridge", 5, "Open X-Embodiment spreadsheet, 5 Hz"),
    (
        "fractal20220817_data",
        3,
        "Open X-Embodiment spreadsheet (RT-1), 3 Hz",
    ),
    ("taco_play", 15, "Open X-Embodiment spreadsheet, 15 Hz"),
    ("language_table", 10, "Open X-Embodiment spreadsheet, 10 Hz"),
];

/// The default `filepathTemplate` (TFDS `core/naming.py`), for `dataset_info.json` files
/// written before TFDS recorded one.
const DEFAULT_TEMPLATE: &str = "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}";

// ---------------------------------------------------------------------------------------
// tf.train.Example (tensorflow core/example/example.proto and feature.proto)
// ---------------------------------------------------------------------------------------

#[derive(Clone, PartialEq, Message)]
struct Example {
    #[prost(message, optional, tag = "1")]
    features: Option<Features>,
}

#[derive(Clone, PartialEq, Message)]
struct Features {
    #[prost(map = "string, message", tag = "1")]
    feature: HashMap<String, Feature>,
}

#[derive(Clone, PartialEq, Message)]
struct Feature {
    #[prost(oneof = "Kind", tags = "1, 2, 3")]
    kind: Option<Kind>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum Kind {
    #[prost(message, tag = "1")]
    Bytes(BytesList),
    #[prost(message, tag = "2")]
    Float(FloatList),
    #[prost(message, tag = "3")]
    Int64(Int64List),
}

#[derive(Clone, PartialEq, Message)]
struct BytesList {
    #[prost(bytes = "vec", repeated, tag = "1")]
    value: Vec<Vec<u8>>,
}

#[derive(Clone, PartialEq, Message)]
struct FloatList {
    #[prost(float, repeated, tag = "1")]
    value: Vec<f32>,
}

#[derive(Clone, PartialEq, Message)]
struct Int64List {
    #[prost(int64, repeated, tag = "1")]
    value: Vec<i64>,
}

// ---------------------------------------------------------------------------------------
// TFRecord framing
// ---------------------------------------------------------------------------------------

/// The masked CRC32C of `bytes`, as `TFRecord` stores it.
#[must_use]
pub fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Why the next record could not be read.
#[derive(Debug, thiserror::Error)]
enum FramingError {
    /// The file ends inside the record that starts at `offset`.
    #[error("the shard ends inside the record at byte {offset}")]
    Cut { offset: u64 },
    /// The length's CRC is wrong: the records after it cannot be found.
    #[error("broken length CRC at byte {offset}")]
    LengthCrc {
        offset: u64,
        saved: u32,
        computed: u32,
    },
    /// The data's CRC is wrong; the next record can still be read.
    #[error("broken data CRC at byte {offset}")]
    DataCrc {
        offset: u64,
        saved: u32,
        computed: u32,
    },
    /// The file cannot be read.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// Reads the records of a shard one at a time into one reused buffer.
struct Records {
    file: BufReader<File>,
    offset: u64,
    size: u64,
    data: Vec<u8>,
}

impl Records {
    fn open(path: &Path) -> std::io::Result<Self> {
        let file = File::open(path)?;
        let size = file.metadata()?.len();
        Ok(Self {
            file: BufReader::with_capacity(1 << 20, file),
            offset: 0,
            size,
            data: Vec::new(),
        })
    }

    /// Fills `buf` fully; false when the file ended first.
    fn fill(&mut self, buf: &mut [u8]) -> std::io::Result<bool> {
        match self.file.read_exact(buf) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// The next record's byte span (its data in `self.data`), `None` at the end of the file.
    fn next(&mut self) -> Result<Option<(u64, u64)>, FramingError> {
        let start = self.offset;
        if start >= self.size {
            return Ok(None);
        }
        let cut = FramingError::Cut { offset: start };
        let mut header = [0u8; 12];
        if !self.fill(&mut header)? {
            return Err(cut);
        }
        let (length_bytes, crc_bytes) = header.split_at(8);
        let saved = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
        let computed = masked_crc(length_bytes);
        if saved != computed {
            return Err(FramingError::LengthCrc {
                offset: start,
                saved,
                computed,
            });
        }
        let mut length = [0u8; 8];
        length.copy_from_slice(length_bytes);
        let length = u64::from_le_bytes(length);
        let end = start.saturating_add(16).saturating_add(length);
        if end > self.size {
            return Err(cut);
        }
        self.data.resize(length as usize, 0);
        let mut data = std::mem::take(&mut self.data);
        let full = self.fill(&mut data)?;
        self.data = data;
        let mut crc = [0u8; 4];
        if !full || !self.fill(&mut crc)? {
            return Err(cut);
        }
        self.offset = end;
        let saved = u32::from_le_bytes(crc);
        let computed = masked_crc(&self.data);
        if saved != computed {
            return Err(FramingError::DataCrc {
                offset: start,
                saved,
                computed,
            });
        }
        Ok(Some((start, end)))
    }
}

// ---------------------------------------------------------------------------------------
// The TFDS folder: dataset_info.json and features.json
// ---------------------------------------------------------------------------------------

/// One split of `dataset_info.json`.
#[derive(Debug, Clone)]
struct SplitInfo {
    name: String,
    template: String,
    lengths: Vec<u64>,
}

/// What `dataset_info.json` says about the dataset.
#[derive(Debug, Clone)]
struct DatasetInfo {
    name: String,
    version: String,
    file_format: String,
    splits: Vec<SplitInfo>,
}

fn folder_error(file: &'static str, cause: impl std::fmt::Display) -> Skip {
    Skip::BadTfdsFolder {
        file,
        cause: cause.to_string(),
    }
}

fn read_json(dir: &Path, file: &'static str) -> Result<Value, Skip> {
    let text = std::fs::read_to_string(dir.join(file)).map_err(|e| folder_error(file, e))?;
    serde_json::from_str(&text).map_err(|e| folder_error(file, e))
}

/// A count TFDS writes as a string (`"12"`) or a number.
fn count(value: &Value) -> Option<u64> {
    value
        .as_u64()
        .or_else(|| value.as_str().and_then(|s| s.parse().ok()))
}

fn dataset_info(dir: &Path) -> Result<DatasetInfo, Skip> {
    const FILE: &str = "dataset_info.json";
    let json = read_json(dir, FILE)?;
    let name = json
        .get("name")
        .and_then(Value::as_str)
        .ok_or_else(|| folder_error(FILE, "it has no name"))?
        .to_owned();
    let file_format = json
        .get("fileFormat")
        .and_then(Value::as_str)
        .unwrap_or("tfrecord")
        .to_owned();
    if file_format != "tfrecord" {
        return Err(folder_error(
            FILE,
            format!("its fileFormat is {file_format:?}; grifdata reads tfrecord shards"),
        ));
    }
    let mut splits = Vec::new();
    for split in json
        .get("splits")
        .and_then(Value::as_array)
        .ok_or_else(|| folder_error(FILE, "it has no splits"))?
    {
        let name = split
            .get("name")
            .and_then(Value::as_str)
            .ok_or_else(|| folder_error(FILE, "a split has no name"))?
            .to_owned();
        let template = split
            .get("filepathTemplate")
            .and_then(Value::as_str)
            .unwrap_or(DEFAULT_TEMPLATE)
            .to_owned();
        let lengths = split
            .get("shardLengths")
            .and_then(Value::as_array)
            .ok_or_else(|| folder_error(FILE, format!("split {name:?} has no shardLengths")))?
            .iter()
            .map(count)
            .collect::<Option<Vec<u64>>>()
            .ok_or_else(|| {
                folder_error(
                    FILE,
                    format!("split {name:?} has a shard length that is no count"),
                )
            })?;
        splits.push(SplitInfo {
            name,
            template,
            lengths,
        });
    }
    Ok(DatasetInfo {
        name,
        version: json
            .get("version")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_owned(),
        file_format,
        splits,
    })
}

/// The file name of shard `index` of `count` of a split (TFDS `naming.py` placeholders).
fn shard_file_name(info: &DatasetInfo, split: &SplitInfo, index: usize, count: usize) -> String {
    split
        .template
        .replace("{DATASET}", &info.name)
        .replace("{SPLIT}", &split.name)
        .replace("{FILEFORMAT}", &info.file_format)
        .replace("{SHARD_X_OF_Y}", &format!("{index:05}-of-{count:05}"))
        .replace("{SHARD_INDEX}", &format!("{index:05}"))
        .replace("{NUM_SHARDS}", &format!("{count:05}"))
}

/// Which split and shard of its folder `path` is: (split, shard index).
fn locate(info: &DatasetInfo, path: &Path) -> Option<(usize, usize)> {
    let name = path.file_name()?.to_str()?;
    info.splits.iter().enumerate().find_map(|(s, split)| {
        let n = split.lengths.len();
        (0..n)
            .find(|&i| shard_file_name(info, split, i, n) == name)
            .map(|i| (s, i))
    })
}

/// True for a file that `dataset_info.json` beside it lists as a shard of `split` (any
/// split when `None`).
fn is_shard(path: &Path, split: Option<&str>) -> bool {
    if !path.is_file()
        || !path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().contains(".tfrecord"))
    {
        return false;
    }
    let Some(dir) = path.parent() else {
        return false;
    };
    if !dir.join("dataset_info.json").is_file() {
        return false;
    }
    let Ok(info) = dataset_info(dir) else {
        return false;
    };
    locate(&info, path).is_some_and(|(s, _)| split.is_none_or(|want| info.splits[s].name == want))
}

/// True when `path` lies in a TFDS dataset folder (a `dataset_info.json` beside it).
#[must_use]
pub fn in_tfds_folder(path: &Path) -> bool {
    path.parent()
        .is_some_and(|d| d.join("dataset_info.json").is_file())
}

/// What a feature of `features.json` is.
#[derive(Debug, Clone, PartialEq)]
enum FeatureKind {
    /// An encoded image per step: its shape and the format `features.json` names.
    Image {
        shape: Vec<i64>,
        format: Option<String>,
    },
    /// A tensor (or scalar) of `dtype`.
    Tensor { shape: Vec<i64>, dtype: String },
    /// A text.
    Text,
    /// Something grifdata does not map (its class).
    Other(String),
}

/// One flattened feature.
#[derive(Debug, Clone)]
struct FeatureSpec {
    /// The flat key: `steps/observation/image_0`, `episode_metadata/file_path`.
    key: String,
    /// Whether it is a step feature (under the `steps` dataset).
    per_step: bool,
    kind: FeatureKind,
}

impl FeatureSpec {
    /// The key without `steps/`, as the recipe names it.
    fn step_key(&self) -> &str {
        self.key.strip_prefix("steps/").unwrap_or(&self.key)
    }

    /// Values per step: the product of the shape, `None` when a dimension is unknown.
    fn width(&self) -> Option<usize> {
        match &self.kind {
            FeatureKind::Tensor { shape, .. } => shape
                .iter()
                .try_fold(1usize, |acc, &d| usize::try_from(d).ok().map(|d| acc * d)),
            _ => None,
        }
    }

    fn is_numeric(&self) -> bool {
        matches!(&self.kind, FeatureKind::Tensor { dtype, .. } if dtype != "string")
    }
}

fn dimensions(spec: &Value) -> Vec<i64> {
    spec.get("shape")
        .and_then(|s| s.get("dimensions"))
        .and_then(Value::as_array)
        .map(|dims| {
            dims.iter()
                .map(|d| {
                    d.as_i64()
                        .or_else(|| d.as_str().and_then(|s| s.parse().ok()))
                        .unwrap_or(-1)
                })
                .collect()
        })
        .unwrap_or_default()
}

fn collect_features(node: &Value, prefix: &str, per_step: bool, out: &mut Vec<FeatureSpec>) {
    let class = node
        .get("pythonClassName")
        .and_then(Value::as_str)
        .unwrap_or("");
    let class = class.rsplit('.').next().unwrap_or(class);
    let join = |key: &str| {
        if prefix.is_empty() {
            key.to_owned()
        } else {
            format!("{prefix}/{key}")
        }
    };
    let kind = match class {
        "FeaturesDict" => {
            if let Some(features) = node
                .get("featuresDict")
                .and_then(|d| d.get("features"))
                .and_then(Value::as_object)
            {
                for (key, child) in features {
                    collect_features(child, &join(key), per_step, out);
                }
            }
            return;
        }
        "Dataset" => {
            if let Some(feature) = node.get("sequence").and_then(|s| s.get("feature")) {
                collect_features(feature, prefix, true, out);
            }
            return;
        }
        "Tensor" | "Scalar" => {
            let tensor = node.get("tensor").unwrap_or(&Value::Null);
            let encoding = tensor
                .get("encoding")
                .and_then(Value::as_str)
                .unwrap_or("none");
            if encoding == "none" {
                FeatureKind::Tensor {
                    shape: dimensions(tensor),
                    dtype: tensor
                        .get("dtype")
                        .and_then(Value::as_str)
                        .unwrap_or("float32")
                        .to_owned(),
                }
            } else {
                FeatureKind::Other(format!("Tensor with {encoding} encoding"))
            }
        }
        "ClassLabel" => FeatureKind::Tensor {
            shape: Vec::new(),
            dtype: "int64".into(),
        },
        "Image" => {
            let image = node.get("image").unwrap_or(&Value::Null);
            FeatureKind::Image {
                shape: dimensions(image),
                format: image
                    .get("encodingFormat")
                    .and_then(Value::as_str)
                    .map(str::to_owned),
            }
        }
        "Text" => FeatureKind::Text,
        other => FeatureKind::Other(other.to_owned()),
    };
    out.push(FeatureSpec {
        key: prefix.to_owned(),
        per_step,
        kind,
    });
}

fn features(dir: &Path) -> Result<Vec<FeatureSpec>, Skip> {
    let json = read_json(dir, "features.json")?;
    let mut out = Vec::new();
    collect_features(&json, "", false, &mut out);
    if !out.iter().any(|f| f.per_step) {
        return Err(folder_error(
            "features.json",
            "it describes no steps dataset (an RLDS episode is steps/...)",
        ));
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Mapping
// ---------------------------------------------------------------------------------------

/// How an instruction is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum InstructionKind {
    /// A text per step.
    Text,
    /// An int array of Unicode code points per step, zero-padded (`language_table`).
    CodePoints(usize),
}

/// A numeric part of the state or action: its flat key, values per step, and the names of
/// its components.
#[derive(Debug, Clone)]
struct Part {
    key: String,
    width: usize,
}

/// How a shard's episodes map onto the dataset.
#[derive(Debug, Clone)]
struct Mapping {
    cameras: Vec<String>,
    state: Vec<Part>,
    action: Vec<Part>,
    state_names: Vec<String>,
    action_names: Vec<String>,
    instruction: Option<(String, InstructionKind)>,
    file_path: Option<String>,
    /// Episodes `dataset_info.json` gives the shard.
    expected: u64,
    words: String,
}

fn names_of(parts: &[Part], single: bool) -> Vec<String> {
    let mut names = Vec::new();
    for part in parts {
        let last = part.key.rsplit('/').next().unwrap_or(&part.key);
        if part.width == 1 && (parts.len() > 1 || single) {
            names.push(last.to_owned());
        } else {
            names.extend((0..part.width).map(|i| format!("{last}_{i}")));
        }
    }
    names
}

fn part(spec: &FeatureSpec, role: &'static str) -> Result<Part, Skip> {
    let width = spec
        .width()
        .filter(|_| spec.is_numeric())
        .ok_or_else(|| Skip::BadTfdsFolder {
            file: "features.json",
            cause: format!(
                "the {role} feature {} is not a numeric tensor of a fixed shape",
                spec.step_key()
            ),
        })?;
    Ok(Part {
        key: spec.key.clone(),
        width,
    })
}

fn find<'a>(steps: &[&'a FeatureSpec], key: &str) -> Option<&'a FeatureSpec> {
    steps.iter().copied().find(|f| f.step_key() == key)
}

fn listing(steps: &[&FeatureSpec]) -> String {
    steps
        .iter()
        .map(|f| f.step_key())
        .collect::<Vec<_>>()
        .join(", ")
}

fn missing(role: &'static str, steps: &[&FeatureSpec]) -> Skip {
    Skip::RldsUnmapped {
        role,
        keys: listing(steps),
    }
}

/// The rate and where it came from.
fn rate(dataset: &str, recipe: &RldsRecipe) -> Result<(u32, String), Skip> {
    if let Some(fps) = recipe.source_fps {
        return Ok((fps, "from the recipe's rlds.source_fps".to_owned()));
    }
    KNOWN_RATES
        .iter()
        .find(|(name, _, _)| *name == dataset)
        .map(|(name, fps, source)| {
            (
                *fps,
                format!("from the known-datasets table ({name}: {source})"),
            )
        })
        .ok_or_else(|| Skip::UnknownRate {
            dataset: dataset.to_owned(),
        })
}

#[allow(
    clippy::too_many_lines,
    reason = "one role after another, each with its recipe override"
)]
fn mapping(unit: &Unit, recipe: &RldsRecipe, fps: u32) -> Result<Mapping, Skip> {
    let dir = unit.path.parent().unwrap_or_else(|| Path::new("."));
    let info = dataset_info(dir)?;
    let specs = features(dir)?;
    let (split, shard) = locate(&info, &unit.path).ok_or_else(|| {
        folder_error(
            "dataset_info.json",
            "it lists no shard of this name for any split",
        )
    })?;
    let expected = info.splits[split].lengths[shard];
    let steps: Vec<&FeatureSpec> = specs.iter().filter(|f| f.per_step).collect();
    let named = |key: &str| {
        find(&steps, key).ok_or_else(|| Skip::BadTfdsFolder {
            file: "features.json",
            cause: format!(
                "the recipe names the step feature {key:?}, which it does not describe (its step features: {})",
                listing(&steps)
            ),
        })
    };
    // Cameras.
    let cameras: Vec<&FeatureSpec> = if recipe.cameras.is_empty() {
        steps
            .iter()
            .copied()
            .filter(|f| match &f.kind {
                FeatureKind::Image { shape, .. } => {
                    shape.last().is_none_or(|&c| c == 3 || c < 0)
                        && !f.step_key().to_lowercase().contains("depth")
                }
                _ => false,
            })
            .collect()
    } else {
        recipe
            .cameras
            .iter()
            .map(|k| named(k))
            .collect::<Result<_, _>>()?
    };
    if cameras.is_empty() {
        return Err(missing("cameras", &steps));
    }
    // State.
    let state: Vec<Part> = if recipe.state.is_empty() {
        let spec = STATE_KEYS
            .iter()
            .find_map(|k| find(&steps, k).filter(|f| f.is_numeric()))
            .ok_or_else(|| missing("state", &steps))?;
        vec![part(spec, "state")?]
    } else {
        recipe
            .state
            .iter()
            .map(|k| named(k).and_then(|f| part(f, "state")))
            .collect::<Result<_, _>>()?
    };
    // Action.
    let action: Vec<Part> = if !recipe.action.is_empty() {
        recipe
            .action
            .iter()
            .map(|k| named(k).and_then(|f| part(f, "action")))
            .collect::<Result<_, _>>()?
    } else if let Some(flat) = find(&steps, "action").filter(|f| f.is_numeric()) {
        vec![part(flat, "action")?]
    } else {
        let parts: Vec<Part> = steps
            .iter()
            .filter(|f| {
                f.step_key()
                    .strip_prefix("action/")
                    .is_some_and(|p| !NOT_ACTION.contains(&p.rsplit('/').next().unwrap_or(p)))
                    && f.is_numeric()
            })
            .map(|f| part(f, "action"))
            .collect::<Result<_, _>>()?;
        if parts.is_empty() {
            return Err(missing("action", &steps));
        }
        parts
    };
    // Instruction.
    let instruction_spec = match &recipe.instruction {
        Some(k) => Some(named(k)?),
        None => INSTRUCTION_KEYS
            .iter()
            .find_map(|k| find(&steps, k).filter(|f| !matches!(f.kind, FeatureKind::Other(_)))),
    };
    let instruction = match instruction_spec {
        None => None,
        Some(f) => match &f.kind {
            FeatureKind::Text => Some((f.key.clone(), InstructionKind::Text)),
            FeatureKind::Tensor { dtype, .. } if dtype.starts_with("int") => Some((
                f.key.clone(),
                InstructionKind::CodePoints(f.width().unwrap_or(0)),
            )),
            _ => {
                return Err(Skip::BadTfdsFolder {
                    file: "features.json",
                    cause: format!(
                        "the instruction feature {} is neither a text nor an int array of code points",
                        f.step_key()
                    ),
                });
            }
        },
    };
    let (source_fps, rate_from) = rate(&info.name, recipe)?;
    if source_fps != fps {
        return Err(Skip::RateDiffers {
            dataset: info.name.clone(),
            source_fps,
            from: rate_from,
            fps,
        });
    }
    // Names: BridgeData's 7-D state and action are its end-effector pose and gripper (the
    // bridge RLDS builder); others are named after their features.
    let bridge = info.name.starts_with("bridge");
    let eef = |parts: &[Part]| bridge && parts.len() == 1 && parts[0].width == 7;
    let state_names = if eef(&state) {
        end_effector_axis_names()
    } else {
        names_of(&state, false)
    };
    let action_names = if eef(&action) {
        end_effector_axis_names()
    } else {
        names_of(&action, false)
    };
    let file_path = specs
        .iter()
        .find(|f| f.key == "episode_metadata/file_path" && f.kind == FeatureKind::Text)
        .map(|f| f.key.clone());
    let camera_words: Vec<String> = cameras
        .iter()
        .map(|f| match &f.kind {
            FeatureKind::Image {
                format: Some(format),
                ..
            } => format!("{} ({format})", f.step_key()),
            _ => format!("{} (format sniffed per frame)", f.step_key()),
        })
        .collect();
    let parts_words = |parts: &[Part], names: &[String]| {
        format!(
            "{} ({}-D: {})",
            parts
                .iter()
                .map(|p| p.key.strip_prefix("steps/").unwrap_or(&p.key))
                .collect::<Vec<_>>()
                .join(" + "),
            names.len(),
            names.join(" ")
        )
    };
    let instruction_words = match &instruction {
        None => "none (unlabeled)".to_owned(),
        Some((key, InstructionKind::Text)) => {
            format!(
                "{} (text per step)",
                key.strip_prefix("steps/").unwrap_or(key)
            )
        }
        Some((key, InstructionKind::CodePoints(n))) => format!(
            "{} ({n} Unicode code points per step)",
            key.strip_prefix("steps/").unwrap_or(key)
        ),
    };
    let words = format!(
        "RLDS mapping ({} {}, split {}): cameras {}; state {}; action {}; instruction {instruction_words}; provenance {}; rate {source_fps} Hz {rate_from}, one step per frame",
        info.name,
        info.version,
        info.splits[split].name,
        camera_words.join(", "),
        parts_words(&state, &state_names),
        parts_words(&action, &action_names),
        if file_path.is_some() {
            "episode_metadata/file_path"
        } else {
            "record position only (no episode_metadata/file_path)"
        }
    );
    Ok(Mapping {
        cameras: cameras.iter().map(|f| f.key.clone()).collect(),
        state,
        action,
        state_names,
        action_names,
        instruction,
        file_path,
        expected,
        words,
    })
}

// ---------------------------------------------------------------------------------------
// The format
// ---------------------------------------------------------------------------------------

fn rlds_recipe(recipe: Option<&Recipe>) -> RldsRecipe {
    recipe.map(|r| r.rlds.clone()).unwrap_or_default()
}

impl Format for Rlds {
    fn name(&self) -> &'static str {
        "RLDS shard"
    }

    fn record_format(&self) -> SourceFormat {
        SourceFormat::Rlds
    }

    fn probe(&self, path: &Path) -> bool {
        is_shard(path, None)
    }

    fn probe_for(&self, path: &Path, recipe: Option<&Recipe>) -> bool {
        is_shard(path, Some(rlds_recipe(recipe).split.as_str()))
    }

    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
        hash: grifdata_format::SourceHash,
    ) -> Result<Scanned, Skip> {
        let mapping = mapping(unit, &rlds_recipe(recipe), fps)?;
        let mut hasher = hash.hasher();
        let size = File::open(&unit.path)
            .and_then(|mut f| super::hash_into(&mut f, &mut hasher))
            .map_err(|e| Skip::Unreadable {
                format: "RLDS shard",
                cause: LogError::io("read", None, &e),
            })?;
        Ok(Scanned {
            content_hash: hasher.finish(),
            size,
            layout: Layout {
                cameras: mapping
                    .cameras
                    .iter()
                    .map(|k| k.strip_prefix("steps/").unwrap_or(k).to_owned())
                    .collect(),
                state_names: Some(mapping.state_names.clone()),
                action_names: Some(mapping.action_names.clone()),
            },
            mapping: mapping.words.clone(),
            recipe: None,
            detail: Box::new(mapping),
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let Ok(mapping) = scanned.detail.downcast::<Mapping>() else {
            unreachable!("an RLDS scan keeps its mapping")
        };
        read_shard(&unit.path, &mapping, cameras, sink);
    }
}

/// Reads every record of a shard, one episode each.
fn read_shard(path: &Path, mapping: &Mapping, cameras: &[usize], sink: &mut dyn Sink) {
    let mut records = match Records::open(path) {
        Ok(r) => r,
        Err(e) => {
            let reason = Skip::Unreadable {
                format: "RLDS shard",
                cause: LogError::io("open", None, &e),
            };
            sink.problem(sink.problem_at("the whole shard", reason, true));
            return;
        }
    };
    let kept: Vec<&str> = cameras
        .iter()
        .filter_map(|&i| mapping.cameras.get(i).map(String::as_str))
        .collect();
    let mut index: u64 = 0;
    let mut complete = true;
    loop {
        if sink.cancelled() {
            return;
        }
        let before = records.offset;
        let outcome = records.next();
        sink.add_bytes(records.offset - before);
        let record = format!("episode record {index}");
        match outcome {
            Ok(None) => break,
            Ok(Some((start, end))) => {
                let data = std::mem::take(&mut records.data);
                episode(&data, index, (start, end), mapping, &kept, sink);
                records.data = data;
            }
            Err(FramingError::DataCrc {
                offset,
                saved,
                computed,
            }) => {
                let handle = sink.begin();
                let reason = Skip::BadRecordCrc {
                    part: "data",
                    offset,
                    saved,
                    computed,
                };
                let problem = sink.problem_at(&record, reason, true);
                sink.end(handle, Err(problem));
            }
            Err(FramingError::LengthCrc {
                offset,
                saved,
                computed,
            }) => {
                let handle = sink.begin();
                let reason = Skip::BadRecordCrc {
                    part: "length",
                    offset,
                    saved,
                    computed,
                };
                let problem = sink.problem_at(&format!("{record} and the rest"), reason, true);
                sink.end(handle, Err(problem));
                complete = false;
                break;
            }
            Err(FramingError::Cut { offset }) => {
                let handle = sink.begin();
                let reason = Skip::TruncatedShard {
                    offset,
                    size: records.size,
                    read: index,
                    expected: mapping.expected,
                };
                let problem = sink.problem_at(&record, reason, true);
                sink.end(handle, Err(problem));
                complete = false;
                break;
            }
            Err(FramingError::Io(e)) => {
                let handle = sink.begin();
                let reason = Skip::CannotRead {
                    path: path.display().to_string(),
                    cause: e.to_string(),
                };
                let problem = sink.problem_at(&record, reason, true);
                sink.end(handle, Err(problem));
                complete = false;
                break;
            }
        }
        index += 1;
    }
    if complete && index != mapping.expected {
        let reason = Skip::ShardLength {
            expected: mapping.expected,
            found: index,
        };
        sink.problem(sink.problem_at("the whole shard", reason, false));
    }
}

fn bad(cause: String) -> Skip {
    Skip::BadExample { cause }
}

fn short(key: &str) -> &str {
    key.strip_prefix("steps/").unwrap_or(key)
}

/// The numeric values of a feature, floats as they are and ints (bools) converted.
fn numbers(features: &HashMap<String, Feature>, key: &str) -> Result<Vec<f32>, Skip> {
    match features.get(key).and_then(|f| f.kind.as_ref()) {
        Some(Kind::Float(list)) => Ok(list.value.clone()),
        Some(Kind::Int64(list)) => Ok(list.value.iter().map(|&v| v as f32).collect()),
        Some(Kind::Bytes(_)) => Err(bad(format!(
            "{} holds bytes where features.json describes numbers",
            short(key)
        ))),
        None => Err(bad(format!("the record has no {} feature", short(key)))),
    }
}

/// Concatenates the parts' values step by step: `steps x sum(width)`.
fn rows(
    features: &HashMap<String, Feature>,
    parts: &[Part],
    steps: usize,
) -> Result<Vec<f32>, Skip> {
    let columns: Vec<Vec<f32>> = parts
        .iter()
        .map(|p| {
            let values = numbers(features, &p.key)?;
            if values.len() == steps * p.width {
                Ok(values)
            } else {
                Err(bad(format!(
                    "{} holds {} values for {steps} steps of {}",
                    short(&p.key),
                    values.len(),
                    p.width
                )))
            }
        })
        .collect::<Result<_, _>>()?;
    let width: usize = parts.iter().map(|p| p.width).sum();
    let mut out = Vec::with_capacity(steps * width);
    for t in 0..steps {
        for (p, values) in parts.iter().zip(&columns) {
            out.extend_from_slice(&values[t * p.width..(t + 1) * p.width]);
        }
    }
    Ok(out)
}

fn bytes_list<'a>(
    features: &'a HashMap<String, Feature>,
    key: &str,
) -> Result<&'a [Vec<u8>], Skip> {
    match features.get(key).and_then(|f| f.kind.as_ref()) {
        Some(Kind::Bytes(list)) => Ok(&list.value),
        Some(_) => Err(bad(format!(
            "{} holds numbers where features.json describes bytes",
            short(key)
        ))),
        None => Err(bad(format!("the record has no {} feature", short(key)))),
    }
}

/// The episode's instruction: the steps' texts, which must all be the same.
fn instruction(
    features: &HashMap<String, Feature>,
    key: &str,
    kind: InstructionKind,
    steps: usize,
) -> Result<Option<String>, Skip> {
    let texts: Vec<String> = match kind {
        InstructionKind::Text => bytes_list(features, key)?
            .iter()
            .map(|b| String::from_utf8_lossy(b).trim().to_owned())
            .collect(),
        InstructionKind::CodePoints(width) => {
            let codes = match features.get(key).and_then(|f| f.kind.as_ref()) {
                Some(Kind::Int64(list)) => &list.value,
                _ => return Err(bad(format!("{} holds no int code points", short(key)))),
            };
            if width == 0 || codes.len() != width * steps {
                return Err(bad(format!(
                    "{} holds {} code points for {steps} steps of {width}",
                    short(key),
                    codes.len()
                )));
            }
            codes
                .chunks(width)
                .map(|step| {
                    step.iter()
                        .take_while(|&&c| c != 0)
                        .map(|&c| {
                            u32::try_from(c)
                                .ok()
                                .and_then(char::from_u32)
                                .unwrap_or(char::REPLACEMENT_CHARACTER)
                        })
                        .collect::<String>()
                        .trim()
                        .to_owned()
                })
                .collect()
        }
    };
    let Some(first) = texts.first() else {
        return Ok(None);
    };
    if let Some((step, to)) = texts.iter().enumerate().find(|(_, t)| *t != first) {
        return Err(Skip::InstructionChanges {
            step,
            from: first.clone(),
            to: to.clone(),
        });
    }
    Ok((!first.is_empty()).then(|| first.clone()))
}

fn is_image(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xFF, 0xD8, 0xFF]) || bytes.starts_with(b"\x89PNG\r\n\x1a\n")
}

/// Decodes one record as one episode and hands it to `sink`.
fn episode(
    data: &[u8],
    index: u64,
    (start, end): (u64, u64),
    mapping: &Mapping,
    cameras: &[&str],
    sink: &mut dyn Sink,
) {
    let handle = sink.begin();
    let label = format!("episode record {index}");
    let decoded = Example::decode(data)
        .map_err(|e| bad(format!("the record is no tf.train.Example: {e}")))
        .and_then(|example| plan(example, index, (start, end), mapping, cameras));
    match decoded {
        Ok((plan, frames)) => {
            let mut handle = handle;
            for (camera, steps) in frames.into_iter().enumerate() {
                for (tick, bytes) in steps.into_iter().enumerate() {
                    let name = format!("{label} step {tick} {}", short(cameras[camera]));
                    sink.frame(&mut handle, camera, tick, FrameInput::Encoded(bytes), name);
                }
            }
            sink.end(handle, Ok(plan));
        }
        Err(reason) => {
            let problem = sink.problem_at(&label, reason, true);
            sink.end(handle, Err(problem));
        }
    }
}

/// The episode's plan and its frames (per camera, per step).
type Decoded = (EpisodePlan, Vec<Vec<Vec<u8>>>);

fn plan(
    example: Example,
    index: u64,
    (start, end): (u64, u64),
    mapping: &Mapping,
    cameras: &[&str],
) -> Result<Decoded, Skip> {
    let mut features = example.features.map(|f| f.feature).unwrap_or_default();
    let first = cameras
        .first()
        .ok_or_else(|| bad("no camera is kept".into()))?;
    let steps = bytes_list(&features, first)?.len();
    if steps < 2 {
        return Err(Skip::TooShort { frames: steps });
    }
    let states = rows(&features, &mapping.state, steps)?;
    let actions = rows(&features, &mapping.action, steps)?;
    let instruction = match &mapping.instruction {
        Some((key, kind)) => instruction(&features, key, *kind, steps)?,
        None => None,
    };
    let file_path = match &mapping.file_path {
        Some(key) => bytes_list(&features, key)
            .ok()
            .and_then(|v| v.first())
            .map(|b| String::from_utf8_lossy(b).into_owned())
            .filter(|s| !s.is_empty()),
        None => None,
    };
    let mut frames = Vec::with_capacity(cameras.len());
    for key in cameras {
        let images = match features.remove(*key).and_then(|f| f.kind) {
            Some(Kind::Bytes(list)) => list.value,
            _ => return Err(bad(format!("the record has no {} images", short(key)))),
        };
        if images.len() != steps {
            return Err(bad(format!(
                "{} holds {} images for {steps} steps",
                short(key),
                images.len()
            )));
        }
        if let Some((step, image)) = images.iter().enumerate().find(|(_, b)| !is_image(b)) {
            return Err(Skip::UnknownImageFormat {
                camera: short(key).to_owned(),
                step,
                magic: image.iter().take(4).fold(String::new(), |mut hex, b| {
                    use std::fmt::Write;
                    let _ = write!(hex, "{b:02x}");
                    hex
                }),
            });
        }
        frames.push(images);
    }
    let plan = EpisodePlan {
        range: SourceRange::Record {
            index,
            start,
            end,
            file_path,
        },
        source_kind: SourceKind::Teleop,
        scene_id: None,
        instruction,
        instruction_variants: Vec::new(),
        cameras: (0..cameras.len()).map(super::camera_name).collect(),
        state_names: mapping.state_names.clone(),
        action_names: mapping.action_names.clone(),
        first_tick: 0,
        frames: steps,
        shown: (0..cameras.len())
            .map(|_| {
                (0..steps)
                    .map(|i| Shown::New {
                        stamp: i as i64,
                        frame: i,
                    })
                    .collect()
            })
            .collect(),
        states,
        actions,
    };
    Ok((plan, frames))
}

/// The shard files `dataset_info.json` lists for `split` in the TFDS folder `dir`, in
/// shard order (those present), for tools and tests.
///
/// # Errors
/// When the folder's `dataset_info.json` cannot be used, or has no such split.
pub fn shards(dir: &Path, split: &str) -> Result<Vec<PathBuf>, Skip> {
    let info = dataset_info(dir)?;
    let s = info
        .splits
        .iter()
        .find(|s| s.name == split)
        .ok_or_else(|| folder_error("dataset_info.json", format!("it has no split {split:?}")))?;
    let n = s.lengths.len();
    Ok((0..n)
        .map(|i| dir.join(shard_file_name(&info, s, i, n)))
        .filter(|p| p.is_file())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(
        clippy::manual_rotate,
        reason = "the mask as TensorFlow's python_io writes it"
    )]
    fn masked_crc_matches_tensorflow() {
        // crc32c("") = 0: masked, the constant alone.
        assert_eq!(masked_crc(b""), 0xa282_ead8);
        let crc = crc32c::crc32c(b"123456789");
        assert_eq!(crc, 0xe306_9283);
        assert_eq!(
            masked_crc(b"123456789"),
            ((crc >> 15) | (crc << 17)).wrapping_add(0xa282_ead8)
        );
    }

    /// One framed record of `data`.
    fn record(data: &[u8]) -> Vec<u8> {
        let length = (data.len() as u64).to_le_bytes();
        let mut out = length.to_vec();
        out.extend_from_slice(&masked_crc(&length).to_le_bytes());
        out.extend_from_slice(data);
        out.extend_from_slice(&masked_crc(data).to_le_bytes());
        out
    }

    fn read_all(bytes: &[u8]) -> Vec<Result<(u64, u64), FramingError>> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("shard");
        std::fs::write(&path, bytes).unwrap();
        let mut records = Records::open(&path).unwrap();
        let mut out = Vec::new();
        loop {
            match records.next() {
                Ok(None) => return out,
                Ok(Some(span)) => out.push(Ok(span)),
                Err(e @ FramingError::DataCrc { .. }) => out.push(Err(e)),
                Err(e) => {
                    out.push(Err(e));
                    return out;
                }
            }
        }
    }

    #[test]
    fn framing_checks_both_crcs_and_finds_a_cut() {
        let mut bytes = record(b"first");
        bytes.extend(record(b"second"));
        bytes.extend(record(b"third"));
        let spans = |v: &[Result<(u64, u64), FramingError>]| -> Vec<Option<(u64, u64)>> {
            v.iter().map(|r| r.as_ref().ok().copied()).collect()
        };
        let whole = read_all(&bytes);
        assert_eq!(
            spans(&whole),
            [Some((0, 21)), Some((21, 43)), Some((43, 64))]
        );
        // A flipped data byte: that record is reported, the next one is read.
        let mut data = bytes.clone();
        data[21 + 12] ^= 1;
        let read = read_all(&data);
        assert_eq!(spans(&read), [Some((0, 21)), None, Some((43, 64))]);
        assert!(
            matches!(read[1], Err(FramingError::DataCrc { offset: 21, saved, computed }) if saved != computed),
            "{read:?}"
        );
        assert_eq!(
            read[1].as_ref().unwrap_err().to_string(),
            "broken data CRC at byte 21"
        );
        // A flipped length byte: the records after it cannot be found.
        let mut length = bytes.clone();
        length[21] ^= 1;
        let read = read_all(&length);
        assert_eq!(spans(&read), [Some((0, 21)), None]);
        assert!(
            matches!(read[1], Err(FramingError::LengthCrc { offset: 21, saved, computed }) if saved != computed),
            "{read:?}"
        );
        // Cut inside the last record.
        let read = read_all(&bytes[..60]);
        assert_eq!(spans(&read), [Some((0, 21)), Some((21, 43)), None]);
        assert!(
            matches!(read[2], Err(FramingError::Cut { offset: 43 })),
            "{read:?}"
        );
        assert_eq!(
            read[2].as_ref().unwrap_err().to_string(),
            "the shard ends inside the record at byte 43"
        );
    }

    #[test]
    fn shard_names_follow_the_template() {
        let split = SplitInfo {
            name: "train".into(),
            template: DEFAULT_TEMPLATE.into(),
            lengths: vec![1, 2],
        };
        let info = DatasetInfo {
            name: "bridge_dataset".into(),
            version: "1.0.0".into(),
            file_format: "tfrecord".into(),
            splits: vec![split.clone()],
        };
        assert_eq!(
            shard_file_name(&info, &split, 1, 2),
            "bridge_dataset-train.tfrecord-00001-of-00002"
        );
        let old = SplitInfo {
            template: "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_INDEX}".into(),
            ..split
        };
        assert_eq!(
            shard_file_name(&info, &old, 0, 1),
            "bridge_dataset-train.tfrecord-00000"
        );
    }
}
