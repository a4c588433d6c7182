//! ROS 2 CDR decoding (XCDR1, little and big endian) of the message types a robot log
//! carries for ingest. Schema names are accepted as `pkg/msg/Type` and `pkg/Type`.

/// What can go wrong decoding a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The payload ends inside a field.
    #[error("CDR payload ends at byte {offset} inside {field}; the message is truncated")]
    Truncated {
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
}

impl<'a> Reader<'a> {
    fn new(payload: &'a [u8]) -> Result<Self> {
        if payload.len() < 4 {
            return Err(CdrError::Truncated {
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
        })
    }

    fn bytes(&mut self, n: usize, field: &'static str) -> Result<&'a [u8]> {
        let end = self
            .position
            .checked_add(n)
            .filter(|e| *e <= self.body.len())
            .ok_or(CdrError::Truncated {
                offset: self.body.len() + 4,
                field,
            })?;
        let slice = &self.body[self.position..end];
        self.position = end;
        Ok(slice)
    }

    fn fixed<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N]> {
        // Primitives align to their size, counted from the end of the header.
        self.position = self.position.next_multiple_of(N);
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
            return Err(CdrError::Truncated {
                offset: self.body.len() + 4,
                field,
            });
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
        let seconds = self.i32("header.stamp.sec")?;
        let nanos = self.u32("header.stamp.nanosec")?;
        self.string("header.frame_id")?;
        Ok(i64::from(seconds) * 1_000_000_000 + i64::from(nanos))
    }

    fn vector3(&mut self, field: &'static str) -> Result<[f64; 3]> {
        Ok([self.f64(field)?, self.f64(field)?, self.f64(field)?])
    }
}

/// Decodes a CDR payload of `schema_name`; `Ok(None)` for types ingest does not use.
pub fn decode(schema_name: &str, payload: &[u8]) -> Result<Option<RosMessage>> {
    let kind = canonical_type(schema_name);
    let known = matches!(
        kind.as_str(),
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
    );
    if !known {
        return Ok(None);
    }
    let mut r = Reader::new(payload)?;
    let message = match kind.as_str() {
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
                return Err(CdrError::Truncated {
                    offset: payload.len(),
                    field: "name",
                });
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
