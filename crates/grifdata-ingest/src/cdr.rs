//! Decoding of the message types a robot log carries for ingest, in the two wire formats
//! of the same message definitions: ROS 2 CDR (XCDR1, little and big endian; [`decode`]) and
//! ROS 1 serialization (little endian, packed, `Header` with a `seq`, `time` as two u32;
//! [`decode_ros1`]). Both give the same [`RosMessage`]. Schema names are accepted as
//! `pkg/msg/Type` (ROS 2) and `pkg/Type` (ROS 1), normalised by [`canonical_type`] alone.

/// What can go wrong decoding a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The payload ends inside a field.
    #[error("{wire} payload ends at byte {offset} inside {field}; the message is truncated")]
    Truncated {
        /// The wire format: "CDR" or "ROS 1".
        wire: &'static str,
        /// Where it ended.
        offset: usize,
        /// The field being read.
        field: &'static str,
    },
    /// An encapsulation other than plain CDR.
    #[error(
        "unsupported CDR encapsulation {kind:#06x}; plain CDR (0x0000 big endian, 0x0001 little endian) is read"
    )]
    Encapsulation {
        /// The 2-byte representation identifier.
        kind: u16,
    },
    /// A string that is not UTF-8.
    #[error("string field {field} is not UTF-8")]
    Utf8 {
        /// The field.
        field: &'static str,
    },
}

type Result<T> = std::result::Result<T, CdrError>;

/// A decoded message.
#[derive(Debug, Clone, PartialEq)]
pub enum RosMessage {
    /// `sensor_msgs/Image`.
    Image {
        /// Header stamp in nanoseconds.
        stamp_nanos: i64,
        /// Rows.
        height: u32,
        /// Columns.
        width: u32,
        /// Pixel encoding, e.g. `rgb8`.
        encoding: String,
        /// Byte order of multi-byte pixels.
        is_bigendian: bool,
        /// Bytes per row.
        step: u32,
        /// Pixels.
        data: Vec<u8>,
    },
    /// `sensor_msgs/CompressedImage`.
    CompressedImage {
        /// Header stamp in nanoseconds.
        stamp_nanos: i64,
        /// e.g. `jpeg`, `png`, `rgb8; jpeg compressed bgr8`.
        format: String,
        /// The encoded image.
        data: Vec<u8>,
    },
    /// `sensor_msgs/JointState`.
    JointState {
        /// Header stamp in nanoseconds.
        stamp_nanos: i64,
        /// Joint names.
        names: Vec<String>,
        /// Positions.
        position: Vec<f64>,
        /// Velocities.
        velocity: Vec<f64>,
        /// Efforts.
        effort: Vec<f64>,
    },
    /// `geometry_msgs/PoseStamped`.
    Pose {
        /// Header stamp in nanoseconds.
        stamp_nanos: i64,
        /// x, y, z.
        position: [f64; 3],
        /// Quaternion x, y, z, w.
        orientation: [f64; 4],
    },
    /// `geometry_msgs/TwistStamped`.
    Twist {
        /// Header stamp in nanoseconds.
        stamp_nanos: i64,
        /// Linear velocity.
        linear: [f64; 3],
        /// Angular velocity.
        angular: [f64; 3],
    },
    /// `std_msgs/Float32`.
    Float32(f32),
    /// `geometry_msgs/Twist`: a velocity command without a header (timed by log time).
    Velocity {
        /// Linear velocity.
        linear: [f64; 3],
        /// Angular velocity.
        angular: [f64; 3],
    },
    /// `std_msgs/Float64MultiArray` or `Float32MultiArray` (values as f64, with the layout's
    /// dimension labels), or `std_msgs/Float64` as one value with no labels.
    Float64Array {
        /// The data.
        values: Vec<f64>,
        /// `layout.dim[*].label`, in order (empty labels kept).
        labels: Vec<String>,
    },
    /// `std_msgs/String`.
    Text(String),
}

impl RosMessage {
    /// The header stamp (ns) of a message that has a header.
    #[must_use]
    pub fn stamp(&self) -> Option<i64> {
        match self {
            Self::Image { stamp_nanos, .. }
            | Self::CompressedImage { stamp_nanos, .. }
            | Self::JointState { stamp_nanos, .. }
            | Self::Pose { stamp_nanos, .. }
            | Self::Twist { stamp_nanos, .. } => Some(*stamp_nanos),
            _ => None,
        }
    }

    /// The numbers of a numeric message and their default names: a pose as x, y, z, roll,
    /// pitch, yaw; a twist as its six velocities; a joint state's `field` (position by
    /// default) under its joint names; a scalar or an array under its layout labels, else
    /// `stem` (`stem_0`, `stem_1`, ...). `None` for a message that is not numeric.
    #[must_use]
    pub fn values(&self, field: Option<&str>, stem: &str) -> Option<(Vec<f64>, Vec<String>)> {
        let axes = || -> Vec<String> {
            ["x", "y", "z", "roll", "pitch", "yaw"]
                .iter()
                .map(|s| (*s).to_owned())
                .collect()
        };
        let last = stem.to_owned();
        let (values, names) = match self {
            Self::Pose {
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
            Self::Twist {
                linear, angular, ..
            }
            | Self::Velocity { linear, angular } => (
                vec![
                    linear[0], linear[1], linear[2], angular[0], angular[1], angular[2],
                ],
                axes(),
            ),
            Self::JointState {
                names,
                position,
                velocity,
                effort,
                ..
            } => {
                let values = match field.unwrap_or("position") {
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
            Self::Float32(v) => (vec![f64::from(*v)], vec![last]),
            Self::Float64Array { values, labels } => {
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
        Some((values, names))
    }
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

/// The message encoding (an MCAP channel's `message_encoding`) of ROS 2 CDR.
pub const CDR: &str = "cdr";
/// The message encoding of ROS 1 serialization.
pub const ROS1: &str = "ros1";

/// Whether payloads in `message_encoding` can be decoded ([`CDR`] or [`ROS1`]).
#[must_use]
pub fn is_decodable(message_encoding: &str) -> bool {
    message_encoding == CDR || message_encoding == ROS1
}

/// Decodes a payload of `schema_name` in `message_encoding`: [`ROS1`] by [`decode_ros1`],
/// anything else as CDR by [`decode`].
pub fn decode_as(
    message_encoding: &str,
    schema_name: &str,
    payload: &[u8],
) -> Result<Option<RosMessage>> {
    if message_encoding == ROS1 {
        decode_ros1(schema_name, payload)
    } else {
        decode(schema_name, payload)
    }
}

/// `pkg/msg/Type` or `pkg/Type` as `pkg/Type`.
#[must_use]
pub fn canonical_type(schema_name: &str) -> String {
    let parts: Vec<&str> = schema_name.split('/').collect();
    match parts.as_slice() {
        [package, "msg", name] => format!("{package}/{name}"),
        _ => schema_name.to_owned(),
    }
}

struct Reader<'a> {
    body: &'a [u8],
    position: usize,
    little_endian: bool,
    /// ROS 1: no alignment, a `seq` in the header, `time` as two u32.
    ros1: bool,
    /// Bytes before `body` (the CDR encapsulation header), for offsets in errors.
    skipped: usize,
}

impl<'a> Reader<'a> {
    fn new(payload: &'a [u8]) -> Result<Self> {
        if payload.len() < 4 {
            return Err(CdrError::Truncated {
                wire: "CDR",
                offset: payload.len(),
                field: "encapsulation header",
            });
        }
        let kind = u16::from_be_bytes([payload[0], payload[1]]);
        let little_endian = match kind {
            0x0000 => false,
            0x0001 => true,
            _ => return Err(CdrError::Encapsulation { kind }),
        };
        Ok(Self {
            body: &payload[4..],
            position: 0,
            little_endian,
            ros1: false,
            skipped: 4,
        })
    }

    fn ros1(payload: &'a [u8]) -> Self {
        Self {
            body: payload,
            position: 0,
            little_endian: true,
            ros1: true,
            skipped: 0,
        }
    }

    fn truncated(&self, field: &'static str) -> CdrError {
        CdrError::Truncated {
            wire: if self.ros1 { "ROS 1" } else { "CDR" },
            offset: self.body.len() + self.skipped,
            field,
        }
    }

    fn bytes(&mut self, n: usize, field: &'static str) -> Result<&'a [u8]> {
        let end = self
            .position
            .checked_add(n)
            .filter(|e| *e <= self.body.len())
            .ok_or_else(|| self.truncated(field))?;
        let slice = &self.body[self.position..end];
        self.position = end;
        Ok(slice)
    }

    fn fixed<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N]> {
        // CDR primitives align to their size, counted from the end of the header; ROS 1
        // packs them.
        if !self.ros1 {
            self.position = self.position.next_multiple_of(N);
        }
        let mut out = [0; N];
        out.copy_from_slice(self.bytes(N, field)?);
        if !self.little_endian {
            out.reverse();
        }
        Ok(out)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8> {
        Ok(self.bytes(1, field)?[0])
    }

    fn u32(&mut self, field: &'static str) -> Result<u32> {
        self.fixed::<4>(field).map(u32::from_le_bytes)
    }

    fn i32(&mut self, field: &'static str) -> Result<i32> {
        self.fixed::<4>(field).map(i32::from_le_bytes)
    }

    fn f32(&mut self, field: &'static str) -> Result<f32> {
        self.fixed::<4>(field).map(f32::from_le_bytes)
    }

    fn f64(&mut self, field: &'static str) -> Result<f64> {
        self.fixed::<8>(field).map(f64::from_le_bytes)
    }

    fn string(&mut self, field: &'static str) -> Result<String> {
        let length = self.u32(field)? as usize;
        let raw = self.bytes(length, field)?;
        let text = raw.strip_suffix(&[0]).unwrap_or(raw);
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::Utf8 { field })
    }

    fn byte_sequence(&mut self, field: &'static str) -> Result<Vec<u8>> {
        let length = self.u32(field)? as usize;
        Ok(self.bytes(length, field)?.to_vec())
    }

    /// A sequence's length, checked against the bytes left for `element` bytes each.
    fn sequence_length(&mut self, field: &'static str, element: usize) -> Result<usize> {
        let length = self.u32(field)? as usize;
        if length > self.body.len() / element + 1 {
            return Err(self.truncated(field));
        }
        Ok(length)
    }

    fn f64_sequence(&mut self, field: &'static str) -> Result<Vec<f64>> {
        let length = self.sequence_length(field, 8)?;
        (0..length).map(|_| self.f64(field)).collect()
    }

    fn f32_sequence(&mut self, field: &'static str) -> Result<Vec<f64>> {
        let length = self.sequence_length(field, 4)?;
        (0..length)
            .map(|_| self.f32(field).map(f64::from))
            .collect()
    }

    fn header(&mut self) -> Result<i64> {
        // ROS 1: `uint32 seq`, then `time stamp` as unsigned seconds and nanoseconds.
        let seconds = if self.ros1 {
            self.u32("header.seq")?;
            i64::from(self.u32("header.stamp.secs")?)
        } else {
            i64::from(self.i32("header.stamp.sec")?)
        };
        let nanos = self.u32("header.stamp.nanosec")?;
        self.string("header.frame_id")?;
        Ok(seconds * 1_000_000_000 + i64::from(nanos))
    }

    fn vector3(&mut self, field: &'static str) -> Result<[f64; 3]> {
        Ok([self.f64(field)?, self.f64(field)?, self.f64(field)?])
    }
}

/// Decodes a CDR payload of `schema_name`; `Ok(None)` for types ingest does not use.
pub fn decode(schema_name: &str, payload: &[u8]) -> Result<Option<RosMessage>> {
    let kind = canonical_type(schema_name);
    if !is_known(&kind) {
        return Ok(None);
    }
    decode_fields(&kind, &mut Reader::new(payload)?)
}

/// Decodes a ROS 1 payload of `schema_name` (`pkg/Type`, as a ROS 1 bag names it, or
/// `pkg/msg/Type`); `Ok(None)` for types ingest does not use.
pub fn decode_ros1(schema_name: &str, payload: &[u8]) -> Result<Option<RosMessage>> {
    let kind = canonical_type(schema_name);
    if !is_known(&kind) {
        return Ok(None);
    }
    decode_fields(&kind, &mut Reader::ros1(payload))
}

fn is_known(kind: &str) -> bool {
    matches!(
        kind,
        "sensor_msgs/Image"
            | "sensor_msgs/CompressedImage"
            | "sensor_msgs/JointState"
            | "geometry_msgs/PoseStamped"
            | "geometry_msgs/TwistStamped"
            | "geometry_msgs/Twist"
            | "std_msgs/Float32"
            | "std_msgs/Float64"
            | "std_msgs/Float64MultiArray"
            | "std_msgs/Float32MultiArray"
            | "std_msgs/String"
    )
}

/// The fields of a message of a known canonical `kind`, in either wire format: the message
/// definitions are the same in ROS 1 and ROS 2 for every type read here.
fn decode_fields(kind: &str, r: &mut Reader<'_>) -> Result<Option<RosMessage>> {
    let message = match kind {
        "sensor_msgs/Image" => RosMessage::Image {
            stamp_nanos: r.header()?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")? != 0,
            step: r.u32("step")?,
            data: r.byte_sequence("data")?,
        },
        "sensor_msgs/CompressedImage" => RosMessage::CompressedImage {
            stamp_nanos: r.header()?,
            format: r.string("format")?,
            data: r.byte_sequence("data")?,
        },
        "sensor_msgs/JointState" => {
            let stamp_nanos = r.header()?;
            let count = r.u32("name")? as usize;
            if count > r.body.len() {
                return Err(r.truncated("name"));
            }
            let names = (0..count)
                .map(|_| r.string("name"))
                .collect::<Result<Vec<_>>>()?;
            RosMessage::JointState {
                stamp_nanos,
                names,
                position: r.f64_sequence("position")?,
                velocity: r.f64_sequence("velocity")?,
                effort: r.f64_sequence("effort")?,
            }
        }
        "geometry_msgs/PoseStamped" => RosMessage::Pose {
            stamp_nanos: r.header()?,
            position: r.vector3("pose.position")?,
            orientation: [
                r.f64("pose.orientation")?,
                r.f64("pose.orientation")?,
                r.f64("pose.orientation")?,
                r.f64("pose.orientation")?,
            ],
        },
        "geometry_msgs/TwistStamped" => RosMessage::Twist {
            stamp_nanos: r.header()?,
            linear: r.vector3("twist.linear")?,
            angular: r.vector3("twist.angular")?,
        },
        "std_msgs/Float32" => RosMessage::Float32(r.f32("data")?),
        "geometry_msgs/Twist" => RosMessage::Velocity {
            linear: r.vector3("linear")?,
            angular: r.vector3("angular")?,
        },
        "std_msgs/Float64" => RosMessage::Float64Array {
            values: vec![r.f64("data")?],
            labels: Vec::new(),
        },
        "std_msgs/Float64MultiArray" | "std_msgs/Float32MultiArray" => {
            let dimensions = r.u32("layout.dim")? as usize;
            let mut labels = Vec::new();
            for _ in 0..dimensions.min(r.body.len()) {
                labels.push(r.string("layout.dim.label")?);
                r.u32("layout.dim.size")?;
                r.u32("layout.dim.stride")?;
            }
            r.u32("layout.data_offset")?;
            let values = if kind == "std_msgs/Float32MultiArray" {
                r.f32_sequence("data")?
            } else {
                r.f64_sequence("data")?
            };
            RosMessage::Float64Array { values, labels }
        }
        _ => RosMessage::Text(r.string("data")?),
    };
    Ok(Some(message))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string_message(little_endian: bool, text: &str) -> Vec<u8> {
        let mut out = vec![0, u8::from(little_endian), 0, 0];
        let length = (text.len() + 1) as u32;
        out.extend(if little_endian {
            length.to_le_bytes()
        } else {
            length.to_be_bytes()
        });
        out.extend(text.as_bytes());
        out.push(0);
        out
    }

    #[test]
    fn both_byte_orders_and_both_type_spellings() {
        for little in [true, false] {
            let payload = string_message(little, "open the drawer");
            for name in ["std_msgs/msg/String", "std_msgs/String"] {
                assert_eq!(
                    decode(name, &payload).unwrap(),
                    Some(RosMessage::Text("open the drawer".into()))
                );
            }
        }
        let mut be_float = vec![0, 0, 0, 0];
        be_float.extend(1.5_f32.to_be_bytes());
        assert_eq!(
            decode("std_msgs/msg/Float32", &be_float).unwrap(),
            Some(RosMessage::Float32(1.5))
        );
        assert_eq!(decode("rcl_interfaces/msg/Log", &be_float).unwrap(), None);
    }

    #[test]
    fn truncation_and_bad_encapsulation_are_errors() {
        let payload = string_message(true, "open the drawer");
        assert!(matches!(
            decode("std_msgs/String", &payload[..10]),
            Err(CdrError::Truncated { .. })
        ));
        assert!(matches!(
            decode("std_msgs/String", &[0, 3, 0, 0, 1]),
            Err(CdrError::Encapsulation { kind: 3 })
        ));
        // A sequence length far beyond the payload does not allocate or panic.
        let mut huge = vec![0, 1, 0, 0];
        huge.extend(u32::MAX.to_le_bytes());
        assert!(decode("std_msgs/Float64MultiArray", &huge).is_err());
    }

    /// A ROS 1 `sensor_msgs/JointState`: packed little endian, a `seq` before the stamp,
    /// strings without a terminating NUL.
    fn ros1_joint_state(names: &[&str], position: &[f64]) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend(41_u32.to_le_bytes()); // seq
        out.extend(1_700_000_000_u32.to_le_bytes());
        out.extend(250_u32.to_le_bytes());
        out.extend(0_u32.to_le_bytes()); // frame_id ""
        out.extend((names.len() as u32).to_le_bytes());
        for name in names {
            out.extend((name.len() as u32).to_le_bytes());
            out.extend(name.as_bytes());
        }
        out.extend((position.len() as u32).to_le_bytes());
        for p in position {
            out.extend(p.to_le_bytes());
        }
        out.extend(0_u32.to_le_bytes()); // velocity []
        out.extend(0_u32.to_le_bytes()); // effort []
        out
    }

    #[test]
    fn ros1_payloads_decode_to_the_same_messages_under_both_spellings() {
        // "j1" leaves the doubles unaligned: CDR would pad, ROS 1 does not.
        let payload = ros1_joint_state(&["j1", "joint_two"], &[0.5, -1.25]);
        let want = RosMessage::JointState {
            stamp_nanos: 1_700_000_000_000_000_250,
            names: vec!["j1".into(), "joint_two".into()],
            position: vec![0.5, -1.25],
            velocity: Vec::new(),
            effort: Vec::new(),
        };
        for name in ["sensor_msgs/JointState", "sensor_msgs/msg/JointState"] {
            assert_eq!(decode_ros1(name, &payload).unwrap(), Some(want.clone()));
            assert_eq!(decode_as(ROS1, name, &payload).unwrap(), Some(want.clone()));
        }
        assert_eq!(
            want.values(None, "joint_states"),
            Some((vec![0.5, -1.25], vec!["j1".into(), "joint_two".into()]))
        );
        let mut text = 5_u32.to_le_bytes().to_vec();
        text.extend(b"close");
        assert_eq!(
            decode_ros1("std_msgs/String", &text).unwrap(),
            Some(RosMessage::Text("close".into()))
        );
        let err = decode_ros1("sensor_msgs/JointState", &payload[..payload.len() - 10]);
        assert!(
            matches!(err, Err(CdrError::Truncated { wire: "ROS 1", .. })),
            "{err:?}"
        );
        assert!(is_decodable("ros1") && is_decodable("cdr") && !is_decodable("json"));
    }

    #[test]
    fn ros1_arrays_and_twists_are_packed() {
        // std_msgs/Float32MultiArray: one dimension labelled "gripper", then 2 floats.
        let mut array = 1_u32.to_le_bytes().to_vec();
        array.extend(7_u32.to_le_bytes());
        array.extend(b"gripper");
        array.extend(2_u32.to_le_bytes()); // size
        array.extend(1_u32.to_le_bytes()); // stride
        array.extend(0_u32.to_le_bytes()); // data_offset
        array.extend(2_u32.to_le_bytes());
        array.extend(0.5_f32.to_le_bytes());
        array.extend(1.5_f32.to_le_bytes());
        let message = decode_ros1("std_msgs/Float32MultiArray", &array)
            .unwrap()
            .unwrap();
        assert_eq!(
            message.values(None, "action"),
            Some((vec![0.5, 1.5], vec!["gripper_0".into(), "gripper_1".into()]))
        );
        // geometry_msgs/Twist: six doubles, no header.
        let twist: Vec<u8> = (1..=6).flat_map(|i| f64::from(i).to_le_bytes()).collect();
        assert_eq!(
            decode_ros1("geometry_msgs/Twist", &twist).unwrap(),
            Some(RosMessage::Velocity {
                linear: [1.0, 2.0, 3.0],
                angular: [4.0, 5.0, 6.0]
            })
        );
    }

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
