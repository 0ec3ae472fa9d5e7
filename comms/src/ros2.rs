//! ROS 2 messages as `zenoh-bridge-ros2dds` carries them, for `--ros2`
//! deployment: the key expression is the topic name without its leading
//! `/`, under an optional namespace; the payload is the message in CDR
//! (OMG XCDR1, little-endian), after the 4-byte encapsulation header
//! `00 01 00 00` (CDR_LE; `00 00 00 00` is CDR_BE, also read).
//!
//! CDR aligns each primitive to its own size, counted from the end of the
//! encapsulation header; a string is a u32 length (its bytes plus the
//! terminating NUL), the bytes and the NUL. Encoding is cdr-encoding's (the
//! RustDDS serializer).
//!
//! Messages (field order as in their `.msg` definitions):
//! - `builtin_interfaces/msg/Time`: int32 sec, uint32 nanosec
//! - `std_msgs/msg/Header`: Time stamp, string frame_id
//! - `geometry_msgs/msg/Point`: float64 x, y, z
//! - `geometry_msgs/msg/Quaternion`: float64 x, y, z, w
//! - `geometry_msgs/msg/Pose`: Point position, Quaternion orientation
//! - `geometry_msgs/msg/PoseStamped`: Header header, Pose pose (Nav2's
//!   `goal_pose`)
//! - `geometry_msgs/msg/PoseWithCovariance`: Pose pose, float64[36]
//!   covariance
//! - `geometry_msgs/msg/PoseWithCovarianceStamped`: Header header,
//!   PoseWithCovariance pose (AMCL's `amcl_pose`)

use byteorder::{BigEndian, LittleEndian};
use serde::de::{DeserializeOwned, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use thiserror::Error;

/// The encapsulation header of little-endian CDR.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// The encapsulation header of big-endian CDR.
pub const CDR_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// The largest CDR payload decoded: the messages read here (poses, goal
/// status, strings of frame ids) are a few hundred bytes; a larger payload
/// is refused before it is read.
pub const MAX_CDR_PAYLOAD: usize = 4096;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum Ros2Error {
    #[error("CDR payload of {0} bytes is shorter than its 4-byte header")]
    Short(usize),
    #[error("CDR payload of {0} bytes is larger than {MAX_CDR_PAYLOAD}")]
    TooLarge(usize),
    #[error("CDR encapsulation {0:02x?} is not CDR_LE or CDR_BE")]
    Encapsulation([u8; 4]),
    #[error("CDR payload does not decode as {what}: {message}")]
    Decode { what: &'static str, message: String },
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_secs(t: f64) -> Self {
        let sec = t.floor();
        Self {
            sec: sec as i32,
            nanosec: ((t - sec) * 1e9).round().min(999_999_999.0) as u32,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

impl Pose {
    /// A planar pose: (x, y) and a heading about z.
    pub fn planar(x: f64, y: f64, yaw: f64) -> Self {
        Self {
            position: Point { x, y, z: 0.0 },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: (yaw / 2.0).sin(),
                w: (yaw / 2.0).cos(),
            },
        }
    }

    /// (x, y, yaw) of the pose, yaw from its quaternion.
    pub fn to_planar(&self) -> (f64, f64, f64) {
        let q = self.orientation;
        let yaw = (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z));
        (self.position.x, self.position.y, yaw)
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `float64[36]`, a fixed array: no length on the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut out = [0.0; 36];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = seq
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(out))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovarianceStamped {
    pub header: Header,
    pub pose: PoseWithCovariance,
}

/// The message in little-endian CDR, encapsulation header first.
pub fn encode<T: Serialize>(msg: &T) -> Vec<u8> {
    let body =
        cdr_encoding::to_vec::<T, LittleEndian>(msg).expect("these messages always serialise");
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&body);
    out
}

/// Decodes a CDR payload (either byte order).
pub fn decode<T: DeserializeOwned>(bytes: &[u8], what: &'static str) -> Result<T, Ros2Error> {
    if bytes.len() < 4 {
        return Err(Ros2Error::Short(bytes.len()));
    }
    if bytes.len() > MAX_CDR_PAYLOAD {
        return Err(Ros2Error::TooLarge(bytes.len()));
    }
    let header = [bytes[0], bytes[1], bytes[2], bytes[3]];
    let body = &bytes[4..];
    let decoded = match header {
        CDR_LE => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        CDR_BE => cdr_encoding::from_bytes::<T, BigEndian>(body),
        h => return Err(Ros2Error::Encapsulation(h)),
    };
    decoded.map(|(m, _)| m).map_err(|e| Ros2Error::Decode {
        what,
        message: e.to_string(),
    })
}

/// The key expression zenoh-bridge-ros2dds uses for `topic` (leading `/`
/// dropped) under an optional namespace.
pub fn topic_key(namespace: Option<&str>, topic: &str) -> String {
    let topic = topic.trim_start_matches('/');
    match namespace
        .map(|n| n.trim_matches('/'))
        .filter(|n| !n.is_empty())
    {
        Some(ns) => format!("{ns}/{topic}"),
        None => topic.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f64le(v: f64) -> [u8; 8] {
        v.to_le_bytes()
    }

    /// Golden bytes worked out by hand from the .msg definitions.
    #[test]
    fn pose_stamped_golden_bytes() {
        let msg = PoseStamped {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "map".into(),
            },
            pose: Pose::planar(1.0, 2.0, 0.0),
        };
        let mut want = vec![0x00, 0x01, 0x00, 0x00]; // CDR_LE
        want.extend([1, 0, 0, 0]); // sec
        want.extend([2, 0, 0, 0]); // nanosec
        want.extend([4, 0, 0, 0]); // frame_id length, NUL included
        want.extend(b"map\0"); // body bytes 12..16: the doubles are aligned
        for v in [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
            want.extend(f64le(v));
        }
        let got = encode(&msg);
        assert_eq!(got, want);
        assert_eq!(got.len(), 4 + 16 + 56);
        assert_eq!(decode::<PoseStamped>(&got, "PoseStamped").unwrap(), msg);
    }

    #[test]
    fn strings_pad_to_the_next_double() {
        let msg = PoseWithCovarianceStamped {
            header: Header {
                stamp: Time {
                    sec: -3,
                    nanosec: 500_000_000,
                },
                frame_id: "odom".into(),
            },
            pose: PoseWithCovariance {
                pose: Pose::planar(-0.5, 4.25, 0.0),
                covariance: Covariance(std::array::from_fn(|i| i as f64)),
            },
        };
        let mut want = vec![0x00, 0x01, 0x00, 0x00];
        want.extend((-3i32).to_le_bytes());
        want.extend(500_000_000u32.to_le_bytes());
        want.extend([5, 0, 0, 0]);
        want.extend(b"odom\0"); // body bytes 12..17
        want.extend([0; 7]); // padding to body offset 24 for the doubles
        for v in [-0.5, 4.25, 0.0, 0.0, 0.0, 0.0, 1.0] {
            want.extend(f64le(v));
        }
        for i in 0..36 {
            want.extend(f64le(i as f64));
        }
        let got = encode(&msg);
        assert_eq!(got, want);
        assert_eq!(
            decode::<PoseWithCovarianceStamped>(&got, "PoseWithCovarianceStamped").unwrap(),
            msg
        );
    }

    #[test]
    fn an_oversized_payload_is_refused_before_it_is_read() {
        let mut big = CDR_LE.to_vec();
        big.resize(MAX_CDR_PAYLOAD + 1, 0);
        let e = decode::<Time>(&big, "Time").unwrap_err();
        assert_eq!(e, Ros2Error::TooLarge(MAX_CDR_PAYLOAD + 1));
    }

    #[test]
    fn big_endian_is_read_and_garbage_is_an_error() {
        let msg = Time { sec: 7, nanosec: 9 };
        let mut be = CDR_BE.to_vec();
        be.extend(7i32.to_be_bytes());
        be.extend(9u32.to_be_bytes());
        assert_eq!(decode::<Time>(&be, "Time").unwrap(), msg);
        assert_eq!(decode::<Time>(&[0, 1], "Time"), Err(Ros2Error::Short(2)));
        assert!(matches!(
            decode::<Time>(&[9, 9, 9, 9, 0, 0, 0, 0, 0, 0, 0, 0], "Time"),
            Err(Ros2Error::Encapsulation(_))
        ));
        assert!(matches!(
            decode::<PoseStamped>(&encode(&msg), "PoseStamped"),
            Err(Ros2Error::Decode { .. })
        ));
    }

    #[test]
    fn planar_poses_and_keys() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 3.0] {
            let (x, y, back) = Pose::planar(1.5, -2.0, yaw).to_planar();
            assert_eq!((x, y), (1.5, -2.0));
            assert!((back - yaw).abs() < 1e-12, "{yaw} -> {back}");
        }
        assert_eq!(topic_key(None, "/goal_pose"), "goal_pose");
        assert_eq!(
            topic_key(Some("/beluga/"), "/amcl_pose"),
            "beluga/amcl_pose"
        );
        assert_eq!(
            Time::from_secs(12.25),
            Time {
                sec: 12,
                nanosec: 250_000_000
            }
        );
    }
}
