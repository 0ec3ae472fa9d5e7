//! `auditrl fleet --processes`: a mission whose robots are N `auditrl agent
//! --checkpoint` (or `--baseline`) processes (see `member.rs`), each with
//! its own Zenoh session, controller and clock, in scaled real time. The parent only starts
//! them, reads their step lines, injects the fault (kill one robot's
//! process, and restart it under the same id) and writes the mission up
//! with the same totals as an in-process mission.
//!
//! Unlike the discrete-event mission, a run depends on the network's and
//! the scheduler's timing (who hears what before deciding), so two runs
//! with the same seed can differ; the in-process mission is the
//! reproducible one.

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use auditrl_comms::zenoh_link::{free_port, loopback_endpoint};
use auditrl_comms::RobotId;
use auditrl_env::{fleet_starts, Cell, GridMap, Trial};
use serde_json::Value;

use crate::fleet::controller::ControllerSpec;
use crate::fleet::member::{DoneLine, StepLine, SyncedLine};
use crate::fleet::mission::{assemble, step_budget, MissionReport, Outcomes, RobotReport};

#[derive(Debug, Clone)]
pub struct ProcessOptions {
    /// What drives every robot (how a policy acts is `sample_actions`).
    pub controller: ControllerSpec,
    /// Mission seconds per wall second.
    pub speedup: f64,
    pub recall: f64,
    pub budget: Option<u32>,
    /// Mission seconds per robot.
    pub time_budget: Option<f64>,
    pub seed: u64,
    pub sample_actions: bool,
    /// Kill this robot's process (SIGKILL) as the first step it starts at
    /// T seconds or later ends (after it published that step).
    pub kill: Option<(RobotId, f64)>,
    /// Restart the killed robot this many mission seconds later.
    pub restart_after: Option<f64>,
    /// Give up on a mission after this long (wall).
    pub wall_limit: Duration,
}

enum Line {
    Step(Box<StepLine>),
    Done(DoneLine),
    Synced(SyncedLine),
    /// The process's stdout closed (it exited or was killed).
    Closed,
}

/// Everything the parent learnt of one robot, over its incarnations.
#[derive(Default)]
struct Seen {
    steps: Vec<StepLine>,
    done: Option<DoneLine>,
    /// Traffic of incarnations that are over.
    traffic_before: (u64, u64),
    lost_at: Option<f64>,
}

/// The killed robot's samples as the fleet holds them: a sample published
/// just before the kill may not have left the process. The survivors say,
/// when done, how many samples of each (robot, epoch) they hold; samples of
/// the killed incarnation no one holds are dropped from its steps (with
/// their steps: the robot died in them), so the totals count what the
/// fleet has. Returns the note for the write-up.
fn settle_killed(seen: &mut [Seen], k: RobotId, killed_steps: usize) -> String {
    let ki = k as usize;
    let epoch = seen[ki].steps[..killed_steps]
        .iter()
        .find_map(|s| s.sample_id.map(|(e, _)| e));
    let published = seen[ki].steps[..killed_steps]
        .iter()
        .filter(|s| s.sample_id.is_some())
        .count();
    let Some(epoch) = epoch else {
        return format!("robot {k} had published no sample when it was killed");
    };
    let done: Vec<&DoneLine> = seen.iter().filter_map(|s| s.done.as_ref()).collect();
    if done.is_empty() {
        return format!("no robot outlived robot {k} to say what the fleet holds");
    }
    let held = done
        .iter()
        .flat_map(|d| d.held.iter())
        .filter(|&&(r, e, _)| r == k && e == epoch)
        .map(|&(_, _, n)| n)
        .max()
        .unwrap_or(0);
    let unheld = |s: &StepLine| s.sample_id.is_some_and(|(_, seq)| seq >= held);
    let before = seen[ki].steps.len();
    // Only the killed incarnation's steps; a restarted one's follow them.
    let restarted = seen[ki].steps.split_off(killed_steps);
    seen[ki].steps.retain(|s| !unheld(s));
    seen[ki].steps.extend(restarted);
    format!(
        "the fleet holds {held} of the {published} samples robot {k} published before it was killed{}",
        match before - seen[ki].steps.len() {
            0 => String::new(),
            n => format!(" ({n} lost with it)"),
        }
    )
}

struct Spawned {
    child: Child,
    port: u16,
}

#[allow(clippy::too_many_arguments)]
fn spawn(
    exe: &std::path::Path,
    o: &ProcessOptions,
    fleet: &str,
    spec: &str,
    id: RobotId,
    wait_members: usize,
    connect: &[u16],
    extra: &[String],
    tx: &mpsc::Sender<(RobotId, Line)>,
) -> anyhow::Result<Spawned> {
    let port = free_port()?;
    let mut cmd = Command::new(exe);
    cmd.args(["agent", "--fleet", fleet, "--map", spec])
        .args(["--id", &id.to_string()])
        .args(["--wait-members", &wait_members.to_string()])
        .args(["--linger", "3"])
        .args(["--speedup", &o.speedup.to_string()])
        .args(["--recall", &o.recall.to_string()])
        .args(["--seed", &o.seed.to_string()])
        .args(["--listen", &loopback_endpoint(port)])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    match &o.controller {
        ControllerSpec::Learned { checkpoint, .. } => cmd.arg("--checkpoint").arg(checkpoint),
        ControllerSpec::Heuristic(b) => cmd.args(["--baseline", &b.name()]),
    };
    if let Some(b) = o.budget {
        cmd.args(["--budget", &b.to_string()]);
    }
    if let Some(t) = o.time_budget {
        cmd.args(["--time-budget", &t.to_string()]);
    }
    if o.sample_actions {
        cmd.arg("--sample-actions");
    }
    for &p in connect {
        cmd.args(["--connect", &loopback_endpoint(p)]);
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("starting robot {id}'s agent process"))?;
    let stdout = child.stdout.take().context("agent stdout")?;
    let tx = tx.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let Ok(v) = serde_json::from_str::<Value>(&line) else {
                continue;
            };
            let parsed = match v["event"].as_str() {
                Some("step") => serde_json::from_value(v)
                    .ok()
                    .map(|s| Line::Step(Box::new(s))),
                Some("done") => serde_json::from_value(v).ok().map(Line::Done),
                Some("synced") => serde_json::from_value(v).ok().map(Line::Synced),
                _ => None,
            };
            if let Some(l) = parsed {
                if tx.send((id, l)).is_err() {
                    return;
                }
            }
        }
        let _ = tx.send((id, Line::Closed));
    });
    Ok(Spawned { child, port })
}

/// One mission of `n` robot processes on `map` (loaded from `spec`).
pub fn run_processes(
    map: Arc<GridMap>,
    spec: &str,
    n: usize,
    share: bool,
    o: &ProcessOptions,
) -> anyhow::Result<MissionReport> {
    let env_cfg = o
        .controller
        .build(&map, 0, n, share)?
        .mission_env(&auditrl_env::EnvConfig::default());
    let starts = fleet_starts(&map, n)?;
    let dirty: BTreeSet<Cell> = map.dirty_cells(env_cfg.sensor.dirty_threshold).collect();
    let (tx, rx) = mpsc::channel();
    let mut sup = Supervisor::start(&map, spec, n, share, o, &starts, tx)?;
    let began = Instant::now();
    while sup.running > 0 {
        if began.elapsed() > o.wall_limit {
            sup.kill_all();
            bail!(
                "the mission of {n} robot processes on {} took more than {:.0} s",
                map.name,
                o.wall_limit.as_secs_f64()
            );
        }
        let Ok((r, line)) = rx.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        sup.on_line(r, line);
        sup.restart_if_due()?;
    }
    let (seen, notes, lost) = sup.finish();
    Ok(write_up(
        &map, &env_cfg, &starts, &seen, &notes, lost, &dirty, share, o,
    ))
}

/// The fault injected into a mission (kill one robot, maybe restart it),
/// as it unfolded.
#[derive(Default)]
struct Fault {
    /// The killed robot and the mission time of its last step.
    killed: Option<(RobotId, f64)>,
    /// When it was killed (wall).
    killed_wall: Option<Instant>,
    /// Steps the killed robot had reported when it was killed.
    killed_steps: usize,
    restarted: bool,
    /// Who first saw the killed robot gone, how long after the kill (wall),
    /// and the members it saw.
    seen_leaving: Option<(RobotId, Duration, Vec<RobotId>)>,
}

/// The parent's side of a running mission: the robots' processes, what
/// each has reported, and the fault.
struct Supervisor<'a> {
    o: &'a ProcessOptions,
    exe: PathBuf,
    map: &'a GridMap,
    spec: &'a str,
    starts: &'a [Cell],
    share: bool,
    /// Names the mission's fleets apart from any other on this machine.
    base: u16,
    tx: mpsc::Sender<(RobotId, Line)>,
    procs: Vec<Option<Spawned>>,
    seen: Vec<Seen>,
    running: usize,
    closed: BTreeSet<RobotId>,
    fault: Fault,
    notes: Vec<String>,
    /// The latest mission time any robot reported.
    now: f64,
}

impl<'a> Supervisor<'a> {
    /// Starts the `n` robots; with sharing, each connects to those before
    /// it and waits to see all `n`.
    fn start(
        map: &'a GridMap,
        spec: &'a str,
        n: usize,
        share: bool,
        o: &'a ProcessOptions,
        starts: &'a [Cell],
        tx: mpsc::Sender<(RobotId, Line)>,
    ) -> anyhow::Result<Self> {
        let mut sup = Self {
            o,
            exe: std::env::current_exe().context("finding the auditrl binary")?,
            map,
            spec,
            starts,
            share,
            base: free_port()?,
            tx,
            procs: Vec::new(),
            seen: (0..n).map(|_| Seen::default()).collect(),
            running: n,
            closed: BTreeSet::new(),
            fault: Fault::default(),
            notes: Vec::new(),
            now: 0.0,
        };
        for i in 0..n {
            let connect: Vec<u16> = if share {
                sup.procs.iter().flatten().map(|p| p.port).collect()
            } else {
                Vec::new()
            };
            let waits = if share { n } else { 1 };
            let p = sup.spawn(i, waits, &connect, &[], o)?;
            sup.procs.push(Some(p));
        }
        Ok(sup)
    }

    fn spawn(
        &self,
        i: usize,
        waits: usize,
        connect: &[u16],
        extra: &[String],
        o: &ProcessOptions,
    ) -> anyhow::Result<Spawned> {
        let fleet = if self.share {
            format!("procs-{}", self.base)
        } else {
            format!("procs-{}-alone-{i}", self.base)
        };
        let id = i as RobotId;
        spawn(
            &self.exe, o, &fleet, self.spec, id, waits, connect, extra, &self.tx,
        )
    }

    fn on_line(&mut self, r: RobotId, line: Line) {
        let ri = r as usize;
        match line {
            Line::Step(s) => self.on_step(r, *s),
            Line::Done(d) => {
                self.seen[ri].traffic_before.0 += d.messages;
                self.seen[ri].traffic_before.1 += d.bytes;
                self.seen[ri].done = Some(d);
            }
            Line::Synced(s) => self.on_synced(r, &s),
            Line::Closed => {
                self.running -= 1;
                self.closed.insert(r);
            }
        }
    }

    fn on_step(&mut self, r: RobotId, s: StepLine) {
        let ri = r as usize;
        self.now = self.now.max(s.time);
        if let (Some((k, _)), Some(w), true) =
            (self.fault.killed, self.fault.killed_wall, self.share)
        {
            if self.fault.seen_leaving.is_none() && r != k && !s.members.contains(&k) {
                self.fault.seen_leaving = Some((r, w.elapsed(), s.members.clone()));
            }
        }
        // The step starts when the previous one ended.
        let started = self.seen[ri].steps.last().map_or(0.0, |p| p.time);
        self.seen[ri].steps.push(s);
        if let Some((k, at)) = self.o.kill {
            if k == r && self.fault.killed.is_none() && started >= at {
                self.kill(r);
            }
        }
    }

    /// Kills robot `r`'s process (SIGKILL, as a crash would). Its line
    /// comes after it published the step's pose and sample, so it dies as
    /// that step ends; whether the sample reached the fleet is settled with
    /// the survivors' sets at the end (`settle_killed`).
    fn kill(&mut self, r: RobotId) {
        let ri = r as usize;
        if let Some(p) = self.procs[ri].as_mut() {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
        let seen = &mut self.seen[ri];
        let last = seen.steps.last().expect("called after a step");
        let (t, messages, bytes) = (last.time, last.messages, last.bytes);
        seen.traffic_before.0 += messages;
        seen.traffic_before.1 += bytes;
        seen.lost_at = Some(t);
        self.fault.killed_steps = seen.steps.len();
        self.fault.killed = Some((r, t));
        self.fault.killed_wall = Some(Instant::now());
        tracing::warn!(robot = r, at = t, "robot process killed");
    }

    fn on_synced(&mut self, r: RobotId, s: &SyncedLine) {
        if !(self.fault.restarted && self.fault.killed.is_some_and(|(k, _)| k == r)) {
            return;
        }
        // What its fleet had published: everyone's, or (not shared) its own.
        let published: usize = (self.seen.iter().enumerate())
            .filter(|(i, _)| self.share || *i == r as usize)
            .flat_map(|(_, x)| x.steps.iter())
            .filter(|x| x.record.score.is_some())
            .count();
        self.notes.push(format!(
            "robot {r} restarted at {:.0} s under the same id: it recovered {} samples of its fleet's set ({published} published by then), members {:?}",
            self.now, s.samples, s.members
        ));
    }

    /// Restarts the killed robot once the others' clocks are far enough,
    /// where it stood, with the clock and the budget it had left.
    fn restart_if_due(&mut self) -> anyhow::Result<()> {
        let (Some((k, at)), Some(after), false) = (
            self.fault.killed,
            self.o.restart_after,
            self.fault.restarted,
        ) else {
            return Ok(());
        };
        if self.now < at + after && self.running > 0 {
            return Ok(());
        }
        let ki = k as usize;
        let last_cell = self.seen[ki]
            .steps
            .last()
            .map_or(self.starts[ki], |s| s.record.cell);
        let used = self.seen[ki].steps.len() as u32;
        let budget = step_budget(self.o.budget, self.o.time_budget, self.map);
        // Join the robots still up, and wait to see them all.
        let connect: Vec<u16> = if self.share {
            (self.procs.iter().enumerate())
                .filter(|(i, _)| *i != ki && !self.closed.contains(&(*i as RobotId)))
                .filter_map(|(_, p)| p.as_ref().map(|p| p.port))
                .collect()
        } else {
            Vec::new()
        };
        let extra = resume_args(last_cell, self.now, budget, used);
        let mut o2 = self.o.clone();
        o2.budget = None; // the remaining budget is in `extra`
        self.procs[ki] = Some(self.spawn(ki, connect.len() + 1, &connect, &extra, &o2)?);
        self.running += 1;
        self.fault.restarted = true;
        Ok(())
    }

    fn kill_all(&mut self) {
        for p in self.procs.iter_mut().flatten() {
            let _ = p.child.kill();
        }
    }

    /// Waits for every process, settles what the fleet kept of the killed
    /// robot, and returns what each robot reported, the write-up's notes
    /// and the robots lost (robot, time, the members who saw it go).
    fn finish(mut self) -> (Vec<Seen>, Vec<String>, Vec<Lost>) {
        for p in self.procs.iter_mut().flatten() {
            let _ = p.child.wait();
        }
        let mut lost = Vec::new();
        let Some((k, at)) = self.fault.killed else {
            return (self.seen, self.notes, lost);
        };
        if self.share {
            let note = settle_killed(&mut self.seen, k, self.fault.killed_steps);
            self.notes.push(note);
        }
        let first = match self.fault.seen_leaving {
            Some((by, wall, members)) => {
                lost.push((k, at, members));
                format!(
                    "robot {k}'s process was killed at {at:.0} s; robot {by}'s next step, {:.0} ms (wall) later, saw it gone",
                    wall.as_secs_f64() * 1e3
                )
            }
            None => {
                lost.push((k, at, Vec::new()));
                format!("robot {k}'s process was killed at {at:.0} s")
            }
        };
        self.notes.insert(0, first);
        (self.seen, self.notes, lost)
    }
}

/// A robot lost in a mission: its id, when, and the members that saw it go.
type Lost = (RobotId, f64, Vec<RobotId>);

/// The flags that resume a restarted robot where it stood: its cell, its
/// clock and the steps it has left, if steps end it (with a time budget
/// only the clock does, as in an in-process mission).
fn resume_args(cell: Cell, now: f64, budget: Option<u32>, used: u32) -> Vec<String> {
    let mut args = vec![
        "--start".to_string(),
        format!("{},{}", cell.row, cell.col),
        "--clock-offset".to_string(),
        now.to_string(),
    ];
    if let Some(b) = budget {
        args.extend(["--budget".to_string(), b.saturating_sub(used).to_string()]);
    }
    args
}

/// The write-up, as for an in-process mission.
#[allow(clippy::too_many_arguments)]
fn write_up(
    map: &GridMap,
    env_cfg: &auditrl_env::EnvConfig,
    starts: &[Cell],
    seen: &[Seen],
    notes: &[String],
    lost: Vec<Lost>,
    dirty: &BTreeSet<Cell>,
    share: bool,
    o: &ProcessOptions,
) -> MissionReport {
    let mut samples: Vec<(f64, Cell)> = Vec::new();
    let mut per_robot = Vec::new();
    for (i, s) in seen.iter().enumerate() {
        let mut trial = Trial::starting_at(map, env_cfg, starts[i]);
        for st in &s.steps {
            trial.push_record(&st.record, st.truly_dirty);
            if st.record.score.is_some() {
                samples.push((st.time, st.record.cell));
            }
        }
        per_robot.push(robot_report(i as RobotId, s, trial));
    }
    let reasons: BTreeSet<String> = seen
        .iter()
        .filter_map(|s| s.done.as_ref().map(|d| d.reason.clone()))
        .collect();
    let mut end_reason = reasons.into_iter().collect::<Vec<_>>().join("; ");
    for note in notes {
        end_reason.push_str("; ");
        end_reason.push_str(note);
    }
    let end_time = samples
        .iter()
        .map(|s| s.0)
        .chain(per_robot.iter().map(|r| r.end_time))
        .fold(0.0, f64::max);
    assemble(
        Outcomes {
            map: map.name.clone(),
            controller: o.controller.label(),
            share,
            budget: step_budget(o.budget, o.time_budget, map),
            time_budget: o.time_budget,
            dirty,
            samples,
            end_time,
            end_reason,
            lost,
        },
        per_robot,
    )
}

fn robot_report(robot: RobotId, s: &Seen, trial: Trial) -> RobotReport {
    let (mut messages, mut bytes) = s.traffic_before;
    if s.done.is_none() && s.lost_at.is_none() {
        // Neither done nor killed: its last step line has its traffic.
        if let Some(last) = s.steps.last() {
            messages += last.messages;
            bytes += last.bytes;
        }
    }
    RobotReport {
        robot,
        steps: s.steps.len() as u32,
        vetoed_samples: s.steps.iter().filter(|x| x.vetoed).count(),
        heard_samples: s.steps.last().map_or(0, |x| x.heard),
        end_time: s.steps.last().map_or(0.0, |x| x.time),
        lost_at: s.lost_at,
        messages_sent: messages,
        bytes_sent: bytes,
        payloads_dropped: s.done.as_ref().map_or(0, |d| d.drops),
        trial,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restarted_robot_keeps_the_steps_it_had_left_and_no_step_limit_with_a_time_budget() {
        let cell = Cell::new(2, 5);
        let with_steps = resume_args(cell, 47.5, Some(28), 6);
        assert_eq!(
            with_steps,
            ["--start", "2,5", "--clock-offset", "47.5", "--budget", "22"]
        );
        let map = GridMap::parse("t", "#####\n#S..#\n#####\n").unwrap();
        let timed = resume_args(cell, 47.5, step_budget(None, Some(300.0), &map), 6);
        assert_eq!(timed, ["--start", "2,5", "--clock-offset", "47.5"]);
    }
}
