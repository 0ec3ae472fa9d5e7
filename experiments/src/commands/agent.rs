//! `auditrl agent`: one fleet member as its own process, on its own Zenoh
//! session. With `--checkpoint` a trained policy (with `--baseline` a
//! heuristic) drives it through an audit mission in scaled real time
//! (`fleet --processes` starts N of them; see `fleet/member.rs`); with `--script` it replays a list of samples, so that
//! the protocol can be exercised across processes and machines.
//!
//! It prints JSON lines to stdout (scripted: whenever what it knows
//! changes, i.e. members, samples held, drops; driven: one per step), so
//! that scripts and tests can follow it.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use auditrl_comms::message::DEFAULT_MAX_PAYLOAD;
use auditrl_comms::{FleetLink, RobotId, SampledSet, Validator, ZenohLink};
use auditrl_env::catalog::load_map;
use auditrl_env::{Cell, GridMap};
use clap::Args;
use serde::Serialize;

use crate::fleet::controller::ControllerSpec;
use crate::zenoh_args::ZenohArgs;

#[derive(Debug, Args)]
pub struct AgentArgs {
    /// The fleet's name (its key prefix is auditrl/<fleet>/).
    #[arg(long)]
    pub fleet: String,
    /// This robot's id within the fleet.
    #[arg(long)]
    pub id: RobotId,
    /// The map the fleet audits (a built-in name, a `gen:` spec or a file).
    #[arg(long)]
    pub map: String,
    /// Samples to replay: one `row,col,score` line each (`#` comments).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Milliseconds between scripted samples.
    #[arg(long, default_value_t = 20)]
    pub interval_ms: u64,
    /// Before replaying, wait until this many members are present (up to
    /// 30 s).
    #[arg(long, default_value_t = 1)]
    pub wait_members: usize,
    /// Seconds to stay in the fleet after the script (serving the set to
    /// late joiners).
    #[arg(long, default_value_t = 1.0)]
    pub linger: f64,
    /// Write the final sampled set here as CSV.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Largest payload accepted, bytes.
    #[arg(long, default_value_t = DEFAULT_MAX_PAYLOAD)]
    pub max_payload: usize,
    /// Drive the robot with this trained policy (instead of a script).
    #[arg(long, conflicts_with = "script")]
    pub checkpoint: Option<PathBuf>,
    /// Drive the robot with this heuristic (random, coverage, wall-follow,
    /// corner, adaptive[:S], bayes) instead of a script; its territory is robot id of
    /// `--wait-members` robots.
    #[arg(long, conflicts_with_all = ["script", "checkpoint"])]
    pub baseline: Option<String>,
    #[command(flatten)]
    pub mission: crate::fleet::member::MemberArgs,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// One scripted sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptedSample {
    pub cell: Cell,
    pub score: f32,
}

/// Reads a script; errors name the file and line.
pub fn read_script(path: &Path, map: &GridMap) -> anyhow::Result<Vec<ScriptedSample>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let at = || format!("{}:{}", path.display(), i + 1);
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let [row, col, score] = fields[..] else {
            bail!("{}: expected row,col,score, got {line:?}", at());
        };
        let row: u16 = row
            .parse()
            .with_context(|| format!("{}: row {row:?}", at()))?;
        let col: u16 = col
            .parse()
            .with_context(|| format!("{}: col {col:?}", at()))?;
        let score: f32 = score
            .parse()
            .with_context(|| format!("{}: score {score:?}", at()))?;
        if !(0.0..=1.0).contains(&score) {
            bail!("{}: score {score} outside [0, 1]", at());
        }
        let cell = Cell::new(row, col);
        if !map.contains(cell) || map.is_obstacle(cell) {
            bail!(
                "{}: cell ({row}, {col}) is not a free cell of the map",
                at()
            );
        }
        out.push(ScriptedSample { cell, score });
    }
    Ok(out)
}

#[derive(Debug, Serialize, PartialEq)]
struct Status {
    event: &'static str,
    robot: RobotId,
    members: Vec<RobotId>,
    samples: usize,
    cells: usize,
    duplicates: usize,
    digest: String,
    drops: BTreeMap<String, u64>,
}

fn status(event: &'static str, link: &ZenohLink, set: &SampledSet) -> Status {
    Status {
        event,
        robot: link.robot(),
        members: link.members(),
        samples: set.sample_count(),
        cells: set.len(),
        duplicates: set.duplicates(),
        digest: format!("{:016x}", set.digest()),
        drops: link
            .drops()
            .into_iter()
            .map(|(r, n)| (format!("{r:?}"), n))
            .collect(),
    }
}

pub fn print_json(value: &impl Serialize) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, value)?;
    writeln!(out)?;
    out.flush()?;
    Ok(())
}

pub fn run(a: AgentArgs) -> anyhow::Result<()> {
    let map = load_map(&a.map)?;
    let script = match &a.script {
        Some(p) => read_script(p, &map)?,
        None => Vec::new(),
    };
    let options = a.zenoh.member_options(a.id)?;
    tracing::info!(
        fleet = a.fleet,
        robot = a.id,
        map = a.map,
        listen = ?options.listen,
        connect = ?options.connect,
        samples = script.len(),
        "agent starting"
    );
    let validator = Validator {
        fleet: a.fleet.clone(),
        rows: map.rows() as u16,
        cols: map.cols() as u16,
        max_payload: a.max_payload,
    };
    let mut link = ZenohLink::open(a.id, validator, &options)
        .with_context(|| format!("joining fleet {} as robot {}", a.fleet, a.id))?;
    print_json(&serde_json::json!({
        "event": "joined",
        "robot": a.id,
        "listen": options.listen,
        "connect": options.connect,
    }))?;
    if a.checkpoint.is_some() || a.baseline.is_some() {
        let mode = auditrl_agents::evaluation::EvalMode::new(
            a.mission.sample_actions,
            !a.mission.sample_actions,
        );
        let spec =
            ControllerSpec::from_flags(a.checkpoint.as_deref(), a.baseline.as_deref(), mode)?;
        let controller = spec.build(&map, a.id as usize, a.wait_members, a.wait_members > 1)?;
        return crate::fleet::member::run(
            &a.mission,
            &mut link,
            map,
            controller,
            a.wait_members,
            a.linger,
        );
    }

    replay(&a, &mut link, &map, &script)?;
    let set = link.sampled_set();
    print_json(&status("final", &link, &set))?;
    if let Some(path) = &a.out {
        write_set_csv(path, &set)?;
    }
    Ok(())
}

/// Replays the script (one sample and pose every `--interval-ms`, once
/// the fleet's members are in), printing the link's status at every
/// change, until `--linger` seconds after the last sample.
fn replay(
    a: &AgentArgs,
    link: &mut ZenohLink,
    map: &GridMap,
    script: &[ScriptedSample],
) -> anyhow::Result<()> {
    let start = Instant::now();
    if a.wait_members > 1
        && !link.wait_until(Duration::from_secs(30), |v| {
            v.members.len() >= a.wait_members
        })
    {
        tracing::warn!(
            "only {:?} joined within 30 s; replaying anyway",
            link.members()
        );
    }
    let interval = Duration::from_millis(a.interval_ms);
    let mut next = Instant::now();
    let mut sent = 0usize;
    let mut done_at: Option<Instant> = None;
    let mut last: Option<Status> = None;
    loop {
        let now = Instant::now();
        if sent < script.len() && now >= next {
            let s = script[sent];
            let time = start.elapsed().as_secs_f64();
            link.publish_sample(s.cell, s.score, time)?;
            let (x, y) = map.cell_centre(s.cell);
            link.publish_pose(s.cell, [x, y, 0.0], time)?;
            sent += 1;
            next = now + interval;
        }
        if sent == script.len() && done_at.is_none() {
            done_at = Some(now);
        }
        let _ = link.receive();
        let current = status("status", link, &link.sampled_set());
        if last.as_ref() != Some(&current) {
            print_json(&current)?;
            last = Some(current);
        }
        if done_at.is_some_and(|t| t.elapsed().as_secs_f64() >= a.linger) {
            break;
        }
        // Wake on the next change, or when the next sample is due.
        let wait = if sent < script.len() {
            next.saturating_duration_since(Instant::now())
        } else {
            Duration::from_millis(50)
        };
        let (members, count) = (link.members().len(), link.sampled_set().sample_count());
        link.wait_until(wait, |v| {
            v.members.len() != members || v.set.sample_count() != count
        });
    }
    Ok(())
}

/// The set a member holds, one sample a row.
fn write_set_csv(path: &Path, set: &SampledSet) -> anyhow::Result<()> {
    let mut csv = String::from("robot,epoch,seq,row,col,score,time\n");
    for (robot, s) in set.samples() {
        csv.push_str(&format!(
            "{robot},{},{},{},{},{},{}\n",
            s.epoch, s.seq, s.cell.row, s.cell.col, s.score, s.time
        ));
    }
    std::fs::write(path, csv).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn script_errors_name_the_line() {
        let map = load_map("paper-1").unwrap();
        let dir = std::env::temp_dir().join(format!("auditrl-script-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("s.csv");
        std::fs::write(&p, "# row,col,score\n1,1,0.5\n\n1,2,0.25 # ok\n").unwrap();
        let s = read_script(&p, &map).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s[1].cell, Cell::new(1, 2));
        for (text, want) in [
            ("1,1,0.5\n1,1\n", "s.csv:2: expected row,col,score"),
            ("1,x,0.5\n", "s.csv:1: col"),
            ("1,1,1.5\n", "s.csv:1: score 1.5 outside"),
            ("0,0,0.5\n", "s.csv:1: cell (0, 0) is not a free cell"),
            ("9,1,0.5\n", "s.csv:1: cell (9, 1) is not a free cell"),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = format!("{:#}", read_script(&p, &map).unwrap_err());
            assert!(e.contains(want), "{e}");
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}
