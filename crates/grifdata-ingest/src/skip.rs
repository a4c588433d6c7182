//! Why a record was skipped: one typed reason per cause, each with its message (`Display`)
//! and its fix ([`Skip::fix`]), made here and nowhere else. Readers and the pipeline build a
//! [`Skip`]; tests match on the variant, users read the message and the fix.

use crate::frame::FrameError;
use crate::log_error::LogError;
use crate::pickle::PickleError;

/// The reason an episode, a message or a whole source was skipped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Skip {
    /// The file could not be opened or read as its format.
    #[error("{cause}")]
    Unreadable {
        /// What kind of source it claimed to be ("MCAP log", "rosbag2 folder").
        format: &'static str,
        /// The reader's error.
        cause: LogError,
    },
    /// The file ends inside a record (a recorder that crashed).
    #[error(
        "the file ends inside a record ({cause}); the last episode keeps the {kept} mapped messages before the cut"
    )]
    Truncated {
        /// Bytes read before the cut.
        offset: u64,
        /// Mapped messages kept from the last episode.
        kept: u64,
        /// The reader's error.
        cause: LogError,
    },
    /// Corrupt data in the middle of a file.
    #[error("corrupt data near byte {offset}: {cause}")]
    Corrupt {
        /// Where reading stopped.
        offset: u64,
        /// The reader's error.
        cause: LogError,
    },
    /// No topic of the log can be a camera.
    #[error(
        "no camera topic (sensor_msgs/Image or CompressedImage) among {count} topics [{listing}]"
    )]
    NoCameraTopic {
        /// Topics in the log.
        count: usize,
        /// A shortened list of them with their types.
        listing: String,
    },
    /// No topic of the log can be the state.
    #[error("no state topic (geometry_msgs/PoseStamped or sensor_msgs/JointState)")]
    NoStateTopic,
    /// A trajectory folder without camera images.
    #[error("has no {folder}/ folder")]
    NoCameraFolder {
        /// The folder expected.
        folder: String,
    },
    /// The mapped camera topic carried no message in the episode.
    #[error(
        "no message on the camera topic {topic} in this episode (an empty episode or a missing topic)"
    )]
    NoCamera {
        /// The camera topic.
        topic: String,
    },
    /// A camera or state stream has a gap longer than the allowed staleness.
    #[error(
        "{what} {topic} dropout: at {at_s:.3} s the newest sample is {gap_s:.3} s old, more than the allowed staleness of {allowed_s:.3} s"
    )]
    Stale {
        /// "camera" or "state topic".
        what: &'static str,
        /// The topic.
        topic: String,
        /// Time of the tick from the episode start.
        at_s: f64,
        /// Age of the newest sample.
        gap_s: f64,
        /// The recipe's `max_staleness_s`.
        allowed_s: f64,
    },
    /// Timestamps that go backwards on one stream.
    #[error("topic {topic}: {detail}: timestamps are not monotonic")]
    NotMonotonic {
        /// The topic.
        topic: String,
        /// Which messages.
        detail: Backwards,
    },
    /// A mapped stream with no message in the episode.
    #[error("mapped topic {topic} has no messages in this episode")]
    NoMessages {
        /// The topic.
        topic: String,
    },
    /// No control tick has every camera and the state.
    #[error(
        "no control tick has a frame from every camera and a state sample: the ticks span {:.3}..{:.3} s from the first frame of the first camera; {}",
        ticks_s.0,
        ticks_s.1,
        spans_note(streams)
    )]
    NoCompleteTick {
        /// The ticks' span, in seconds from tick 0.
        ticks_s: (f64, f64),
        /// Each camera's frames and each state stream's samples, in seconds from tick 0.
        streams: Vec<Span>,
    },
    /// A mapped topic in an encoding other than CDR or ROS 1 serialization.
    #[error(
        "mapped topic {topic} is encoded as {encoding:?}; grifdata reads ROS 2 CDR (\"cdr\") and ROS 1 serialization (\"ros1\")"
    )]
    NotCdr {
        /// The topic.
        topic: String,
        /// Its message encoding.
        encoding: String,
    },
    /// A mapped topic of a type grifdata cannot map.
    #[error(
        "mapped topic {topic} has type {schema}, which grifdata cannot map (Image, CompressedImage, JointState, PoseStamped, TwistStamped, Twist, Float32, Float64, Float32MultiArray, Float64MultiArray, String)"
    )]
    UnmappableType {
        /// The topic.
        topic: String,
        /// Its schema name.
        schema: String,
    },
    /// A numeric stream whose width changes within an episode.
    #[error("topic {topic} changes size from {from} to {to} values")]
    WidthChanges {
        /// The topic.
        topic: String,
        /// The first message's width.
        from: usize,
        /// The offending message's width.
        to: usize,
    },
    /// A topic read by name (its messages name every value) with a message that does not.
    #[error(
        "topic {topic} names its values, but one message carries {values} values without one name each, so they cannot be placed by name"
    )]
    UnnamedValues {
        /// The topic.
        topic: String,
        /// Values in the offending message.
        values: usize,
    },
    /// Names in the recipe that do not match the message sizes.
    #[error(
        "{state_names} state names for {state_dim} state values, {action_names} action names for {action_dim} action values"
    )]
    NamesMismatch {
        /// Names given for the state.
        state_names: usize,
        /// State values per frame.
        state_dim: usize,
        /// Names given for the action.
        action_names: usize,
        /// Action values per frame.
        action_dim: usize,
    },
    /// A message whose CDR cannot be decoded.
    #[error("cannot be decoded: {cause}")]
    Undecodable {
        /// The decoder's error.
        cause: crate::cdr::CdrError,
    },
    /// A raw image message that cannot hold the frame it declares (checked before
    /// decoding: an unknown encoding, too few bytes).
    #[error("{0}")]
    BadImage(FrameError),
    /// A frame that does not decode completely (cut short, corrupt, not an image); the tick
    /// reuses the previous frame.
    #[error("undecodable image: {cause}")]
    UndecodableFrame {
        /// What was wrong with it.
        cause: FrameError,
    },
    /// A frame that does not decode completely with no earlier frame to stand in for it.
    #[error("undecodable image and no earlier frame to fall back on: {cause}")]
    UndecodableFirstFrame {
        /// What was wrong with it.
        cause: FrameError,
    },
    /// A camera with no frame at a kept tick.
    #[error("camera {camera} has no frame at tick {tick}")]
    FrameMissing {
        /// The camera's name in the dataset.
        camera: String,
        /// The tick.
        tick: usize,
    },
    /// A log in which no episode was found.
    #[error("no episode found")]
    NoEpisode {
        /// True when the episodes are cut by a boundary topic.
        by_boundary: bool,
    },
    /// A source recorded at another rate than the run's.
    #[error("BridgeData is recorded at 5 Hz, the run is at {fps} fps")]
    WrongRate {
        /// The run's rate.
        fps: u32,
    },
    /// A pickle that cannot be read.
    #[error("{0}")]
    Pickle(PickleError),
    /// A file of a trajectory that cannot be read from disk.
    #[error("cannot read {path}: {cause}")]
    CannotRead {
        /// The file.
        path: String,
        /// The OS error.
        cause: String,
    },
    /// A pickle without the array a trajectory needs.
    #[error("has no {field} array")]
    MissingArray {
        /// The array's key.
        field: &'static str,
        /// What a good file holds.
        expected: &'static str,
    },
    /// An array of the wrong shape.
    #[error("{detail}")]
    BadArray {
        /// The array and its shape.
        detail: String,
    },
    /// A trajectory whose parts disagree in length.
    #[error("{detail}")]
    Incomplete {
        /// Which parts and their lengths.
        detail: String,
    },
    /// An episode with fewer than two frames.
    #[error("has {frames} frame(s)")]
    TooShort {
        /// Frames left.
        frames: usize,
    },
    /// The collector flagged the trajectory as failed.
    #[error("agent_data.pkl marks it traj_ok = False (the collector flagged it as failed)")]
    FlaggedFailed,
    /// A source without one of the cameras the dataset has.
    #[error("has no camera {camera} ({identity}); its cameras are [{present}]")]
    MissingCamera {
        /// The dataset's camera name.
        camera: String,
        /// The topic or folder it is matched by.
        identity: String,
        /// The source's cameras.
        present: String,
    },
    /// A file under a SOURCE folder that holds a recording no format reads where it lies.
    #[error("is {}, which is not read", kind.describe())]
    NotASource {
        /// What it holds.
        kind: RecordingKind,
    },
    /// An HDF5 file or demo that cannot be read.
    #[error("{0}")]
    Hdf5(Hdf5Skip),
    /// A state or action of another width than the dataset's.
    #[error(
        "has a {got}-D {what} [{got_names}] but the dataset's {what} is {want}-D [{want_names}]"
    )]
    WidthMismatch {
        /// "state" or "action".
        what: &'static str,
        /// This source's width.
        got: usize,
        /// Its component names.
        got_names: String,
        /// The dataset's width.
        want: usize,
        /// The dataset's names.
        want_names: String,
    },
    /// A `TFRecord` record whose masked CRC32C does not match its bytes.
    #[error(
        "the record at byte {offset} has a broken {part} CRC32C: {saved:#010x} in the shard, {computed:#010x} computed"
    )]
    BadRecordCrc {
        /// `length` (the record's 8-byte length) or `data` (the `tf.train.Example`).
        part: &'static str,
        /// Where the record starts.
        offset: u64,
        /// The masked CRC the shard holds.
        saved: u32,
        /// The masked CRC of the bytes read.
        computed: u32,
    },
    /// A `TFRecord` shard that ends inside a record.
    #[error(
        "the shard ends at byte {size}, inside the record that starts at byte {offset}; {read} of the {expected} episodes dataset_info.json lists for it were read"
    )]
    TruncatedShard {
        /// Where the cut record starts.
        offset: u64,
        /// The shard's size.
        size: u64,
        /// Whole records read before the cut.
        read: u64,
        /// Episodes `shardLengths` gives the shard.
        expected: u64,
    },
    /// A shard that holds another number of episodes than `dataset_info.json` says.
    #[error("holds {found} episodes but dataset_info.json's shardLengths gives it {expected}")]
    ShardLength {
        /// Episodes listed.
        expected: u64,
        /// Episodes found.
        found: u64,
    },
    /// An RLDS episode whose per-step instruction changes within the episode.
    #[error("the instruction changes at step {step}, from {from:?} to {to:?}")]
    InstructionChanges {
        /// The first step with the new text.
        step: usize,
        /// The text before.
        from: String,
        /// The text from that step.
        to: String,
    },
    /// An RLDS dataset whose step rate is known neither from the recipe nor the table.
    #[error(
        "RLDS steps carry no timestamps, and dataset {dataset:?} is not in grifdata's table of known step rates"
    )]
    UnknownRate {
        /// The dataset's name (`dataset_info.json`).
        dataset: String,
    },
    /// An RLDS dataset stepped at another rate than the run's.
    #[error("dataset {dataset:?} steps at {source_fps} Hz ({from}), the run is at {fps} fps")]
    RateDiffers {
        /// The dataset's name.
        dataset: String,
        /// Its step rate.
        source_fps: u32,
        /// Where that rate came from.
        from: String,
        /// The run's rate.
        fps: u32,
    },
    /// A TFDS folder whose `dataset_info.json` or `features.json` cannot be used.
    #[error("its TFDS folder's {file} cannot be used: {cause}")]
    BadTfdsFolder {
        /// The JSON file.
        file: &'static str,
        /// What is wrong.
        cause: String,
    },
    /// A record that is not a `tf.train.Example` of the folder's `features.json`.
    #[error("{cause}")]
    BadExample {
        /// What is wrong.
        cause: String,
    },
    /// An RLDS dataset with no feature to map to a role.
    #[error("no {role} feature among the step features [{keys}]")]
    RldsUnmapped {
        /// `cameras`, `state` or `action`.
        role: &'static str,
        /// The step features there are.
        keys: String,
    },
    /// An encoded image that is neither JPEG nor PNG.
    #[error("frame {step} of {camera} is neither JPEG nor PNG (it begins {magic})")]
    UnknownImageFormat {
        /// The feature key.
        camera: String,
        /// The step.
        step: usize,
        /// Its first bytes, in hex.
        magic: String,
    },
}

/// Why an HDF5 file or one of its demos is not read; a [`Skip::Hdf5`] carries it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Hdf5Skip {
    /// The HDF5 reader cannot open or read the file.
    #[error("cannot be read as HDF5: {cause}")]
    Unreadable {
        /// The reader's words.
        cause: String,
    },
    /// The file is shorter than its superblock says: a copy or a recorder cut short.
    #[error("the file is cut short: its superblock says {expected} bytes, it holds {size}")]
    CutShort {
        /// The end of file address the superblock records.
        expected: u64,
        /// The file's size.
        size: u64,
    },
    /// The file holds none of the layouts read with no recipe.
    #[error(
        "holds no known episode layout (ALOHA /observations and /action, or robomimic/LIBERO data/demo_N); its root holds [{found}]"
    )]
    UnknownLayout {
        /// The root's groups and datasets.
        found: String,
    },
    /// A demo (or an ALOHA file) without a key its layout needs.
    #[error("has no {key}")]
    MissingKey {
        /// The key, from the demo's group.
        key: String,
    },
    /// The arrays of one demo disagree in length.
    #[error("its arrays disagree in length: {detail}")]
    LengthsDisagree {
        /// Each array and its rows.
        detail: String,
    },
    /// An array of a shape or type the layout does not allow.
    #[error("{key} has {detail}")]
    BadArray {
        /// The array's key.
        key: String,
        /// What it has and what was expected.
        detail: String,
    },
    /// A source rate the run's rate does not divide.
    #[error("is recorded at {rate} Hz ({origin}), which a run at {fps} fps cannot subsample")]
    Rate {
        /// The source's rate.
        rate: u32,
        /// Where the rate came from.
        origin: String,
        /// The run's rate.
        fps: u32,
    },
}

fn spans_note(streams: &[Span]) -> String {
    let spans: Vec<String> = streams.iter().map(ToString::to_string).collect();
    format!("first and last sample of each stream: {}", spans.join(", "))
}

/// The start of the fix for a frame that does not decode, by what was wrong.
fn frame_advice(cause: &FrameError) -> &'static str {
    use crate::jpeg::JpegError;
    match cause {
        FrameError::Jpeg(JpegError::Truncated { .. }) => {
            "the frame's data stops early (a recorder or a copy cut short); re-copy the source if its original is complete; "
        }
        FrameError::Jpeg(JpegError::Corrupt { .. }) | FrameError::Png { .. } => {
            "the frame's bytes are damaged; re-copy the source if its original is intact; "
        }
        _ => "",
    }
}

impl Hdf5Skip {
    /// What the user can do about it, and what happened to the file or demo.
    #[must_use]
    pub fn fix(&self) -> String {
        match self {
            Self::Unreadable { .. } => {
                "check that it is an HDF5 file (h5dump -H FILE); it is skipped".into()
            }
            Self::CutShort { .. } => {
                "the file is skipped; copy it again from the original (a copy or a recording that stopped early)".into()
            }
            Self::UnknownLayout { .. } => {
                "name its camera, state and action keys in the recipe's [hdf5] section; it is skipped".into()
            }
            Self::MissingKey { .. } | Self::LengthsDisagree { .. } | Self::BadArray { .. } => {
                "the demo is skipped; the file's other demos are read".into()
            }
            Self::Rate { rate, .. } => format!(
                "ingest at {rate} fps or a divisor of it, or set hdf5.source_fps in the recipe if the rate is wrong; it is skipped"
            ),
        }
    }
}

impl Skip {
    /// What the user can do about it, and what happened to the record.
    #[must_use]
    #[allow(clippy::too_many_lines, reason = "one arm per reason")]
    pub fn fix(&self) -> String {
        match self {
            Self::Unreadable { format, .. } => {
                format!("check that it is a readable {format}; it is skipped")
            }
            Self::Truncated { .. } => {
                "the rest of the log is lost; re-export it from the recorder if it still exists"
                    .into()
            }
            Self::Corrupt { .. } => {
                "the episode (or the rest of the file) is skipped; re-export the log if the recorder still has it".into()
            }
            Self::NotASource { kind } => kind.fix().to_owned(),
            Self::NoCameraTopic { .. } | Self::NoStateTopic => {
                "map the topics in a recipe (examples in datasets/)".into()
            }
            Self::NoCameraFolder { folder } => format!(
                "a BridgeData trajectory keeps its camera frames in {folder}/im_{{t}}.jpg; it is skipped"
            ),
            Self::NoCamera { .. } => {
                "check [[mcap.cameras]] topic names against `mcap info`; the episode is skipped"
                    .into()
            }
            Self::Stale { .. } => {
                "raise mcap.max_staleness_s or fix the mapping; the episode is skipped".into()
            }
            Self::NotMonotonic { .. }
            | Self::NoMessages { .. }
            | Self::NoCompleteTick { .. }
            | Self::NotCdr { .. }
            | Self::UnmappableType { .. }
            | Self::WidthChanges { .. }
            | Self::UnnamedValues { .. } => {
                "fix the recipe or the log; the episode is skipped".into()
            }
            Self::NamesMismatch { .. } => {
                "make `names` in the recipe match the message sizes; the episode is skipped".into()
            }
            Self::Undecodable { .. } => "the message is skipped".into(),
            Self::BadImage(FrameError::UnknownEncoding(_)) => {
                "convert the topic to a supported encoding; the frame is dropped".into()
            }
            Self::BadImage(_) => "the frame is dropped".into(),
            Self::UndecodableFrame { cause } => {
                format!("{}the tick reuses the previous frame", frame_advice(cause))
            }
            Self::UndecodableFirstFrame { cause } => format!(
                "{}the episode is skipped",
                match frame_advice(cause) {
                    "" => "check the camera topic's encoding; ",
                    advice => advice,
                }
            ),
            Self::FrameMissing { .. } => "the episode is skipped".into(),
            Self::NoEpisode { by_boundary: true } => {
                "the boundary topic carried no start marker; check mcap.episodes.start".into()
            }
            Self::NoEpisode { by_boundary: false } => {
                "check mcap.episodes.metadata_name".into()
            }
            Self::WrongRate { .. } => "ingest BridgeData at 5 fps".into(),
            Self::Pickle(PickleError::ForbiddenGlobal { .. }) => {
                "the pickle holds objects other than arrays; re-save it with numpy arrays, numbers and strings only; it is skipped".into()
            }
            Self::Pickle(PickleError::UnknownOpcode { .. }) => {
                "re-save the pickle with protocol 2 to 5 (numpy's pickle.dump default); it is skipped".into()
            }
            Self::Pickle(_) | Self::CannotRead { .. } => {
                "re-copy the trajectory from the original collection; it is skipped".into()
            }
            Self::MissingArray { expected, .. } => format!("{expected}; it is skipped"),
            Self::BadArray { .. } | Self::Incomplete { .. } => {
                "the trajectory is incomplete; it is skipped".into()
            }
            Self::TooShort { .. } => "an episode needs at least 2 frames; it is skipped".into(),
            Self::FlaggedFailed => "the trajectory is skipped".into(),
            Self::MissingCamera { .. } => {
                "name only cameras every source has, map the cameras in a recipe, or ingest it into another dataset; it is skipped".into()
            }
            Self::BadRecordCrc { part: "length", .. } => {
                "the rest of the shard cannot be framed and is skipped; re-download the shard".into()
            }
            Self::BadRecordCrc { .. } => {
                "the episode is skipped and the shard's other records are read; re-download the shard".into()
            }
            Self::TruncatedShard { .. } => {
                "the cut episode is skipped; re-download the shard (dataset_info.json's numBytes gives the split's size)".into()
            }
            Self::ShardLength { .. } => {
                "check that the shard is the one its dataset_info.json describes; the episodes found are ingested".into()
            }
            Self::InstructionChanges { .. } => {
                "an episode has one instruction: split the episode at the change, or name another instruction feature in the recipe (rlds.instruction); it is skipped".into()
            }
            Self::UnknownRate { .. } => {
                "set rlds.source_fps in a recipe to the dataset's control rate; it is skipped".into()
            }
            Self::RateDiffers { source_fps, .. } => format!(
                "ingest it at {source_fps} fps (each RLDS step is one frame), or set rlds.source_fps in a recipe if that rate is wrong; it is skipped"
            ),
            Self::BadTfdsFolder { .. } => {
                "a shard is read with the dataset_info.json and features.json TFDS wrote beside it; re-copy the dataset folder; it is skipped".into()
            }
            Self::BadExample { .. } | Self::UnknownImageFormat { .. } => {
                "the episode is skipped".into()
            }
            Self::RldsUnmapped { role, .. } => format!(
                "name the feature in a recipe (rlds.{role}, a step key such as \"observation/state\"); it is skipped"
            ),
            Self::Hdf5(skip) => skip.fix(),
            Self::WidthMismatch { .. } => {
                "map the same state/action components for every source (a recipe), or ingest it into another dataset; it is skipped".into()
            }
        }
    }
}

/// Where a stream's samples lie, in seconds from tick 0 (for messages).
#[derive(Debug, Clone, PartialEq)]
pub struct Span {
    /// The camera's or stream's topic.
    pub topic: String,
    /// First and last sample; `None` for a stream without any.
    pub seconds: Option<(f64, f64)>,
}

impl std::fmt::Display for Span {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.seconds {
            Some((first, last)) => write!(f, "{} {first:.3}..{last:.3} s", self.topic),
            None => write!(f, "{} no sample", self.topic),
        }
    }
}

/// Which samples of one stream go back in time; a [`Skip::NotMonotonic`] carries it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Backwards {
    /// A camera frame stamped before the frame offered before it.
    #[error("frame {frame} is stamped {at_s:.3} s, before the previous frame ({previous_s:.3} s)")]
    Frame {
        /// The frame's index in its camera stream.
        frame: usize,
        /// Its stamp, in seconds from tick 0.
        at_s: f64,
        /// The previous frame's stamp, in seconds from tick 0.
        previous_s: f64,
    },
    /// A state or command message stamped before the one before it.
    #[error("message {message} is stamped before message {previous}")]
    Message {
        /// The message's index in its stream.
        message: usize,
        /// The index of the message before it.
        previous: usize,
    },
}

/// Recordings grifdata does not read as files of their own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordingKind {
    /// A rosbag2 sqlite3 storage file outside a bag folder.
    Db3,
    /// A rosbag2 storage file compressed whole (`compression_mode: file`).
    CompressedBagFile,
    /// A `TFRecord` shard outside a TFDS dataset folder.
    TfRecord,
}

impl RecordingKind {
    /// What it is, in words.
    #[must_use]
    pub fn describe(self) -> &'static str {
        match self {
            Self::Db3 => "a rosbag2 sqlite3 storage file with no metadata.yaml beside it",
            Self::CompressedBagFile => {
                "a rosbag2 storage file compressed whole (zstd file compression)"
            }
            Self::TfRecord => {
                "a TFRecord shard outside a TFDS dataset folder (no dataset_info.json beside it)"
            }
        }
    }

    /// What to do about it.
    #[must_use]
    pub fn fix(self) -> &'static str {
        match self {
            Self::Db3 => {
                "pass its bag folder, the one that holds metadata.yaml (`ros2 bag reindex FOLDER` writes a missing one)"
            }
            Self::CompressedBagFile => {
                "decompress the bag first (`ros2 bag decompress`), then pass its folder"
            }
            Self::TfRecord => {
                "pass the TFDS dataset folder that holds it, with the dataset_info.json and features.json TFDS wrote beside its shards"
            }
        }
    }
}
