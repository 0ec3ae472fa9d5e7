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

    pub fn alive(&self, robot: RobotId) -> String {
        format!("{}/alive/{robot}", self.prefix)
    }

    pub fn alives(&self) -> String {
        format!("{}/alive/*", self.prefix)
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
    fn keys_and_their_robot() {
        let k = FleetKeys::new("lab");
        assert_eq!(k.sample(3), "auditrl/lab/sample/3");
        assert_eq!(k.alives(), "auditrl/lab/alive/*");
        assert_eq!(k.robot_of("auditrl/lab/pose/12"), Some(12));
        assert_eq!(k.robot_of("auditrl/lab/pose/x"), None);
        assert_eq!(k.robot_of("auditrl/lab2/pose/1"), None);
        assert_eq!(k.robot_of("auditrl/lab/pose/1/extra"), None);
    }
}
