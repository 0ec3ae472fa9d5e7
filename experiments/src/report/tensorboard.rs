//! TensorBoard event files, written directly (no maintained Rust crate
//! writes them; the format is small): a TFRecord stream of `Event`
//! protobufs (`auditrl_agents::protobuf`).
//!
//! - TFRecord: per record, `u64` length (little-endian), its masked CRC-32C
//!   (`u32`), the data, the data's masked CRC-32C; masked =
//!   `((crc >> 15) | (crc << 17)) + 0xa282ead8`.
//! - `Event` (tensorflow/core/util/event.proto): `wall_time` 1 (double),
//!   `step` 2 (int64), `file_version` 3 (the first event:
//!   `"brain.Event:2"`), `summary` 5.
//! - `Summary`: repeated `value` 1 = {`tag` 1, `simple_value` 2 (float),
//!   `metadata` 9}; hyperparameters go in the hparams plugin's
//!   `session_start_info` (tensorboard/plugins/hparams/plugin_data.proto).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use auditrl_agents::protobuf::Msg;

/// CRC-32C (Castagnoli), bitwise: event files are small.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82f6_3b78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

/// A hyperparameter's value.
pub enum HParam {
    Number(f64),
    Text(String),
    Bool(bool),
}

/// One event file in a run directory.
pub struct EventWriter {
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl EventWriter {
    /// A new `events.out.tfevents.<time>.auditrl.<pid>` in `dir`.
    pub fn create(dir: &Path) -> anyhow::Result<Self> {
        let t = now();
        let path = dir.join(format!(
            "events.out.tfevents.{}.auditrl.{}",
            t as u64,
            std::process::id()
        ));
        let file = std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = Self {
            path,
            file: std::io::BufWriter::new(file),
        };
        w.record(Msg::default().double(1, t).str(3, "brain.Event:2"))?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn record(&mut self, event: Msg) -> anyhow::Result<()> {
        let data = event.0;
        let len = (data.len() as u64).to_le_bytes();
        self.file.write_all(&len)?;
        self.file.write_all(&masked_crc(&len).to_le_bytes())?;
        self.file.write_all(&data)?;
        self.file.write_all(&masked_crc(&data).to_le_bytes())?;
        Ok(())
    }

    /// Scalars `(tag, value)` at `step`.
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> anyhow::Result<()> {
        let mut summary = Msg::default();
        for (tag, v) in values {
            summary = summary.msg(1, Msg::default().str(1, tag).float(2, *v as f32));
        }
        self.record(Msg::default().double(1, now()).int(2, step).msg(5, summary))
    }

    /// The run's hyperparameters, for TensorBoard's HPARAMS tab.
    pub fn hparams(&mut self, params: &[(String, HParam)]) -> anyhow::Result<()> {
        // HParamsPluginData { version 1: 0, session_start_info 3:
        //   SessionStartInfo { hparams 1: map<string, google.protobuf.Value> } }
        let mut start = Msg::default();
        for (name, v) in params {
            let value = match v {
                HParam::Number(x) => Msg::default().double(2, *x),
                HParam::Text(s) => Msg::default().str(3, s),
                HParam::Bool(b) => Msg::default().int(4, *b as u64),
            };
            start = start.msg(1, Msg::default().str(1, name).msg(2, value));
        }
        let plugin = Msg::default().int(1, 0).msg(3, start);
        let metadata = Msg::default().msg(1, Msg::default().str(1, "hparams").msg(2, plugin));
        let value = Msg::default()
            .str(1, "_hparams_/session_start_info")
            .msg(9, metadata)
            .msg(8, Msg::default()); // an empty TensorProto: the data is in the metadata
        self.record(
            Msg::default()
                .double(1, now())
                .int(2, 0)
                .msg(5, Msg::default().msg(1, value)),
        )
    }

    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.file
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// The scalars of one update: every column of `metrics.csv`, by its name.
pub fn update_scalars(r: &auditrl_agents::trainer::UpdateRecord) -> Vec<(&'static str, f64)> {
    let mut v = vec![
        ("update", r.update as f64),
        ("env_steps", r.env_steps as f64),
        ("wall_seconds", r.wall_seconds),
        ("steps_per_second", r.steps_per_second),
        ("learning_rate", r.learning_rate),
        ("episodes", r.episodes as f64),
        ("reward_mean", r.reward_mean),
        ("reward_min", r.reward_min),
        ("reward_max", r.reward_max),
    ];
    v.extend(r.stats.iter().map(|(k, x)| (*k, *x)));
    v
}

/// A config's fields as hyperparameters, nested fields by dotted name
/// (`algorithm.clip_coef`), lists as their JSON text.
pub fn hparams_of(config: &serde_json::Value) -> Vec<(String, HParam)> {
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, HParam)>) {
        use serde_json::Value as J;
        match v {
            J::Object(m) => {
                for (k, x) in m {
                    let name = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&name, x, out);
                }
            }
            J::Number(n) => out.push((
                prefix.into(),
                HParam::Number(n.as_f64().unwrap_or(f64::NAN)),
            )),
            J::Bool(b) => out.push((prefix.into(), HParam::Bool(*b))),
            J::String(s) => out.push((prefix.into(), HParam::Text(s.clone()))),
            J::Null => out.push((prefix.into(), HParam::Text("none".into()))),
            J::Array(_) => out.push((prefix.into(), HParam::Text(v.to_string()))),
        }
    }
    let mut out = Vec::new();
    walk("", config, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_and_its_mask_are_tensorflows() {
        // The CRC-32C check value.
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(b""), 0);
        // Masked CRCs as TensorBoard's own `masked_crc32c` computes them.
        assert_eq!(masked_crc(&0u64.to_le_bytes()), 0x0798_0329);
        assert_eq!(masked_crc(b"brain.Event:2"), 0x7c06_01ee);
    }
}
