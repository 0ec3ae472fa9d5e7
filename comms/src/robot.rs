//! The robot protocol: what `auditrl deploy` and a robot (real, bridged, or
//! `auditrl sim-robot`) say to each other over Zenoh. All keys of one robot
//! are under `auditrl/robot/<name>/`; payloads are JSON objects, so that a
//! bridge to any robot stack is a few lines in any language.
//!
//! | key                               | from   | payload                                          |
//! |-----------------------------------|--------|--------------------------------------------------|
//! | `auditrl/robot/<name>/pose`       | robot  | `{"x":1.5,"y":0.5,"yaw":0.0,"time":12.3}`        |
//! | `auditrl/robot/<name>/goal`       | deploy | `{"id":4,"x":2.0,"y":0.5,"yaw":0.0}`             |
//! | `auditrl/robot/<name>/goal_status`| robot  | `{"id":4,"status":"succeeded"}` (or `"active"`, `"failed"` with `"reason"`) |
//! | `auditrl/robot/<name>/sample`     | deploy | `{"id":4}`: sample where you stand               |
//! | `auditrl/robot/<name>/score`      | robot  | `{"id":4,"score":0.42,"time":20.1}`              |
//!
//! Poses are in the map frame (metres, radians; x, y as in the map's
//! `map.yaml` origin), `time` is the robot's clock in seconds. A robot
//! publishes its pose while it drives and at least once a second while it
//! stands (deploy treats a robot it has not heard from for its timeout as
//! gone). A goal's `id` comes back in its status and in the score of the
//! sample taken after it.
//!
//! In ROS 2 mode (`deploy --ros2`) the goal and the pose travel instead as
//! the ROS 2 messages a Nav2 robot behind zenoh-bridge-ros2dds uses (see
//! [`crate::ros2`]): `geometry_msgs/msg/PoseStamped` on `goal_pose`, and
//! `geometry_msgs/msg/PoseWithCovarianceStamped` from `amcl_pose`; a goal is
//! reached when the pose is within the tolerance. The audit sensor, which
//! ROS has no standard message for, keeps the `sample` and `score` keys.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The key expressions of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotKeys {
    prefix: String,
}

impl RobotKeys {
    pub fn new(name: &str) -> Self {
        Self {
            prefix: format!("auditrl/robot/{name}"),
        }
    }
    /// Everything of this robot (what a closed fleet's access list opens).
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }
    pub fn pose(&self) -> String {
        format!("{}/pose", self.prefix)
    }
    pub fn goal(&self) -> String {
        format!("{}/goal", self.prefix)
    }
    pub fn goal_status(&self) -> String {
        format!("{}/goal_status", self.prefix)
    }
    pub fn sample(&self) -> String {
        format!("{}/sample", self.prefix)
    }
    pub fn score(&self) -> String {
        format!("{}/score", self.prefix)
    }
}

/// The ROS 2 topics of `--ros2` mode, as bridged key expressions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros2Keys {
    /// Nav2's goal topic (`geometry_msgs/msg/PoseStamped`).
    pub goal_pose: String,
    /// AMCL's pose (`geometry_msgs/msg/PoseWithCovarianceStamped`).
    pub amcl_pose: String,
}

impl Ros2Keys {
    pub fn new(namespace: Option<&str>) -> Self {
        Self {
            goal_pose: crate::ros2::topic_key(namespace, "goal_pose"),
            amcl_pose: crate::ros2::topic_key(namespace, "amcl_pose"),
        }
    }
}

/// The robot's pose in the map frame and its clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseMsg {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub time: f64,
}

/// A waypoint goal in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GoalMsg {
    pub id: u64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalState {
    /// Accepted, driving.
    Active,
    Succeeded,
    /// Given up (unreachable, blocked, off the map...): see `reason`.
    Failed,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalStatusMsg {
    pub id: u64,
    pub status: GoalState,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// Sample the floor where you stand (after goal `id`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SampleCmd {
    pub id: u64,
}

/// The audit score of the sample after goal `id`, in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoreMsg {
    pub id: u64,
    pub score: f64,
    pub time: f64,
}

/// A robot-protocol payload that was refused; the message says which key
/// and what was wrong, for the log.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RobotMsgError {
    #[error("{key}: payload is not a valid {what}: {message}")]
    Malformed {
        key: String,
        what: &'static str,
        message: String,
    },
    #[error("{key}: audit score {score} is outside [0, 1]")]
    BadScore { key: String, score: f64 },
    #[error("{key}: pose ({x}, {y}, yaw {yaw}) or time {time} is not finite")]
    BadPose {
        key: String,
        x: f64,
        y: f64,
        yaw: f64,
        time: f64,
    },
}

/// Longest payload read (a pose is some 60 bytes); larger ones are refused
/// before parsing.
pub const MAX_ROBOT_PAYLOAD: usize = 4096;

fn parse<T: serde::de::DeserializeOwned>(
    key: &str,
    bytes: &[u8],
    what: &'static str,
) -> Result<T, RobotMsgError> {
    let malformed = |message: String| RobotMsgError::Malformed {
        key: key.into(),
        what,
        message,
    };
    if bytes.len() > MAX_ROBOT_PAYLOAD {
        return Err(malformed(format!(
            "{} bytes, at most {MAX_ROBOT_PAYLOAD}",
            bytes.len()
        )));
    }
    serde_json::from_slice(bytes).map_err(|e| malformed(e.to_string()))
}

fn check_pose(key: &str, p: PoseMsg) -> Result<PoseMsg, RobotMsgError> {
    if [p.x, p.y, p.yaw, p.time].iter().all(|v| v.is_finite()) {
        Ok(p)
    } else {
        Err(RobotMsgError::BadPose {
            key: key.into(),
            x: p.x,
            y: p.y,
            yaw: p.yaw,
            time: p.time,
        })
    }
}

impl PoseMsg {
    /// Reads a JSON pose; non-finite numbers are refused (whether the pose
    /// is on the map is the caller's check: it has the map).
    pub fn decode(key: &str, bytes: &[u8]) -> Result<Self, RobotMsgError> {
        check_pose(key, parse(key, bytes, "pose")?)
    }

    /// Reads AMCL's `PoseWithCovarianceStamped` (ROS 2 mode).
    pub fn decode_ros2(key: &str, bytes: &[u8]) -> Result<Self, RobotMsgError> {
        let m: crate::ros2::PoseWithCovarianceStamped =
            crate::ros2::decode(bytes, "geometry_msgs/msg/PoseWithCovarianceStamped").map_err(
                |e| RobotMsgError::Malformed {
                    key: key.into(),
                    what: "PoseWithCovarianceStamped",
                    message: e.to_string(),
                },
            )?;
        let (x, y, yaw) = m.pose.pose.to_planar();
        let t = m.header.stamp;
        check_pose(
            key,
            PoseMsg {
                x,
                y,
                yaw,
                time: t.sec as f64 + t.nanosec as f64 * 1e-9,
            },
        )
    }
}

impl GoalMsg {
    pub fn decode(key: &str, bytes: &[u8]) -> Result<Self, RobotMsgError> {
        let g: Self = parse(key, bytes, "goal")?;
        check_pose(
            key,
            PoseMsg {
                x: g.x,
                y: g.y,
                yaw: g.yaw,
                time: 0.0,
            },
        )?;
        Ok(g)
    }

    /// Nav2's goal (`PoseStamped` in frame `map`) for this goal.
    pub fn to_ros2(&self, time: f64) -> crate::ros2::PoseStamped {
        crate::ros2::PoseStamped {
            header: crate::ros2::Header {
                stamp: crate::ros2::Time::from_secs(time),
                frame_id: "map".into(),
            },
            pose: crate::ros2::Pose::planar(self.x, self.y, self.yaw),
        }
    }

    /// Reads a `PoseStamped` goal (ROS 2 mode; it carries no id).
    pub fn decode_ros2(key: &str, bytes: &[u8], id: u64) -> Result<Self, RobotMsgError> {
        let m: crate::ros2::PoseStamped =
            crate::ros2::decode(bytes, "geometry_msgs/msg/PoseStamped").map_err(|e| {
                RobotMsgError::Malformed {
                    key: key.into(),
                    what: "PoseStamped",
                    message: e.to_string(),
                }
            })?;
        let (x, y, yaw) = m.pose.to_planar();
        check_pose(
            key,
            PoseMsg {
                x,
                y,
                yaw,
                time: 0.0,
            },
        )?;
        Ok(Self { id, x, y, yaw })
    }
}

impl GoalStatusMsg {
    pub fn decode(key: &str, bytes: &[u8]) -> Result<Self, RobotMsgError> {
        parse(key, bytes, "goal status")
    }
}

impl SampleCmd {
    pub fn decode(key: &str, bytes: &[u8]) -> Result<Self, RobotMsgError> {
        parse(key, bytes, "sample command")
    }
}

impl ScoreMsg {
    /// Reads a score; one outside [0, 1] (or not a number) is refused.
    pub fn decode(key: &str, bytes: &[u8]) -> Result<Self, RobotMsgError> {
        let s: Self = parse(key, bytes, "score")?;
        if !(0.0..=1.0).contains(&s.score) {
            return Err(RobotMsgError::BadScore {
                key: key.into(),
                score: s.score,
            });
        }
        Ok(s)
    }
}

/// Serialises a payload of this protocol.
pub fn to_json<T: Serialize>(msg: &T) -> Vec<u8> {
    // These are plain structs of numbers and strings: serialising cannot fail.
    serde_json::to_vec(msg).unwrap_or_default()
}

/// The difference of two headings, wrapped into [-pi, pi].
pub fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_of_a_robot() {
        let k = RobotKeys::new("beluga");
        assert_eq!(k.pose(), "auditrl/robot/beluga/pose");
        assert_eq!(k.goal_status(), "auditrl/robot/beluga/goal_status");
        assert_eq!(k.all(), "auditrl/robot/beluga/**");
        let r = Ros2Keys::new(Some("beluga"));
        assert_eq!(r.goal_pose, "beluga/goal_pose");
        assert_eq!(Ros2Keys::new(None).amcl_pose, "amcl_pose");
    }

    #[test]
    fn payloads_are_the_documented_json() {
        let g = GoalMsg {
            id: 4,
            x: 2.0,
            y: 0.5,
            yaw: 0.0,
        };
        assert_eq!(
            String::from_utf8(to_json(&g)).unwrap(),
            r#"{"id":4,"x":2.0,"y":0.5,"yaw":0.0}"#
        );
        let st = GoalStatusMsg::decode("k", br#"{"id":4,"status":"failed","reason":"no path"}"#)
            .unwrap();
        assert_eq!(st.status, GoalState::Failed);
        assert_eq!(st.reason.as_deref(), Some("no path"));
        assert_eq!(
            String::from_utf8(to_json(&GoalStatusMsg {
                id: 4,
                status: GoalState::Succeeded,
                reason: None
            }))
            .unwrap(),
            r#"{"id":4,"status":"succeeded"}"#
        );
        let p = PoseMsg::decode("k", br#"{"x":1.5,"y":0.5,"yaw":0.0,"time":12.3}"#).unwrap();
        assert_eq!((p.x, p.time), (1.5, 12.3));
    }

    #[test]
    fn bad_payloads_are_refused_with_the_key() {
        let e = ScoreMsg::decode("auditrl/robot/b/score", br#"{"id":1,"score":1.5,"time":0}"#)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "auditrl/robot/b/score: audit score 1.5 is outside [0, 1]"
        );
        assert!(ScoreMsg::decode("k", br#"{"id":1,"score":-0.1,"time":0}"#).is_err());
        let e = PoseMsg::decode("auditrl/robot/b/pose", b"{\"x\":1").unwrap_err();
        assert!(e
            .to_string()
            .starts_with("auditrl/robot/b/pose: payload is not a valid pose"));
        assert!(matches!(
            GoalStatusMsg::decode("k", br#"{"id":1,"status":"lost"}"#),
            Err(RobotMsgError::Malformed { .. })
        ));
        let big = vec![b' '; MAX_ROBOT_PAYLOAD + 1];
        assert!(PoseMsg::decode("k", &big).is_err());
    }

    #[test]
    fn ros2_goal_and_pose_round_trip() {
        let g = GoalMsg {
            id: 7,
            x: -1.25,
            y: 3.0,
            yaw: 0.5,
        };
        let bytes = crate::ros2::encode(&g.to_ros2(10.5));
        let back = GoalMsg::decode_ros2("goal_pose", &bytes, 7).unwrap();
        assert!((back.x - g.x).abs() < 1e-12 && (back.yaw - g.yaw).abs() < 1e-12);
        let amcl = crate::ros2::PoseWithCovarianceStamped {
            header: crate::ros2::Header {
                stamp: crate::ros2::Time::from_secs(3.25),
                frame_id: "map".into(),
            },
            pose: crate::ros2::PoseWithCovariance {
                pose: crate::ros2::Pose::planar(1.0, 2.0, -0.3),
                covariance: crate::ros2::Covariance([0.0; 36]),
            },
        };
        let p = PoseMsg::decode_ros2("amcl_pose", &crate::ros2::encode(&amcl)).unwrap();
        assert!((p.y - 2.0).abs() < 1e-12 && (p.yaw + 0.3).abs() < 1e-12);
        assert_eq!(p.time, 3.25);
        assert!(PoseMsg::decode_ros2("amcl_pose", &[0, 1, 0, 0, 1]).is_err());
    }

    #[test]
    fn angle_diff_wraps() {
        let pi = std::f64::consts::PI;
        assert!((angle_diff(pi - 0.1, -pi + 0.1) + 0.2).abs() < 1e-12);
        assert!((angle_diff(0.3, 0.1) - 0.2).abs() < 1e-12);
    }
}
