//! The audit study (`auditrl study`): every controller (learned
//! configurations, each with several training seeds, and the heuristics)
//! runs 1-, 2-, 4- and 8-robot missions, with sharing on and off, on a
//! held-out suite; `summary.rs` turns the missions into rliable statistics,
//! recall-over-time plots and per-map scaling ratios.
//!
//! Time. Every map's unit is `T_cov`, the mission time one coverage robot
//! needs to sample every free cell. A mission runs to a horizon of
//! `horizon x T_cov` (or until the fleet has found all the dirt); its
//! figures at the budget, `budget x T_cov`, are read off its sample log, so
//! one mission gives the recall at the budget and the times to 50 % and
//! 90 % recall alike. No controller knows the budget, so reading it off a
//! longer mission is exact.
//!
//! Runs. A mission is one file under `missions/`, written when it is done:
//! a study stopped at any point resumes where it was; `--shard I/N` runs
//! every N-th mission, and once every shard's files are in one directory,
//! the same command writes the summary. `study.json` holds the plan and its
//! hash; a resume with other flags, or by a binary built from other code,
//! is refused, naming what differs.

pub mod summary;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::{bail, Context};
use auditrl_agents::baselines::Baseline;
use auditrl_agents::evaluation::EvalMode;
use auditrl_agents::policy::Policy;
use auditrl_env::{load_map, EnvConfig, GridMap};
use serde::{Deserialize, Serialize};

use crate::fleet::controller::ControllerSpec;
use crate::fleet::mission::{run_with, MissionConfig, MissionReport};

/// What a study runs: everything that decides its numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyPlan {
    /// The map list as given (`suite:heldout-v1`, or `--maps`).
    pub maps_spec: String,
    /// Every map, seed ranges and suites expanded.
    pub maps: Vec<String>,
    /// Learned configurations: name and one checkpoint per training seed.
    pub learned: Vec<(String, Vec<PathBuf>)>,
    /// What each of those checkpoints held when the study began
    /// ([`auditrl_agents::checkpoint::digest`], as `learned` lists them):
    /// a run trained further or again in place keeps its path, and its
    /// missions must not be merged with the old one's. Plans written
    /// before session 21 have none (and keep their hash).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub checkpoints: Vec<Vec<String>>,
    pub heuristics: Vec<String>,
    pub robots: Vec<usize>,
    /// Mission seeds per controller (a learned configuration's k-th seed
    /// runs its k-th checkpoint).
    pub seeds: usize,
    /// The budget, as a share of T_cov.
    pub budget: f64,
    /// How long a mission runs, as a share of T_cov.
    pub horizon: f64,
    /// Learned controllers sample pi(a|s) (else greedy + loop guard).
    pub sample: bool,
    pub seed: u64,
    /// The sensor and motion model every controller is measured with.
    pub env: EnvConfig,
    /// The code that runs the missions ([`crate::CODE`]): the heuristics,
    /// the controllers and the env decide the numbers as much as the
    /// flags, so missions of other code are not resumed or merged. A
    /// `-dirty` tree is told apart from its commit, not from another
    /// dirty tree of the same commit.
    #[serde(default)]
    pub code: String,
}

impl StudyPlan {
    /// A hash of the plan (FNV-1a of its JSON), recorded with every result.
    pub fn hash(&self) -> String {
        crate::config::json_hash(self)
    }

    /// Every controller by name, learned first.
    pub fn controllers(&self) -> Vec<String> {
        self.learned
            .iter()
            .map(|(n, _)| n.clone())
            .chain(self.heuristics.iter().cloned())
            .collect()
    }

    /// Every mission of the study, in a fixed order.
    pub fn missions(&self) -> Vec<MissionKey> {
        let mut out = Vec::new();
        for controller in self.controllers() {
            for &robots in &self.robots {
                // One robot alone shares with no one.
                let shares: &[bool] = if robots == 1 { &[true] } else { &[true, false] };
                for &share in shares {
                    for map in 0..self.maps.len() {
                        for seed in 0..self.seeds {
                            out.push(MissionKey {
                                controller: controller.clone(),
                                robots,
                                share,
                                map,
                                seed,
                            });
                        }
                    }
                }
            }
        }
        out
    }

    /// Refuses a plan that cannot give a result: unknown heuristics, a
    /// learned configuration without a checkpoint per seed, budgets out of
    /// range, and any policy trained on a map of the study.
    pub fn check(&self) -> anyhow::Result<()> {
        for h in &self.heuristics {
            Baseline::by_name(h).with_context(|| "--baselines".to_string())?;
        }
        if let Some(&n) = self.robots.iter().find(|&&n| n == 0) {
            bail!("--robots {n}: a fleet has at least one robot");
        }
        if !(self.budget > 0.0 && self.budget.is_finite()) {
            bail!("--budget {}: a positive share of T_cov", self.budget);
        }
        if !(self.horizon >= self.budget && self.horizon.is_finite()) {
            bail!(
                "--horizon {}: at least the budget ({})",
                self.horizon,
                self.budget
            );
        }
        if self.seeds == 0 {
            bail!("--seeds 0: a study needs at least one seed");
        }
        if self.controllers().is_empty() {
            bail!("nothing to compare: give --learned or --train, or --baselines");
        }
        for (name, dirs) in &self.learned {
            if dirs.len() != self.seeds {
                bail!(
                    "--learned {name}: {} checkpoints for {} seeds (one per training seed)",
                    dirs.len(),
                    self.seeds
                );
            }
            for dir in dirs {
                self.check_policy(name, dir)?;
            }
        }
        Ok(())
    }

    /// A policy whose training maps include a map of the study measures
    /// nothing there, and one trained with another sensor or motion model
    /// would be measured on other terms than the heuristics: both refused.
    fn check_policy(&self, name: &str, dir: &Path) -> anyhow::Result<()> {
        let env = &self.env;
        let policy =
            Policy::load(dir).with_context(|| format!("--learned {name}: {}", dir.display()))?;
        let mine = policy.env_config();
        if mine.sensor != env.sensor
            || mine.max_speed != env.max_speed
            || mine.seconds_per_sample != env.seconds_per_sample
        {
            bail!(
                "--learned {name}: {} was trained with sensor {:?}, {} m/s, {} s per sample; the study \
                 measures every controller with sensor {:?}, {} m/s, {} s per sample (--env-config)",
                dir.display(),
                mine.sensor,
                mine.max_speed,
                mine.seconds_per_sample,
                env.sensor,
                env.max_speed,
                env.seconds_per_sample
            );
        }
        for spec in &policy.config.train.maps {
            for one in auditrl_env::expand_spec(spec)? {
                if let Some(m) = self
                    .maps
                    .iter()
                    .find(|m| auditrl_env::suite::same_map(m, &one))
                {
                    bail!(
                        "--learned {name}: {} was trained on {one}, which is map {m} of this study: \
                         a figure on a training map is no result",
                        dir.display()
                    );
                }
            }
        }
        Ok(())
    }

    /// Records what every learned checkpoint holds now.
    pub fn record_checkpoints(&mut self) -> anyhow::Result<()> {
        self.checkpoints = self
            .learned
            .iter()
            .map(|(name, dirs)| {
                dirs.iter()
                    .map(|d| {
                        auditrl_agents::checkpoint::digest(d)
                            .with_context(|| format!("--learned {name}: {}", d.display()))
                    })
                    .collect()
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(())
    }

    /// The checkpoints whose digests differ between `self` and `old`, a
    /// plan of the same learned configurations (asked only when the
    /// digests are all that differ, so both list them in one order).
    fn changed_checkpoints(&self, old: &StudyPlan) -> Vec<String> {
        let was: Vec<&String> = old.checkpoints.iter().flatten().collect();
        let dirs = self.learned.iter().flat_map(|(_, dirs)| dirs);
        dirs.zip(self.checkpoints.iter().flatten())
            .enumerate()
            .filter(|&(k, (_, now))| was.get(k) != Some(&now))
            .map(|(_, (dir, _))| dir.display().to_string())
            .collect()
    }

    /// The controller `name` runs with in mission seed `seed`.
    fn controller(&self, name: &str, seed: usize) -> anyhow::Result<ControllerSpec> {
        if let Some((_, dirs)) = self.learned.iter().find(|(n, _)| n == name) {
            return Ok(ControllerSpec::Learned {
                checkpoint: dirs[seed].clone(),
                mode: EvalMode::new(self.sample, !self.sample),
            });
        }
        Ok(ControllerSpec::Heuristic(Baseline::by_name(name)?))
    }
}

/// One mission of a study.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissionKey {
    pub controller: String,
    pub robots: usize,
    pub share: bool,
    /// Index into the plan's maps.
    pub map: usize,
    pub seed: usize,
}

impl MissionKey {
    fn file(&self, out: &Path) -> PathBuf {
        let share = if self.share { "shared" } else { "alone" };
        out.join("missions")
            .join(self.controller.replace([':', '/'], "_"))
            .join(format!("{}-{share}", self.robots))
            .join(format!("map{:03}-seed{}.json", self.map, self.seed))
    }
}

/// What a study keeps of a mission.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MissionRecord {
    pub key: MissionKey,
    pub map: String,
    pub plan_hash: String,
    /// The map's unit of time: one coverage robot's time to sample every
    /// free cell, seconds.
    pub t_cov: f64,
    pub dirty_cells: usize,
    /// (time, fleet recall) after every dirty find, to the horizon.
    pub recall_curve: Vec<(f64, f64)>,
    /// (time, truly dirty) of every sample, to the horizon.
    pub sample_times: Vec<(f64, bool)>,
    /// The kind of cell of each of `sample_times`: how many of its 4
    /// neighbours are obstacles or the map's edge, at most 2 (0 open floor,
    /// 1 by a wall, 2 a corner, as the target rules tell them). Empty in
    /// records written before session 40.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sample_kinds: Vec<u8>,
    pub duplicates: usize,
    pub collisions: usize,
    pub time_to_50: Option<f64>,
    pub time_to_90: Option<f64>,
}

impl MissionRecord {
    pub fn recall_at(&self, t: f64) -> f64 {
        if self.dirty_cells == 0 {
            return 1.0;
        }
        self.recall_curve
            .iter()
            .take_while(|&&(at, _)| at <= t)
            .last()
            .map_or(0.0, |&(_, r)| r)
    }

    /// Samples completed by time `t` on open floor, by a wall and in
    /// corners (`sample_kinds`; all 0 in a record without them).
    pub fn kinds_at(&self, t: f64) -> [usize; 3] {
        let mut n = [0; 3];
        let times = self.sample_times.iter().take_while(|&&(at, _)| at <= t);
        for (_, &k) in times.zip(&self.sample_kinds) {
            n[k as usize] += 1;
        }
        n
    }

    /// Why this record, read from the file of mission `key`, cannot be
    /// counted, naming its field: a record that disagrees with its file or
    /// holds numbers no mission gives would index past the study's tables
    /// or skew them.
    fn fits(&self, key: &MissionKey, plan: &StudyPlan) -> Result<(), String> {
        let time = |t: f64| t.is_finite() && t >= 0.0;
        let kinds = &self.sample_kinds;
        if self.key != *key {
            Err(format!(
                "key {:?} is not the file's mission {key:?}",
                self.key
            ))
        } else if self.map != plan.maps[key.map] {
            Err(format!(
                "map {} is not the plan's {}",
                self.map, plan.maps[key.map]
            ))
        } else if !(self.t_cov.is_finite() && self.t_cov > 0.0) {
            Err(format!("t_cov {} is not a positive time", self.t_cov))
        } else if !(self.recall_curve.iter()).all(|&(t, r)| time(t) && (0.0..=1.0).contains(&r)) {
            Err("recall_curve needs times of 0 s or more and recalls in [0, 1]".into())
        } else if !self.sample_times.iter().all(|&(t, _)| time(t)) {
            Err("sample_times needs times of 0 s or more".into())
        } else if !self.time_to_50.into_iter().chain(self.time_to_90).all(time) {
            Err("time_to_50 and time_to_90 need times of 0 s or more".into())
        } else if !(kinds.is_empty()
            || kinds.len() == self.sample_times.len() && kinds.iter().all(|&k| k <= 2))
        {
            Err("sample_kinds needs one kind (0, 1 or 2) per sample of sample_times".into())
        } else {
            Ok(())
        }
    }

    /// (samples, of them on clean cells) completed by time `t`.
    pub fn samples_at(&self, t: f64) -> (usize, usize) {
        let upto = self.sample_times.iter().take_while(|&&(at, _)| at <= t);
        upto.fold((0, 0), |(n, clean), &(_, dirty)| {
            (n + 1, clean + !dirty as usize)
        })
    }
}

/// T_cov of `map`: one coverage robot, alone, until every free cell it can
/// reach is sampled.
pub fn coverage_time(map: &Arc<GridMap>, env: &EnvConfig) -> anyhow::Result<f64> {
    let cfg = MissionConfig {
        robots: 1,
        share: false,
        recall_target: f64::INFINITY,
        budget: Some(8 * map.free_cells().count() as u32),
        heuristic_env: *env,
        ..MissionConfig::default()
    };
    let r = run_with(
        map.clone(),
        &ControllerSpec::Heuristic(Baseline::Coverage),
        &cfg,
    )?;
    r.sample_times
        .last()
        .map(|&(t, _)| t)
        .with_context(|| format!("coverage took no sample on {}", map.name))
}

/// The plan of the study in `out` (its `study.json`).
pub fn read_plan(out: &Path) -> anyhow::Result<StudyPlan> {
    let path = out.join("study.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let json: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a study plan", path.display()))?;
    serde_json::from_value(json["plan"].clone())
        .with_context(|| format!("{}: field `plan` is not a study plan", path.display()))
}

/// Reads `study.json` in `out` or writes it; a different plan is refused.
pub fn open_or_check(out: &Path, plan: &StudyPlan) -> anyhow::Result<()> {
    let path = out.join("study.json");
    if path.exists() {
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let old: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a study plan", path.display()))?;
        let new = serde_json::to_value(plan)?;
        let differ: Vec<String> = new
            .as_object()
            .into_iter()
            .flatten()
            .filter(|(k, v)| old["plan"].get(k.as_str()) != Some(v))
            .map(|(k, _)| k.clone())
            .collect();
        if differ.iter().any(|k| k == "code") {
            bail!(
                "{} holds missions of other {}: resume it with that build, or give another --out",
                path.display(),
                crate::code_differs(old["plan"]["code"].as_str())
            );
        }
        if differ == ["checkpoints"] {
            let old: StudyPlan = serde_json::from_value(old["plan"].clone())
                .with_context(|| format!("{}: field `plan` is not a study plan", path.display()))?;
            bail!(
                "{} holds missions of other checkpoints at the same paths ({} changed since the study began: \
                 trained further or again); give another --out",
                path.display(),
                plan.changed_checkpoints(&old).join(", ")
            );
        }
        if !differ.is_empty() {
            bail!(
                "{} holds a study with other settings ({}); resume it with the same flags, or give another --out",
                path.display(),
                differ.join(", ")
            );
        }
        return Ok(());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json = serde_json::json!({ "plan": plan, "hash": plan.hash() });
    auditrl_agents::checkpoint::write_atomic(
        &path,
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    Ok(())
}

/// Which of `all` this shard runs (`(i, n)`: every n-th from the i-th).
pub fn shard_of(all: Vec<MissionKey>, shard: Option<(usize, usize)>) -> Vec<MissionKey> {
    match shard {
        None => all,
        Some((i, n)) => all
            .into_iter()
            .enumerate()
            .filter(|(k, _)| k % n == i)
            .map(|(_, m)| m)
            .collect(),
    }
}

/// Runs the missions of `todo` not yet on disk, `jobs` at a time; returns
/// how many it ran.
pub fn run_missions(
    out: &Path,
    plan: &StudyPlan,
    todo: &[MissionKey],
    jobs: usize,
) -> anyhow::Result<usize> {
    let pending: Vec<&MissionKey> = todo.iter().filter(|k| !k.file(out).exists()).collect();
    if pending.is_empty() {
        return Ok(0);
    }
    let maps = load_all(&plan.maps)?;
    let t_cov: Vec<f64> = maps
        .iter()
        .map(|m| coverage_time(m, &plan.env))
        .collect::<anyhow::Result<_>>()?;
    let bar = indicatif::ProgressBar::new(pending.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} missions {msg}",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    in_parallel(jobs, pending.len(), |i| {
        let key = pending[i];
        one_mission(out, plan, key, &maps[key.map], t_cov[key.map])?;
        bar.inc(1);
        bar.set_message(format!("{} x{}", key.controller, key.robots));
        Ok(())
    })?;
    bar.finish_and_clear();
    Ok(pending.len())
}

/// Runs `work(0..n)` on `jobs` threads, each taking the next index; stops
/// at the first error and returns it.
pub fn in_parallel(
    jobs: usize,
    n: usize,
    work: impl Fn(usize) -> anyhow::Result<()> + Sync,
) -> anyhow::Result<()> {
    let next = AtomicUsize::new(0);
    let failed: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                if i >= n || failed.lock().expect("lock").is_some() {
                    return;
                }
                if let Err(e) = work(i) {
                    *failed.lock().expect("lock") = Some(e);
                    return;
                }
            });
        }
    });
    match failed.into_inner().expect("lock") {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

fn load_all(specs: &[String]) -> anyhow::Result<Vec<Arc<GridMap>>> {
    specs
        .iter()
        .map(|s| load_map(s).map(Arc::new).with_context(|| s.clone()))
        .collect()
}

fn one_mission(
    out: &Path,
    plan: &StudyPlan,
    key: &MissionKey,
    map: &Arc<GridMap>,
    t_cov: f64,
) -> anyhow::Result<()> {
    let cfg = MissionConfig {
        robots: key.robots,
        share: key.share,
        recall_target: 1.0,
        budget: None,
        time_budget: Some(plan.horizon * t_cov),
        seed: plan.seed + key.seed as u64,
        heuristic_env: plan.env,
        lose: None,
    };
    let controller = plan.controller(&key.controller, key.seed)?;
    let r: MissionReport = run_with(map.clone(), &controller, &cfg).with_context(|| {
        format!(
            "{} x{} on {} (seed {})",
            key.controller, key.robots, map.name, key.seed
        )
    })?;
    let record = MissionRecord {
        key: key.clone(),
        map: plan.maps[key.map].clone(),
        plan_hash: plan.hash(),
        t_cov,
        dirty_cells: r.dirty_cells,
        recall_curve: r.recall_curve,
        sample_times: r.sample_times,
        sample_kinds: (r.sample_cells.iter())
            .map(|&c| map.walls_around(c).min(2) as u8)
            .collect(),
        duplicates: r.duplicates,
        collisions: r.collisions,
        time_to_50: r.time_to_50,
        time_to_90: r.time_to_90,
    };
    let path = key.file(out);
    std::fs::create_dir_all(path.parent().expect("a mission file has a folder"))?;
    auditrl_agents::checkpoint::write_atomic(&path, serde_json::to_string(&record)?.as_bytes())?;
    Ok(())
}

/// Every mission record of the plan on disk; errors name a file from
/// another study or one that does not parse.
pub fn read_records(out: &Path, plan: &StudyPlan) -> anyhow::Result<(Vec<MissionRecord>, usize)> {
    let hash = plan.hash();
    let mut records = Vec::new();
    let mut missing = 0;
    for key in plan.missions() {
        let path = key.file(out);
        if !path.exists() {
            missing += 1;
            continue;
        }
        let text = std::fs::read_to_string(&path)?;
        let r: MissionRecord = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a mission record", path.display()))?;
        if r.plan_hash != hash {
            bail!(
                "{} comes from another study (plan {}, this one {hash}): merge only shards of one study",
                path.display(),
                r.plan_hash
            );
        }
        if let Err(field) = r.fits(&key, plan) {
            bail!("{}: {field}", path.display());
        }
        records.push(r);
    }
    Ok((records, missing))
}
