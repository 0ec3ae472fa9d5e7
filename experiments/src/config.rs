//! Reading config files: errors name the file, and TOML's own message names
//! the line, column and field.

use std::path::Path;

use anyhow::Context as _;
use auditrl_env::{ActionSet, EnvConfig, ObservationLayout};
use serde::de::DeserializeOwned;

/// A short stable hash of a value's JSON (FNV-1a, 16 hex digits): what a
/// study or a sweep records with every result, so that a resume or a merge
/// never mixes results made with other settings.
pub fn json_hash<T: serde::Serialize + ?Sized>(value: &T) -> String {
    let json = serde_json::to_string(value).expect("a plan serialises");
    auditrl_env::Fnv1a::default().update(json.as_bytes()).hex()
}

/// Reads a TOML file into `T`, refusing unknown fields where `T` does.
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config file {}", path.display()))?;
    toml::from_str(&text).map_err(|e| anyhow::anyhow!("config file {}: {e}", path.display()))
}

/// The env flags shared by commands that build an env.
#[derive(Debug, Clone, clap::Args)]
pub struct EnvArgs {
    /// A TOML file of env settings (action_set, observation, [reward],
    /// [episode], [sensor], ...); flags below override it.
    #[arg(long = "env-config")]
    pub env_config: Option<std::path::PathBuf>,
    /// `paper` (8 actions, Table 1) or `compass` (10).
    #[arg(long)]
    pub action_set: Option<String>,
    /// `global` (the paper's) or `egocentric:K`.
    #[arg(long)]
    pub observation: Option<String>,
}

impl EnvArgs {
    pub fn resolve(&self) -> anyhow::Result<EnvConfig> {
        let mut c = match &self.env_config {
            Some(p) => read_toml::<EnvConfig>(p)?,
            None => EnvConfig::default(),
        };
        if let Some(s) = &self.action_set {
            c.action_set = ActionSet::parse(s)?;
        }
        if let Some(s) = &self.observation {
            c.observation = s.parse::<ObservationLayout>()?;
        }
        c.validate()?;
        Ok(c)
    }
}

/// Sets `key = value` (a dotted path, e.g. `algorithm.update_epochs=16`) in
/// a TOML table. The value is read as TOML (number, bool, array, quoted
/// string), else taken as a bare string.
pub fn set_dotted(root: &mut toml::Table, assignment: &str) -> anyhow::Result<()> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| anyhow::anyhow!("--set {assignment:?}: expected key=value"))?;
    let key = key.trim();
    let value = set_value(raw);
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts
        .pop()
        .filter(|s| !s.is_empty())
        .ok_or_else(|| anyhow::anyhow!("--set {assignment:?}: empty key"))?;
    let mut table = root;
    for p in parts {
        let entry = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = entry
            .as_table_mut()
            .ok_or_else(|| anyhow::anyhow!("--set {assignment:?}: `{p}` is not a table"))?;
    }
    table.insert(last.to_string(), value);
    Ok(())
}

/// The value of a `--set key=value`: a TOML value, or else the text as a
/// string.
pub fn set_value(raw: &str) -> toml::Value {
    match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
        Ok(mut t) => t.remove("v").expect("parsed"),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    }
}

/// Merges `over` into `base`, table by table.
pub fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}
