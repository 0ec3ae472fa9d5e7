//! Reading config files: errors name the file, and TOML's own message names
//! the line, column and field.

use std::path::Path;

use anyhow::Context as _;
use auditrl_env::{ActionSet, EnvConfig, ObservationLayout};
use serde::de::DeserializeOwned;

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
