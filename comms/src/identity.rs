//! A closed fleet's identities: the fleet dictionary binds each username
//! to one robot of one fleet by its name, `<fleet>/<robot>` (e.g. `lab/3`
//! is robot 3 of fleet `lab`; any other name, such as a router's or an
//! observer's, is bound to no robot). A member refuses to start with
//! credentials bound to another robot or fleet, and a router builds its
//! access-control list from the dictionary: each robot's user may put, reply
//! and declare a queryable and a liveliness token only on its own robot's
//! keys; every user may subscribe, query and watch liveliness in the fleet.
//!
//! Zenoh checks user/password one way (the side that accepts a link learns
//! who opened it), so the list can tell robots apart only on links it
//! accepted: a router, which accepts every client's link, enforces it; a
//! peer mesh with user/password keeps the fleet-wide list. A fleet closed
//! by TLS names the same way by certificate common names, known on both
//! ends of a link, so every member enforces the list (`fleet_tls`; README,
//! "A closed fleet").

use std::path::Path;

use serde_json::{json, Value};

use crate::keys::FleetKeys;
use crate::link::LinkError;
use crate::message::RobotId;

/// The username bound to robot `robot` of `fleet`.
pub fn robot_user(fleet: &str, robot: RobotId) -> String {
    format!("{fleet}/{robot}")
}

/// The fleet and robot a username is bound to, if any.
pub fn bound_robot(user: &str) -> Option<(&str, RobotId)> {
    let (fleet, robot) = user.rsplit_once('/')?;
    let robot: RobotId = robot.parse().ok()?;
    (robot_user(fleet, robot) == user).then_some((fleet, robot))
}

/// The member part of a common name `<fleet>/<member>`, if it is one of
/// `fleet`'s and a valid member name.
pub fn member_of<'a>(cn: &'a str, fleet: &str) -> Option<&'a str> {
    let member = cn.strip_prefix(fleet)?.strip_prefix('/')?;
    check_member_name(member).then_some(member)
}

/// A member name: a robot id in its one spelling (`3`, not `03`: a
/// misspelt id would otherwise name a router) or a router's name that is
/// not all digits, one key chunk of letters, digits, `-` or `_` (it is a
/// directory and part of a common name).
pub fn check_member_name(name: &str) -> bool {
    let chunk = crate::keys::is_safe_chunk(name, 64);
    let digits = name.bytes().all(|b| b.is_ascii_digit());
    chunk && (!digits || name.parse::<RobotId>().is_ok_and(|r| r.to_string() == name))
}

/// The usernames of a `user:password` dictionary file, refusing a
/// malformed line by number.
pub fn dictionary_users(path: &Path) -> Result<Vec<String>, LinkError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| LinkError::Config(format!("{}: {e}", path.display())))?;
    let mut users = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match line.split_once(':') {
            Some((user, pw)) if !user.trim().is_empty() && !pw.trim().is_empty() => {
                users.push(user.trim().to_string())
            }
            _ => {
                return Err(LinkError::Config(format!(
                    "{}:{}: expected user:password",
                    path.display(),
                    i + 1
                )))
            }
        }
    }
    if users.is_empty() {
        return Err(LinkError::Config(format!(
            "{}: no user:password line",
            path.display()
        )));
    }
    Ok(users)
}

/// Refuses credentials bound to another robot or fleet than the member's.
pub fn check_own_user(user: &str, fleet: &str, robot: RobotId) -> Result<(), LinkError> {
    match bound_robot(user) {
        Some((f, r)) if (f, r) != (fleet, robot) => Err(LinkError::Config(format!(
            "the credentials of user {user} are robot {r} of fleet {f}'s: they cannot open robot {robot} of fleet {fleet}"
        ))),
        _ => Ok(()),
    }
}

/// How the links of a closed fleet say who is on them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkIdentity {
    /// Zenoh's user/password: known only on links a member accepted (a
    /// router's), so only a router can hold the per-robot list.
    Username,
    /// The common name of a TLS certificate: known on both ends of every
    /// link, so every member holds the list.
    CertCommonName,
}

/// The per-robot access-control list of `keys`'s fleet (named `fleet`):
/// each of `names` bound to one of its robots may write only that robot's
/// keys; with TLS, every other name of the fleet is a router, which may
/// relay every write of the fleet (its clients hear everything on the one
/// link to it); everyone may read.
pub fn per_robot_acl(fleet: &str, keys: &FleetKeys, names: &[String], by: LinkIdentity) -> Value {
    let writes = [
        "put",
        "delete",
        "reply",
        "declare_queryable",
        "liveliness_token",
    ];
    let read = json!({
        "id": "read",
        "messages": ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"],
        "flows": ["egress", "ingress"],
        "permission": "allow",
        "key_exprs": [keys.all()],
    });
    // What this member sends on: everything of the fleet, to every link.
    let send = json!({
        "id": "send",
        "messages": writes,
        "flows": ["egress"],
        "permission": "allow",
        "key_exprs": [keys.all()],
    });
    let mut rules = vec![read, send];
    let mut subjects = vec![json!({ "id": "every-link" })];
    let mut policies = vec![json!({ "rules": ["read", "send"], "subjects": ["every-link"] })];
    let subject_field = match by {
        LinkIdentity::Username => "usernames",
        LinkIdentity::CertCommonName => "cert_common_names",
    };
    for (i, name) in names.iter().enumerate() {
        let key_exprs = match bound_robot(name) {
            Some((f, r)) if f == fleet => {
                vec![keys.sample(r), keys.pose(r), keys.set(r), keys.alive_any(r)]
            }
            None if by == LinkIdentity::CertCommonName && member_of(name, fleet).is_some() => {
                vec![keys.all()]
            }
            _ => continue,
        };
        rules.push(json!({
            "id": format!("write-{i}"),
            "messages": writes,
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": key_exprs,
        }));
        subjects.push(json!({ "id": format!("member-{i}"), subject_field: [name] }));
        policies
            .push(json!({ "rules": [format!("write-{i}")], "subjects": [format!("member-{i}")] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn usernames_bind_to_one_robot_of_one_fleet() {
        assert_eq!(bound_robot("lab/3"), Some(("lab", 3)));
        assert_eq!(bound_robot("lab/03"), None); // one spelling per robot
        assert_eq!(bound_robot("lab/x"), None);
        assert_eq!(bound_robot("router"), None);
        assert!(check_own_user("lab/3", "lab", 3).is_ok());
        assert!(check_own_user("router", "lab", 3).is_ok());
        let e = check_own_user("lab/3", "lab", 4).unwrap_err().to_string();
        assert!(e.contains("robot 3 of fleet lab"), "{e}");
        assert!(check_own_user("other/3", "lab", 3).is_err());
        let names = ["lab/1".into(), "other/2".into(), "lab/router".into()];
        let acl = per_robot_acl(
            "lab",
            &FleetKeys::new("lab"),
            &names,
            LinkIdentity::Username,
        );
        let subjects: Vec<&str> = acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["id"].as_str().unwrap())
            .collect();
        assert_eq!(subjects, ["every-link", "member-0"]);
        assert_eq!(acl["subjects"][1]["usernames"], json!(["lab/1"]));
        assert_eq!(
            acl["rules"][2]["key_exprs"],
            json!([
                "auditrl/lab/sample/1",
                "auditrl/lab/pose/1",
                "auditrl/lab/set/1",
                "auditrl/lab/alive/1/*"
            ])
        );
        // With TLS the router's name relays the whole fleet.
        let acl = per_robot_acl(
            "lab",
            &FleetKeys::new("lab"),
            &names,
            LinkIdentity::CertCommonName,
        );
        assert_eq!(
            acl["subjects"][2]["cert_common_names"],
            json!(["lab/router"])
        );
        assert_eq!(acl["rules"][3]["key_exprs"], json!(["auditrl/lab/**"]));
        assert_eq!(acl["subjects"].as_array().unwrap().len(), 3);
    }
}
