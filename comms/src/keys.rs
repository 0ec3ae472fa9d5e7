//! The fleet's key expressions, all in one place (README, "The fleet
//! protocol"). One fleet is one prefix, `auditrl/<fleet>/`:
//!
//! | key expression                   | kind             | payload                     |
//! |----------------------------------|------------------|-----------------------------|
//! | `auditrl/<fleet>/sample/<robot>` | put              | `Envelope` with a `Sample`  |
//! | `auditrl/<fleet>/pose/<robot>`   | put              | `Envelope` with a `Pose`    |
//! | `auditrl/<fleet>/set/<robot>`    | queryable        | `Envelope`s with `SetChunk` |
//! | `auditrl/<fleet>/alive/<robot>`  | liveliness token | none                        |

use crate::message::RobotId;

/// The longest fleet name.
pub const MAX_FLEET_NAME: usize = 64;

/// Refuses a fleet name that is not one key chunk of safe characters:
/// 1 to [`MAX_FLEET_NAME`] ASCII letters, digits, `-` or `_`. Anything else
/// could change what the fleet's keys mean (`*` and `**` are wildcards,
/// `/` adds chunks, `$` starts Zenoh's special chunks), in key expressions
/// and in the access-control lists built from them.
pub fn check_fleet_name(fleet: &str) -> Result<(), String> {
    if is_safe_chunk(fleet, MAX_FLEET_NAME) {
        Ok(())
    } else {
        Err(format!(
            "fleet name {fleet:?}: 1 to {MAX_FLEET_NAME} letters, digits, '-' or '_' (it becomes one chunk of every key)"
        ))
    }
}

/// Whether `name` is 1 to `max` ASCII letters, digits, `-` or `_`: one key
/// chunk that no wildcard, separator or special chunk can hide in.
pub fn is_safe_chunk(name: &str, max: usize) -> bool {
    !name.is_empty()
        && name.len() <= max
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// The keys of one fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetKeys {
    prefix: String,
}

impl FleetKeys {
    pub fn new(fleet: &str) -> Self {
        Self {
            prefix: format!("auditrl/{fleet}"),
        }
    }

    /// `auditrl/<fleet>/**`: everything of the fleet (what an access-control
    /// list opens to members).
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }

    pub fn sample(&self, robot: RobotId) -> String {
        format!("{}/sample/{robot}", self.prefix)
    }

    pub fn samples(&self) -> String {
        format!("{}/sample/*", self.prefix)
    }

    pub fn pose(&self, robot: RobotId) -> String {
        format!("{}/pose/{robot}", self.prefix)
    }

    pub fn poses(&self) -> String {
        format!("{}/pose/*", self.prefix)
    }

    pub fn set(&self, robot: RobotId) -> String {
        format!("{}/set/{robot}", self.prefix)
    }

    pub fn sets(&self) -> String {
        format!("{}/set/*", self.prefix)
    }

    /// The liveliness token of one incarnation (epoch) of a robot: two
    /// live sessions under one robot id show as two tokens, never as one.
    pub fn alive(&self, robot: RobotId, epoch: u64) -> String {
        format!("{}/alive/{robot}/{epoch}", self.prefix)
    }

    /// Every token of one robot, whatever the incarnation.
    pub fn alive_any(&self, robot: RobotId) -> String {
        format!("{}/alive/{robot}/*", self.prefix)
    }

    pub fn alives(&self) -> String {
        format!("{}/alive/*/*", self.prefix)
    }

    /// The robot and epoch of a liveliness token's key of this fleet.
    pub fn token_of(&self, key: &str) -> Option<(RobotId, u64)> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/alive/")?;
        let (robot, epoch) = rest.split_once('/')?;
        Some((robot.parse().ok()?, epoch.parse().ok()?))
    }

    /// The kind chunk of a robot's key (`sample`, `pose` or `set`: the
    /// chunk before the robot id), whatever the fleet.
    pub fn kind_of(key: &str) -> Option<&str> {
        key.rsplit('/').nth(1)
    }

    /// The robot id that ends a key of this fleet, if the key is one.
    pub fn robot_of(&self, key: &str) -> Option<RobotId> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix('/')?;
        let (_kind, robot) = rest.split_once('/')?;
        robot.parse().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fleet_names_are_one_safe_key_chunk() {
        for good in ["lab", "floor-2", "A_b-9", &"x".repeat(MAX_FLEET_NAME)] {
            assert!(check_fleet_name(good).is_ok(), "{good}");
        }
        for bad in [
            "",
            "*",
            "**",
            "a/b",
            "$x",
            "a b",
            "é",
            &"x".repeat(MAX_FLEET_NAME + 1),
        ] {
            assert!(check_fleet_name(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn keys_and_their_robot() {
        let k = FleetKeys::new("lab");
        assert_eq!(k.sample(3), "auditrl/lab/sample/3");
        assert_eq!(k.alives(), "auditrl/lab/alive/*/*");
        assert_eq!(k.alive(3, 17), "auditrl/lab/alive/3/17");
        assert_eq!(k.token_of("auditrl/lab/alive/3/17"), Some((3, 17)));
        assert_eq!(k.token_of("auditrl/lab/alive/3"), None);
        assert_eq!(k.token_of("auditrl/lab/pose/3/17"), None);
        assert_eq!(k.robot_of("auditrl/lab/pose/12"), Some(12));
        assert_eq!(k.robot_of("auditrl/lab/pose/x"), None);
        assert_eq!(k.robot_of("auditrl/lab2/pose/1"), None);
        assert_eq!(k.robot_of("auditrl/lab/pose/1/extra"), None);
    }
}
