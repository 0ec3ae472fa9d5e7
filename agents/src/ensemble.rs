//! Ensembles: independently trained policies of one configuration acting
//! as one policy (not in the paper). The ensemble acts on the product of
//! its members' action distributions: the sum of their masked
//! log-probabilities, normalised again, so an action any member rules out
//! is ruled out; its value is the members' mean.
//!
//! An ensemble is a checkpoint directory ([`crate::checkpoint`]): member
//! 0's `config.json` with every member named in `ensemble` (where it was
//! read from, its training seed and its checkpoint's digest when the
//! ensemble was made), and each member's weights. It holds no optimizer
//! or env state: it acts (evaluation, missions, the study, deployment) and
//! is not trained further. Members must be seeds of one configuration:
//! their training configs may differ only in the seed, so that the env
//! checks of one hold for all.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::checkpoint::{
    self, io, load_weights, member_file, model_file, put_in_place, CheckpointConfig,
};
use crate::error::{AgentError, Result};
use crate::network::ActorCritic;

/// Members an ensemble may have at most.
pub const MAX_MEMBERS: usize = 16;

/// One member of an ensemble, as `config.json` names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Member {
    /// The checkpoint or run directory it was read from, as given.
    pub source: String,
    /// Its training seed.
    pub seed: u64,
    /// Its checkpoint's digest ([`checkpoint::digest`]) when copied.
    pub digest: String,
}

/// Writes the ensemble of `members` (checkpoint or run directories) to the
/// checkpoint directory `out` and returns it; refuses fewer than two
/// members, more than [`MAX_MEMBERS`], an ensemble or a run with a policy
/// per robot as a member, and members of different configurations.
pub fn write(members: &[PathBuf], out: &Path) -> Result<PathBuf> {
    if !(2..=MAX_MEMBERS).contains(&members.len()) {
        return Err(AgentError::config(
            "members",
            format!(
                "{} given; an ensemble has 2 to {MAX_MEMBERS}",
                members.len()
            ),
        ));
    }
    if out.exists() {
        return Err(AgentError::config(
            "out",
            format!(
                "{} exists; an ensemble is written to a new directory",
                out.display()
            ),
        ));
    }
    let mut dirs = Vec::new();
    let mut configs: Vec<CheckpointConfig> = Vec::new();
    for m in members {
        let dir = checkpoint::resolve(m)?;
        let c = checkpoint::read_config(&dir)?;
        if !c.ensemble.is_empty() {
            return Err(AgentError::checkpoint(&dir, "is an ensemble itself"));
        }
        if c.train.policies() != 1 {
            return Err(AgentError::checkpoint(
                &dir,
                "holds a policy per robot (separate_policies); an ensemble's members have one",
            ));
        }
        if let Some(first) = configs.first() {
            check_same(first, &c, &dir)?;
        }
        // Every member's weights must load before anything is written.
        load_weights(&dir, &c, &model_file(0))?;
        dirs.push(dir);
        configs.push(c);
    }
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    let tmp = out.with_file_name(name);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let mut config = configs[0].clone();
    for (k, (dir, c)) in dirs.iter().zip(&configs).enumerate() {
        let to = tmp.join(member_file(k));
        std::fs::copy(dir.join(model_file(0)), &to).map_err(io(&to))?;
        config.ensemble.push(Member {
            source: members[k].display().to_string(),
            seed: c.train.seed,
            digest: checkpoint::digest(dir)?,
        });
    }
    let json = serde_json::to_vec_pretty(&config).expect("config serialises");
    let cfg = tmp.join("config.json");
    std::fs::write(&cfg, json).map_err(io(&cfg))?;
    put_in_place(&tmp, out)?;
    Ok(out.to_path_buf())
}

/// Members 1.. of the ensemble `config` describes, from `dir` (none for a
/// trained run's checkpoint).
pub fn load_others(dir: &Path, config: &CheckpointConfig) -> Result<Vec<ActorCritic>> {
    let n = config.ensemble.len();
    let file = dir.join("config.json");
    if n > MAX_MEMBERS || n == 1 {
        return Err(AgentError::checkpoint(
            &file,
            format!("names {n} ensemble members; an ensemble has 2 to {MAX_MEMBERS}"),
        ));
    }
    if n > 0 && config.train.policies() != 1 {
        return Err(AgentError::checkpoint(
            &file,
            "names ensemble members and a policy per robot; an ensemble's members have one",
        ));
    }
    (1..n)
        .map(|k| load_weights(dir, config, &member_file(k)))
        .collect()
}

/// Refuses a member whose network or training config differs from the
/// first member's in anything but the seed, naming the first field.
fn check_same(first: &CheckpointConfig, c: &CheckpointConfig, dir: &Path) -> Result<()> {
    let mut a = first.train.clone();
    let mut b = c.train.clone();
    a.seed = 0;
    b.seed = 0;
    let (a, b) = (
        serde_json::to_value(&a).expect("config serialises"),
        serde_json::to_value(&b).expect("config serialises"),
    );
    let field = first_difference(&a, &b, "").or_else(|| {
        (first.obs_dim != c.obs_dim || first.num_actions != c.num_actions)
            .then(|| "obs_dim".to_string())
    });
    match field {
        None => Ok(()),
        Some(f) => Err(AgentError::checkpoint(
            dir,
            format!(
                "differs from the first member in `{f}`; an ensemble's members are seeds of one configuration"
            ),
        )),
    }
}

/// The path of the first field where two JSON values differ.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, at: &str) -> Option<String> {
    use serde_json::Value;
    let join = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, v) in x {
                match y.get(k) {
                    Some(w) => {
                        if let Some(d) = first_difference(v, w, &join(k)) {
                            return Some(d);
                        }
                    }
                    None => return Some(join(k)),
                }
            }
            y.keys().find(|k| !x.contains_key(*k)).map(|k| join(k))
        }
        _ if a == b => None,
        _ => Some(if at.is_empty() {
            "config".into()
        } else {
            at.into()
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn the_first_differing_field_is_named_by_its_path() {
        let a = json!({"seed": 1, "network": {"hidden": [64, 64]}, "maps": ["a"]});
        let b = json!({"seed": 1, "network": {"hidden": [64, 32]}, "maps": ["a"]});
        assert_eq!(first_difference(&a, &a, ""), None);
        assert_eq!(
            first_difference(&a, &b, "").as_deref(),
            Some("network.hidden")
        );
        let c = json!({"seed": 1, "network": {"hidden": [64, 64]}, "maps": ["a"], "x": 0});
        assert_eq!(first_difference(&a, &c, "").as_deref(), Some("x"));
    }
}
