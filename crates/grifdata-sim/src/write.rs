//! Source files as real clients write them: ROS 2 MCAP (CDR, full ros2msg schemas, zstd
//! chunks) and BridgeData raw folders (Python pickles with numpy arrays, JPEG frames); and
//! [`WriteError`], why one could not be written.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Why a source file could not be written. Each cause is part of the message, so it is not
/// chained again.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// A file or folder could not be created or written.
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted (`create`, `write`).
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        cause: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("cannot write the MCAP log {}: {cause}", path.display())]
    Mcap {
        /// The log.
        path: PathBuf,
        /// The writer's error.
        cause: mcap::McapError,
    },
    /// A camera frame could not be encoded.
    #[error("cannot encode a {width}x{height} frame as JPEG: {cause}")]
    Encode {
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
        /// The encoder's error.
        cause: jpeg_encoder::EncodingError,
    },
}

/// A closure that makes an I/O error on `path` a [`WriteError::Io`] doing `action`.
pub(crate) fn io(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> WriteError {
    let path = path.to_path_buf();
    move |cause| WriteError::Io {
        action,
        path,
        cause,
    }
}

/// ROS 2 message definitions, concatenated the way rosbag2 stores them.
mod msgdefs {
    pub const TIME: &str = "int32 sec\nuint32 nanosec\n";
    pub const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
    pub const POINT: &str = "float64 x\nfloat64 y\nfloat64 z\n";
    pub const QUATERNION: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
    pub const POSE: &str = "Point position\nQuaternion orientation\n";
    pub const VECTOR3: &str = "float64 x\nfloat64 y\nfloat64 z\n";
    pub const TWIST: &str = "Vector3  linear\nVector3  angular\n";

    fn concat(root: &str, deps: &[(&str, &str)]) -> String {
        let mut text = root.to_owned();
        for (name, def) in deps {
            text.push_str(&"=".repeat(80));
            text.push_str("\nMSG: ");
            text.push_str(name);
            text.push('\n');
            text.push_str(def);
        }
        text
    }

    pub fn compressed_image() -> String {
        concat(
            "std_msgs/Header header\nstring format\nuint8[] data\n",
            &[
                ("std_msgs/Header", HEADER),
                ("builtin_interfaces/Time", TIME),
            ],
        )
    }
    pub fn joint_state() -> String {
        concat(
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
            &[
                ("std_msgs/Header", HEADER),
                ("builtin_interfaces/Time", TIME),
            ],
        )
    }
    pub fn pose_stamped() -> String {
        concat(
            "std_msgs/Header header\nPose pose\n",
            &[
                ("std_msgs/Header", HEADER),
                ("builtin_interfaces/Time", TIME),
                ("geometry_msgs/Pose", POSE),
                ("geometry_msgs/Point", POINT),
                ("geometry_msgs/Quaternion", QUATERNION),
            ],
        )
    }
    pub fn twist_stamped() -> String {
        concat(
            "std_msgs/Header header\nTwist twist\n",
            &[
                ("std_msgs/Header", HEADER),
                ("builtin_interfaces/Time", TIME),
                ("geometry_msgs/Twist", TWIST),
                ("geometry_msgs/Vector3", VECTOR3),
            ],
        )
    }
}

/// A little-endian CDR message.
struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Self {
        Self(vec![0, 1, 0, 0])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend(v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.align(4);
        self.0.extend(v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        self.0.extend(v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend(s.as_bytes());
        self.0.push(0);
    }
    fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.0.extend(b);
    }
    fn f64s(&mut self, v: &[f64]) {
        self.u32(v.len() as u32);
        for x in v {
            self.f64(*x);
        }
    }
    fn header(&mut self, stamp: i64, frame: &str) {
        self.u32((stamp / 1_000_000_000) as u32);
        self.u32((stamp % 1_000_000_000) as u32);
        self.string(frame);
    }
}

/// One recorded teleop episode for MCAP.
pub struct McapEpisode<'a> {
    /// Start time, ns since the epoch.
    pub t0: i64,
    /// Camera frames: (offset ns, JPEG bytes).
    pub camera: &'a [(i64, Vec<u8>)],
    /// End-effector states at the control rate: (offset ns, x y z roll pitch yaw gripper).
    pub states: &'a [(i64, [f64; 7])],
    /// Actions at the control rate.
    pub actions: &'a [(i64, [f64; 7])],
    /// Joint positions at the state rate (7 joints).
    pub joints: &'a [(i64, [f64; 7])],
    /// Instruction, only for labeled episodes.
    pub instruction: Option<&'a str>,
    /// Metadata record `episode` (`scene`, `source_kind`, ...).
    pub metadata: BTreeMap<String, String>,
    /// Control period, ns.
    pub period: i64,
}

fn quaternion(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// Writes one episode as a ROS 2 MCAP file.
pub fn write_mcap(path: &Path, episode: &McapEpisode<'_>) -> Result<(), WriteError> {
    let file = std::fs::File::create(path).map_err(io("create", path))?;
    let e = |cause: mcap::McapError| WriteError::Mcap {
        path: path.to_path_buf(),
        cause,
    };
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(1 << 20))
        .profile("ros2")
        .create(std::io::BufWriter::new(file))
        .map_err(e)?;
    let none = BTreeMap::new();
    let image = w
        .add_schema(
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            msgdefs::compressed_image().as_bytes(),
        )
        .map_err(e)?;
    let joints = w
        .add_schema(
            "sensor_msgs/msg/JointState",
            "ros2msg",
            msgdefs::joint_state().as_bytes(),
        )
        .map_err(e)?;
    let pose = w
        .add_schema(
            "geometry_msgs/msg/PoseStamped",
            "ros2msg",
            msgdefs::pose_stamped().as_bytes(),
        )
        .map_err(e)?;
    let twist = w
        .add_schema(
            "geometry_msgs/msg/TwistStamped",
            "ros2msg",
            msgdefs::twist_stamped().as_bytes(),
        )
        .map_err(e)?;
    let float = w
        .add_schema("std_msgs/msg/Float32", "ros2msg", b"float32 data\n")
        .map_err(e)?;
    let string = w
        .add_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        .map_err(e)?;
    let c_image = w
        .add_channel(image, "/camera/color/image_raw/compressed", "cdr", &none)
        .map_err(e)?;
    let c_joints = w
        .add_channel(joints, "/joint_states", "cdr", &none)
        .map_err(e)?;
    let c_pose = w.add_channel(pose, "/eef_pose", "cdr", &none).map_err(e)?;
    let c_twist = w
        .add_channel(twist, "/cmd_twist", "cdr", &none)
        .map_err(e)?;
    let c_grip = w
        .add_channel(float, "/gripper_cmd", "cdr", &none)
        .map_err(e)?;
    let c_lang = match episode.instruction {
        Some(_) => Some(
            w.add_channel(string, "/task/instruction", "cdr", &none)
                .map_err(e)?,
        ),
        None => None,
    };
    let t0 = episode.t0;
    let mut messages: Vec<(i64, u16, Vec<u8>)> = Vec::new();
    for (t, jpeg) in episode.camera {
        let mut m = Cdr::new();
        m.header(t0 + t, "camera_color_optical_frame");
        m.string("jpeg");
        m.bytes(jpeg);
        messages.push((t0 + t + 11_000_000, c_image, m.0));
    }
    for (t, s) in episode.states {
        let mut m = Cdr::new();
        m.header(t0 + t, "panda_link0");
        for v in &s[..3] {
            m.f64(*v);
        }
        for v in quaternion(s[3], s[4], s[5]) {
            m.f64(v);
        }
        messages.push((t0 + t + 700_000, c_pose, m.0));
    }
    let names: Vec<String> = (1..=7).map(|i| format!("panda_joint{i}")).collect();
    for (t, q) in episode.joints {
        let mut m = Cdr::new();
        m.header(t0 + t, "");
        m.u32(names.len() as u32);
        for n in &names {
            m.string(n);
        }
        m.f64s(q);
        m.f64s(&[0.0; 7]);
        m.f64s(&[0.0; 7]);
        messages.push((t0 + t + 500_000, c_joints, m.0));
    }
    let rate = 1e9 / episode.period as f64;
    for (t, a) in episode.actions {
        let mut m = Cdr::new();
        m.header(t0 + t, "panda_link0");
        // The operator's command as a velocity: the per-tick delta times the control rate.
        for v in &a[..6] {
            m.f64(*v * rate);
        }
        messages.push((t0 + t + 300_000, c_twist, m.0));
        let mut g = Cdr::new();
        g.f32(a[6] as f32);
        messages.push((t0 + t + 350_000, c_grip, g.0));
    }
    if let (Some(text), Some(channel)) = (episode.instruction, c_lang) {
        let mut m = Cdr::new();
        m.string(text);
        messages.push((t0 + 10_000_000, channel, m.0));
    }
    messages.sort_by_key(|(t, c, _)| (*t, *c));
    let mut sequence: BTreeMap<u16, u32> = BTreeMap::new();
    for (t, channel, data) in &messages {
        let seq = sequence.entry(*channel).or_insert(0);
        *seq += 1;
        let header = mcap::records::MessageHeader {
            channel_id: *channel,
            sequence: *seq,
            log_time: *t as u64,
            publish_time: *t as u64,
        };
        w.write_to_known_channel(&header, data).map_err(e)?;
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "episode".into(),
        metadata: episode.metadata.clone(),
    })
    .map_err(e)?;
    w.finish().map_err(e)?;
    Ok(())
}

/// A Python value for the pickle writer.
#[derive(Debug, Clone)]
pub enum Py {
    /// `True` / `False`.
    Bool(bool),
    /// An int.
    Int(i64),
    /// A float.
    Float(f64),
    /// A str.
    Str(String),
    /// A list.
    List(Vec<Py>),
    /// A dict with str keys, in order.
    Dict(Vec<(String, Py)>),
    /// A C-ordered float64 numpy array.
    Array {
        /// Shape.
        shape: Vec<usize>,
        /// Values, row-major.
        data: Vec<f64>,
    },
}

/// Pickles `value` with protocol 3 the way numpy 1.x pickles arrays
/// (`numpy.core.multiarray._reconstruct` and `ndarray.__setstate__`).
#[must_use]
pub fn pickle(value: &Py) -> Vec<u8> {
    let mut out = vec![0x80, 3];
    emit(&mut out, value);
    out.push(b'.');
    out
}

fn emit_str(out: &mut Vec<u8>, s: &str) {
    out.push(b'X');
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

fn emit(out: &mut Vec<u8>, value: &Py) {
    match value {
        Py::Bool(b) => out.push(if *b { 0x88 } else { 0x89 }),
        Py::Int(i) => {
            out.push(b'J');
            out.extend((*i as i32).to_le_bytes());
        }
        Py::Float(f) => {
            out.push(b'G');
            out.extend(f.to_be_bytes());
        }
        Py::Str(s) => emit_str(out, s),
        Py::List(items) => {
            out.push(b']');
            if !items.is_empty() {
                out.push(b'(');
                for item in items {
                    emit(out, item);
                }
                out.push(b'e');
            }
        }
        Py::Dict(entries) => {
            out.push(b'}');
            if !entries.is_empty() {
                out.push(b'(');
                for (k, v) in entries {
                    emit_str(out, k);
                    emit(out, v);
                }
                out.push(b'u');
            }
        }
        Py::Array { shape, data } => {
            out.extend(b"cnumpy.core.multiarray\n_reconstruct\n");
            out.extend(b"cnumpy\nndarray\n");
            out.extend([b'K', 0, 0x85]); // (0,)
            out.extend([b'C', 1, b'b']); // b'b'
            out.push(0x87); // TUPLE3
            out.push(b'R');
            // state: (1, shape, dtype, False, raw bytes)
            out.push(b'(');
            out.extend([b'K', 1]);
            out.push(b'(');
            for d in shape {
                out.push(b'J');
                out.extend((*d as i32).to_le_bytes());
            }
            out.push(b't');
            out.extend(b"cnumpy\ndtype\n");
            emit_str(out, "f8");
            out.push(0x89);
            out.push(0x88);
            out.push(0x87);
            out.push(b'R');
            out.push(b'(');
            out.extend([b'K', 3]);
            emit_str(out, "<");
            out.extend([b'N', b'N', b'N']);
            out.push(b'J');
            out.extend((-1_i32).to_le_bytes());
            out.push(b'J');
            out.extend((-1_i32).to_le_bytes());
            out.extend([b'K', 0]);
            out.push(b't');
            out.push(b'b');
            out.push(0x89);
            let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
            out.push(b'B');
            out.extend((bytes.len() as u32).to_le_bytes());
            out.extend(bytes);
            out.push(b't');
            out.push(b'b');
        }
    }
}

/// One scripted trajectory for a Bridge raw folder.
pub struct BridgeTrajectory<'a> {
    /// JPEG frames, one per state.
    pub images: &'a [Vec<u8>],
    /// States T x 7.
    pub states: &'a [[f64; 7]],
    /// Actions (T-1) x 7.
    pub actions: &'a [[f64; 7]],
    /// Instruction, only for labeled ones.
    pub instruction: Option<&'a str>,
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let mut f = std::fs::File::create(path).map_err(io("create", path))?;
    f.write_all(bytes).map_err(io("write", path))
}

fn eef_transform(s: &[f64; 7]) -> Vec<f64> {
    let (sr, cr) = s[3].sin_cos();
    let (sp, cp) = s[4].sin_cos();
    let (sy, cy) = s[5].sin_cos();
    let r = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ];
    // R(rpy) * default_rot, default_rot = [[0,0,1],[0,1,0],[-1,0,0]].
    let d = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]];
    let mut m = vec![0.0; 16];
    for i in 0..3 {
        for j in 0..3 {
            m[i * 4 + j] = (0..3).map(|k| r[i][k] * d[k][j]).sum();
        }
        m[i * 4 + 3] = s[i];
    }
    m[15] = 1.0;
    m
}

/// Writes one trajectory folder `traj{i}` with its pickles, frames and `lang.txt`.
pub fn write_bridge_trajectory(
    dir: &Path,
    t: &BridgeTrajectory<'_>,
    start_time: f64,
) -> Result<(), WriteError> {
    let images = dir.join("images0");
    std::fs::create_dir_all(&images).map_err(io("create", &images))?;
    for (k, jpeg) in t.images.iter().enumerate() {
        write_file(&images.join(format!("im_{k}.jpg")), jpeg)?;
    }
    let n = t.states.len();
    let array = |rows: usize, cols: usize, f: &dyn Fn(usize, usize) -> f64| Py::Array {
        shape: vec![rows, cols],
        data: (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(r, c)| f(r, c))
            .collect(),
    };
    let full = array(n, 7, &|r, c| t.states[r][c]);
    let qpos = array(n, 6, &|r, c| (t.states[r][c % 3] * (c as f64 + 1.0)).sin());
    let zeros6 = array(n, 6, &|_, _| 0.0);
    let transforms = Py::Array {
        shape: vec![n, 4, 4],
        data: t.states.iter().flat_map(eef_transform).collect(),
    };
    let bounds = |v: f64| array(n, 5, &|_, c| if c < 3 { v * 0.4 } else { v * 3.2 });
    let times = Py::Array {
        shape: vec![n],
        data: (0..n).map(|k| start_time + k as f64 * 0.2).collect(),
    };
    let obs = Py::Dict(vec![
        ("full_state".into(), full.clone()),
        ("state".into(), full.clone()),
        ("qpos".into(), qpos),
        ("qvel".into(), zeros6.clone()),
        ("joint_effort".into(), zeros6),
        ("desired_state".into(), full),
        ("eef_transform".into(), transforms),
        ("high_bound".into(), bounds(1.0)),
        ("low_bound".into(), bounds(-1.0)),
        ("time_stamp".into(), times.clone()),
        (
            "env_done".into(),
            Py::Array {
                shape: vec![n],
                data: vec![0.0; n],
            },
        ),
        ("t_get_obs".into(), times),
    ]);
    write_file(&dir.join("obs_dict.pkl"), &pickle(&obs))?;
    let identity: Vec<f64> = (0..16)
        .map(|i| if i % 5 == 0 { 1.0 } else { 0.0 })
        .collect();
    let steps: Vec<Py> = t
        .actions
        .iter()
        .enumerate()
        .map(|(k, a)| {
            Py::Dict(vec![
                (
                    "actions".into(),
                    Py::Array {
                        shape: vec![7],
                        data: a.to_vec(),
                    },
                ),
                (
                    "new_robot_transform".into(),
                    Py::Array {
                        shape: vec![4, 4],
                        data: eef_transform(&t.states[(k + 1).min(n - 1)]),
                    },
                ),
                (
                    "delta_robot_transform".into(),
                    Py::Array {
                        shape: vec![4, 4],
                        data: identity.clone(),
                    },
                ),
                ("policy_type".into(), Py::Str("ScriptedPolicy".into())),
            ])
        })
        .collect();
    write_file(&dir.join("policy_out.pkl"), &pickle(&Py::List(steps)))?;
    let agent = Py::Dict(vec![
        ("traj_ok".into(), Py::Bool(true)),
        ("term_t".into(), Py::Int(n as i64 - 1)),
        (
            "camera_info".into(),
            Py::List(vec![Py::Dict(vec![
                ("name".into(), Py::Str("images0".into())),
                ("fps".into(), Py::Float(5.0)),
            ])]),
        ),
    ]);
    write_file(&dir.join("agent_data.pkl"), &pickle(&agent))?;
    if let Some(text) = t.instruction {
        write_file(
            &dir.join("lang.txt"),
            format!("{text}\nconfidence: 1\n").as_bytes(),
        )?;
    }
    Ok(())
}
