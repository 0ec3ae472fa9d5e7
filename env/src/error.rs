//! Errors of the env crate. Each names what is wrong and where: the file,
//! line and column of a map, the field of a config, the index of an action.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum MapError {
    #[error("{source_name}:{line}:{column}: {message}")]
    Parse {
        source_name: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("map {map}: {message}")]
    Invalid { map: String, message: String },
    #[error("cannot read map file {path}: {message}")]
    Io { path: String, message: String },
    #[error("map spec {spec:?}: {message}")]
    Spec { spec: String, message: String },
}

impl MapError {
    pub(crate) fn invalid(map: &str, message: impl Into<String>) -> Self {
        Self::Invalid {
            map: map.to_string(),
            message: message.into(),
        }
    }
    pub(crate) fn parse(
        source: &str,
        line: usize,
        column: usize,
        message: impl Into<String>,
    ) -> Self {
        Self::Parse {
            source_name: source.to_string(),
            line,
            column,
            message: message.into(),
        }
    }
    pub(crate) fn spec(spec: &str, message: impl Into<String>) -> Self {
        Self::Spec {
            spec: spec.to_string(),
            message: message.into(),
        }
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    #[error("action {action} is out of range: the {set} action set has actions 0 to {}", .count - 1)]
    ActionOutOfRange {
        action: usize,
        set: &'static str,
        count: usize,
    },
    #[error("the episode is over: call reset before stepping again")]
    EpisodeOver,
    #[error("config field `{field}`: {message}")]
    Config { field: String, message: String },
    #[error(transparent)]
    Map(#[from] MapError),
    #[error("env {index}: {message}")]
    Batch { index: usize, message: String },
}

impl EnvError {
    pub(crate) fn config(field: &str, message: impl Into<String>) -> Self {
        Self::Config {
            field: field.to_string(),
            message: message.into(),
        }
    }
}
