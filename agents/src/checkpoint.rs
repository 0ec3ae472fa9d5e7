//! Checkpoints: one directory per checkpoint,
//!
//! ```text
//! RUN/checkpoints/update-000042/
//!     model.safetensors      the network's weights
//!     optimizer.safetensors  Adam's moments (m.NAME, v.NAME)
//!     config.json            format, the run's whole TrainConfig (network,
//!                            env, action set, observation layout, algorithm,
//!                            hyperparameters, seed), obs/action sizes,
//!                            updates and env steps done
//!     state.json             Adam's step count, every env's episode state
//! RUN/checkpoints/latest     the name of the newest complete checkpoint
//! ```
//!
//! A run with a separate policy per robot (`separate_policies`) keeps robot
//! 0's in `model.safetensors` / `optimizer.safetensors` (so anything that
//! loads one policy gets robot 0's) and robot r's in
//! `model-robot<r>.safetensors` / `optimizer-robot<r>.safetensors`.
//!
//! An ensemble (`auditrl ensemble`, [`crate::ensemble`]) is a checkpoint
//! directory without optimizer or env state: member 0's `config.json`
//! naming every member, and member k's weights in
//! `model-member<k>.safetensors` (member 0's in `model.safetensors`).
//!
//! A checkpoint is written into `update-N.tmp/` and renamed into place only
//! when complete, and `latest` is replaced by rename, so a crash mid-write
//! leaves the last good checkpoint in force.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use auditrl_env::vec_env::VecEnvSnapshot;
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::learner::Learner;
use crate::network::ActorCritic;
use crate::trainer::{training_envs, TrainConfig, TrainState, Trainer};

pub const FORMAT: &str = "auditrl-checkpoint";
pub const VERSION: u32 = 1;
/// Checkpoints kept per run (the newest ones).
pub const KEEP: usize = 3;

/// `config.json` of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointConfig {
    pub format: String,
    pub version: u32,
    pub obs_dim: usize,
    pub num_actions: usize,
    pub algorithm: String,
    pub state: TrainState,
    pub train: TrainConfig,
    /// An ensemble's members, in order (empty for a trained run's
    /// checkpoint; see [`crate::ensemble`]): member 0's weights are
    /// `model.safetensors`, member k's [`member_file`]`(k)`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ensemble: Vec<crate::ensemble::Member>,
}

/// `state.json` of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResumeState {
    adam_t: u64,
    /// The algorithm's own state (e.g. PPO-KL's penalty coefficient).
    #[serde(default)]
    algorithm: serde_json::Value,
    envs: VecEnvSnapshot,
    /// Robots 1.. of a run with separate policies: (adam_t, algorithm).
    #[serde(default)]
    more_learners: Vec<(u64, serde_json::Value)>,
}

/// The weights file of an ensemble's member `k` (member 0's is
/// `model.safetensors`).
pub fn member_file(k: usize) -> String {
    if k == 0 {
        model_file(0)
    } else {
        format!("model-member{k}.safetensors")
    }
}

/// Every weights file of a checkpoint, in order: each policy's, or each
/// ensemble member's.
pub fn weight_files(config: &CheckpointConfig) -> Vec<String> {
    if config.ensemble.is_empty() {
        (0..config.train.policies()).map(model_file).collect()
    } else {
        (0..config.ensemble.len()).map(member_file).collect()
    }
}

/// The weights file of learner `g` (robot g's policy, or the shared one).
pub fn model_file(g: usize) -> String {
    if g == 0 {
        "model.safetensors".into()
    } else {
        format!("model-robot{g}.safetensors")
    }
}

fn optimizer_file(g: usize) -> String {
    if g == 0 {
        "optimizer.safetensors".into()
    } else {
        format!("optimizer-robot{g}.safetensors")
    }
}

pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> AgentError + '_ {
    move |e| AgentError::io(path, e)
}

/// Writes a file whole, flushes it to the disk, renames it over `path`
/// and flushes the directory, so that a power loss leaves the old file or
/// the new one, never a torn or missing one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    sync_file(&tmp)?;
    std::fs::rename(&tmp, path).map_err(io(path))?;
    sync_parent(path)
}

/// Flushes a written file's data to the disk.
fn sync_file(path: &Path) -> Result<()> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io(path))
}

/// Flushes a directory (its entries: a rename or a new file in it).
fn sync_dir(dir: &Path) -> Result<()> {
    // Directories can be opened and synced on Unix; elsewhere this is
    // best effort.
    match std::fs::File::open(dir) {
        Ok(f) => f.sync_all().or(Ok(())),
        Err(e) => Err(AgentError::io(dir, e)),
    }
}

fn sync_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => sync_dir(p),
        _ => Ok(()),
    }
}

/// Puts the complete checkpoint `tmp` in place as `dir`. A checkpoint of
/// the same name already there (a run saved twice at one update) is moved
/// aside first and removed only once the new one is in place; `resolve`
/// falls back to it if a crash comes in between.
pub(crate) fn put_in_place(tmp: &Path, dir: &Path) -> Result<()> {
    for entry in std::fs::read_dir(tmp).map_err(io(tmp))? {
        sync_file(&entry.map_err(io(tmp))?.path())?;
    }
    sync_dir(tmp)?;
    let aside = replaced(dir);
    if dir.exists() {
        if aside.exists() {
            std::fs::remove_dir_all(&aside).map_err(io(&aside))?;
        }
        std::fs::rename(dir, &aside).map_err(io(dir))?;
    }
    std::fs::rename(tmp, dir).map_err(io(dir))?;
    sync_parent(dir)?;
    if aside.exists() {
        std::fs::remove_dir_all(&aside).map_err(io(&aside))?;
    }
    Ok(())
}

/// Where a checkpoint being replaced waits until its replacement is in.
fn replaced(dir: &Path) -> PathBuf {
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(".replaced");
    dir.with_file_name(name)
}

/// Saves a checkpoint of the trainer under `run_dir/checkpoints/` and
/// returns its directory.
pub fn save(trainer: &Trainer, run_dir: &Path) -> Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    std::fs::create_dir_all(&root).map_err(io(&root))?;
    let name = format!("update-{:06}", trainer.state.update);
    let dir = root.join(&name);
    let tmp = root.join(format!("{name}.tmp"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    for (g, learner) in trainer.learners().iter().enumerate() {
        let net = &learner.net;
        check_finite(net)?;
        net.save(&tmp.join(model_file(g)))?;
        let mut moments = HashMap::new();
        for ((name, m), v) in net
            .parameter_names()
            .iter()
            .zip(&learner.adam.m)
            .zip(&learner.adam.v)
        {
            moments.insert(
                format!("m.{name}"),
                Tensor::from_slice(m, m.len(), net.device())?,
            );
            moments.insert(
                format!("v.{name}"),
                Tensor::from_slice(v, v.len(), net.device())?,
            );
        }
        let opt = tmp.join(optimizer_file(g));
        candle_core::safetensors::save(&moments, &opt)
            .map_err(|e| AgentError::checkpoint(&opt, e.to_string()))?;
    }
    let learner = trainer.learner();
    let net = &learner.net;
    let config = CheckpointConfig {
        format: FORMAT.into(),
        version: VERSION,
        obs_dim: net.obs_dim(),
        num_actions: net.num_actions(),
        algorithm: trainer.config.algorithm.name().into(),
        state: TrainState {
            wall_seconds: trainer.wall_seconds(),
            ..trainer.state.clone()
        },
        train: trainer.config.clone(),
        ensemble: Vec::new(),
    };
    let json = serde_json::to_vec_pretty(&config).expect("config serialises");
    std::fs::write(tmp.join("config.json"), json).map_err(io(&tmp))?;
    let state = ResumeState {
        adam_t: learner.adam.t,
        algorithm: trainer.algorithm_state(0),
        envs: trainer.venv().snapshot(),
        more_learners: (1..trainer.learners().len())
            .map(|g| (trainer.learners()[g].adam.t, trainer.algorithm_state(g)))
            .collect(),
    };
    std::fs::write(
        tmp.join("state.json"),
        serde_json::to_vec(&state).expect("state serialises"),
    )
    .map_err(io(&tmp))?;
    put_in_place(&tmp, &dir)?;
    write_atomic(&root.join("latest"), name.as_bytes())?;
    prune(&root, KEEP);
    Ok(dir)
}

/// Refuses to save weights that are not finite.
fn check_finite(net: &ActorCritic) -> Result<()> {
    for (name, p) in net.parameter_names().iter().zip(net.parameters()) {
        let bad = crate::kernels::with_slice(p.as_tensor(), |s| s.iter().any(|v| !v.is_finite()))?;
        if bad {
            return Err(AgentError::NonFinite(format!(
                "weights `{name}` hold NaN or infinity"
            )));
        }
    }
    Ok(())
}

/// Removes all but the newest `keep` complete checkpoints.
fn prune(root: &Path, keep: usize) {
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("update-") && !n.ends_with(".tmp"))
        .collect();
    names.sort();
    let drop = names.len().saturating_sub(keep);
    for n in &names[..drop] {
        let _ = std::fs::remove_dir_all(root.join(n));
    }
}

/// The checkpoint directory that `path` names: a checkpoint directory
/// itself, or a run directory (its latest checkpoint).
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.join("config.json").is_file() {
        return Ok(path.to_path_buf());
    }
    let latest = path.join("checkpoints").join("latest");
    if latest.is_file() {
        let name = std::fs::read_to_string(&latest).map_err(io(&latest))?;
        let dir = path.join("checkpoints").join(name.trim());
        if dir.join("config.json").is_file() {
            return Ok(dir);
        }
        // A crash while the checkpoint was being replaced by one of the
        // same name: the old one is complete, aside.
        let aside = replaced(&dir);
        if aside.join("config.json").is_file() {
            return Ok(aside);
        }
        return Err(AgentError::checkpoint(
            &latest,
            format!("names {}, which is not a checkpoint", dir.display()),
        ));
    }
    Err(AgentError::checkpoint(
        path,
        "not a checkpoint directory (no config.json) nor a run directory (no checkpoints/latest)",
    ))
}

/// Reads and checks `config.json`.
pub fn read_config(dir: &Path) -> Result<CheckpointConfig> {
    let p = dir.join("config.json");
    let text = std::fs::read_to_string(&p).map_err(io(&p))?;
    let c: CheckpointConfig = serde_json::from_str(&text)
        .map_err(|e| AgentError::checkpoint(&p, format!("malformed: {e}")))?;
    if c.format != FORMAT || c.version != VERSION {
        return Err(AgentError::checkpoint(
            &p,
            format!(
                "format {:?} version {}, expected {FORMAT:?} version {VERSION}",
                c.format, c.version
            ),
        ));
    }
    c.train
        .validate()
        .map_err(|e| AgentError::checkpoint(&p, e.to_string()))?;
    Ok(c)
}

/// What a checkpoint holds ([`auditrl_env::Fnv1a`] over `config.json` and
/// every weights file, each policy's or each ensemble member's, in order):
/// the checkpoint a path names changes when the run is trained further or
/// again in place, and a study that records this tells it from the one it
/// started with.
pub fn digest(path: &Path) -> Result<String> {
    let dir = resolve(path)?;
    let config = read_config(&dir)?;
    let files = std::iter::once("config.json".to_string()).chain(weight_files(&config));
    let mut h = auditrl_env::Fnv1a::default();
    for name in files {
        let file = dir.join(name);
        h = h.update(&std::fs::read(&file).map_err(io(&file))?);
    }
    Ok(h.hex())
}

/// Builds the network a checkpoint describes and loads its (shared, or
/// robot 0's) weights.
pub fn load_network(dir: &Path, config: &CheckpointConfig) -> Result<ActorCritic> {
    load_network_of(dir, config, 0)
}

/// Robot `g`'s network of a checkpoint with separate policies (learner 0,
/// the shared one, otherwise).
pub fn load_network_of(dir: &Path, config: &CheckpointConfig, g: usize) -> Result<ActorCritic> {
    load_weights(dir, config, &model_file(g))
}

/// The network `config` describes with the weights of `dir/name`.
pub fn load_weights(dir: &Path, config: &CheckpointConfig, name: &str) -> Result<ActorCritic> {
    // config.json's sizes decide what is allocated: check them against the
    // weight file first (a tampered or corrupt config must not allocate
    // gigabytes before the weights are read).
    let file = dir.join(name);
    let bytes = std::fs::metadata(&file).map_err(io(&file))?.len();
    let params = config
        .train
        .network
        .checked_parameter_count(config.obs_dim, config.num_actions);
    if params.is_none_or(|n| (n as u64).saturating_mul(4) > bytes) {
        return Err(AgentError::checkpoint(
            &file,
            format!(
                "config.json describes a network of {} parameters on {} floats and {} actions; the file holds {bytes} bytes",
                params.map_or("too many".to_string(), |n| n.to_string()),
                config.obs_dim,
                config.num_actions
            ),
        ));
    }
    let mut net = ActorCritic::zeroed(&config.train.network, config.obs_dim, config.num_actions)?;
    net.load(&file)?;
    Ok(net)
}

/// Restores a trainer from a checkpoint (or a run directory's latest).
pub fn resume(path: &Path) -> Result<Trainer> {
    let dir = resolve(path)?;
    let config = read_config(&dir)?;
    if !config.ensemble.is_empty() {
        return Err(AgentError::checkpoint(
            &dir,
            format!(
                "is an ensemble of {} trained policies; it acts, it cannot be trained further (resume a member's run instead)",
                config.ensemble.len()
            ),
        ));
    }
    let net = load_network(&dir, &config)?;
    let train = config.train.clone();
    let mut venv = training_envs(&train)?;
    if venv.obs_dim() != config.obs_dim || venv.num_actions() != config.num_actions {
        return Err(AgentError::checkpoint(
            &dir,
            format!(
                "the checkpoint's network takes {} floats and {} actions, its env gives {} and {}",
                config.obs_dim,
                config.num_actions,
                venv.obs_dim(),
                venv.num_actions()
            ),
        ));
    }
    let sp = dir.join("state.json");
    let state = read_state(&sp)?;
    venv.restore(&state.envs)
        .map_err(|e| AgentError::checkpoint(&sp, e.to_string()))?;
    let k = train.policies();
    if state.more_learners.len() + 1 != k {
        return Err(AgentError::checkpoint(
            &sp,
            format!(
                "holds the state of {} learners, the run has {k}",
                state.more_learners.len() + 1
            ),
        ));
    }
    let mut learners = Vec::new();
    let mut first = Some(net);
    for g in 0..k {
        let net = match first.take() {
            Some(n) => n,
            None => load_network_of(&dir, &config, g)?,
        };
        let mut learner = Learner::new(net, train.adam, train.max_grad_norm);
        restore_moments(&mut learner, &dir.join(optimizer_file(g)))?;
        learner.adam.t = state.learner(g).0;
        learners.push(learner);
    }
    let mut trainer = Trainer::assemble(train, venv, learners, config.state);
    for g in 0..k {
        trainer
            .load_algorithm_state(g, state.learner(g).1)
            .map_err(|e| AgentError::checkpoint(&sp, e.to_string()))?;
    }
    Ok(trainer)
}

fn read_state(sp: &Path) -> Result<ResumeState> {
    let text = std::fs::read_to_string(sp).map_err(io(sp))?;
    serde_json::from_str(&text).map_err(|e| AgentError::checkpoint(sp, format!("malformed: {e}")))
}

impl ResumeState {
    /// Learner `g`'s Adam step count and algorithm state.
    fn learner(&self, g: usize) -> (u64, &serde_json::Value) {
        if g == 0 {
            (self.adam_t, &self.algorithm)
        } else {
            let (t, s) = &self.more_learners[g - 1];
            (*t, s)
        }
    }
}

/// Adam's moments of every parameter of `learner`, from its optimizer
/// file `op` (each `m.NAME` and `v.NAME` of the parameter's size).
fn restore_moments(learner: &mut Learner, op: &Path) -> Result<()> {
    let moments = candle_core::safetensors::load(op, learner.net.device())
        .map_err(|e| AgentError::checkpoint(op, format!("cannot read: {e}")))?;
    let names = learner.net.parameter_names();
    for (i, name) in names.iter().enumerate() {
        for (which, slot) in [("m", &mut learner.adam.m[i]), ("v", &mut learner.adam.v[i])] {
            let key = format!("{which}.{name}");
            let t = moments
                .get(&key)
                .ok_or_else(|| AgentError::checkpoint(op, format!("no tensor `{key}`")))?;
            let v = t.flatten_all()?.to_vec1::<f32>()?;
            if v.len() != slot.len() {
                return Err(AgentError::checkpoint(
                    op,
                    format!("`{key}` has {} values, needs {}", v.len(), slot.len()),
                ));
            }
            *slot = v;
        }
    }
    Ok(())
}
