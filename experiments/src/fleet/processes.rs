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

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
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
use crate::fleet::mission::{assemble, default_budget, MissionReport, Outcomes, RobotReport};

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
    let exe = std::env::current_exe().context("finding the auditrl binary")?;
    let env_cfg = o
        .controller
        .build(&map, 0, n, share)?
        .mission_env(&auditrl_env::EnvConfig::default());
    let starts = fleet_starts(&map, n)?;
    let dirty: BTreeSet<Cell> = map.dirty_cells(env_cfg.sensor.dirty_threshold).collect();
    let base = free_port()?;
    let fleet = |i: usize| {
        if share {
            format!("procs-{base}")
        } else {
            format!("procs-{base}-alone-{i}")
        }
    };
    let (tx, rx) = mpsc::channel();
    let mut procs: Vec<Option<Spawned>> = Vec::new();
    for i in 0..n {
        let connect: Vec<u16> = if share {
            procs.iter().flatten().map(|p| p.port).collect()
        } else {
            Vec::new()
        };
        let waits = if share { n } else { 1 };
        procs.push(Some(spawn(
            &exe,
            o,
            &fleet(i),
            spec,
            i as RobotId,
            waits,
            &connect,
            &[],
            &tx,
        )?));
    }
    let mut seen: Vec<Seen> = (0..n)
        .map(|_| Seen {
            steps: Vec::new(),
            done: None,
            traffic_before: (0, 0),
            lost_at: None,
        })
        .collect();
    let mut running = n;
    let mut closed: BTreeSet<RobotId> = BTreeSet::new();
    let mut killed: Option<(RobotId, f64)> = None;
    let mut restarted = false;
    let mut notes: Vec<String> = Vec::new();
    let mut lost: Vec<(RobotId, f64, Vec<RobotId>)> = Vec::new();
    // Who first saw the killed robot gone, how long after the kill (wall),
    // and the members it saw.
    let mut seen_leaving: Option<(RobotId, Duration, Vec<RobotId>)> = None;
    let mut killed_wall: Option<Instant> = None;
    // Steps the killed robot had reported when it was killed.
    let mut killed_steps = 0;
    let began = Instant::now();
    // The latest mission time any robot reported.
    let mut now = 0.0f64;
    while running > 0 {
        if began.elapsed() > o.wall_limit {
            for p in procs.iter_mut().flatten() {
                let _ = p.child.kill();
            }
            bail!(
                "the mission of {n} robot processes on {} took more than {:.0} s",
                map.name,
                o.wall_limit.as_secs_f64()
            );
        }
        let Ok((r, line)) = rx.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        let ri = r as usize;
        match line {
            Line::Step(s) => {
                now = now.max(s.time);
                if let (Some((k, _)), Some(w), true) = (killed, killed_wall, share) {
                    if seen_leaving.is_none() && r != k && !s.members.contains(&k) {
                        seen_leaving = Some((r, w.elapsed(), s.members.clone()));
                    }
                }
                // The step starts when the previous one ended.
                let started = seen[ri].steps.last().map_or(0.0, |p| p.time);
                seen[ri].steps.push(*s);
                if let Some((k, at)) = o.kill {
                    if k == r && killed.is_none() && started >= at {
                        if let Some(p) = procs[ri].as_mut() {
                            let _ = p.child.kill(); // SIGKILL, as a crash would
                            let _ = p.child.wait();
                        }
                        // Its line comes after it published the step's pose
                        // and sample, so it dies as that step ends; whether
                        // the sample reached the fleet is settled with the
                        // survivors' sets at the end (`settle_killed`).
                        let last = seen[ri].steps.last().expect("pushed above");
                        let (t, messages, bytes) = (last.time, last.messages, last.bytes);
                        seen[ri].traffic_before.0 += messages;
                        seen[ri].traffic_before.1 += bytes;
                        seen[ri].lost_at = Some(t);
                        killed_steps = seen[ri].steps.len();
                        killed = Some((r, t));
                        killed_wall = Some(Instant::now());
                        tracing::warn!(robot = r, at = t, "robot process killed");
                    }
                }
            }
            Line::Done(d) => {
                seen[ri].traffic_before.0 += d.messages;
                seen[ri].traffic_before.1 += d.bytes;
                seen[ri].done = Some(d);
            }
            Line::Synced(s) => {
                if restarted && killed.is_some_and(|(k, _)| k == r) {
                    // What its fleet had published: everyone's, or (not
                    // shared) its own.
                    let published: usize = seen
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| share || *i == ri)
                        .flat_map(|(_, x)| x.steps.iter())
                        .filter(|x| x.record.score.is_some())
                        .count();
                    notes.push(format!(
                        "robot {r} restarted at {now:.0} s under the same id: it recovered {} samples of its fleet's set ({published} published by then), members {:?}",
                        s.samples, s.members
                    ));
                }
            }
            Line::Closed => {
                running -= 1;
                closed.insert(r);
            }
        }
        // Restart the killed robot once the others' clocks are far enough.
        if let (Some((k, at)), Some(after), false) = (killed, o.restart_after, restarted) {
            if now >= at + after || running == 0 {
                let ki = k as usize;
                let last_cell = seen[ki].steps.last().map_or(starts[ki], |s| s.record.cell);
                let used = seen[ki].steps.len() as u32;
                let budget = o.budget.unwrap_or_else(|| default_budget(&map));
                // Join the robots still up, and wait to see them all.
                let connect: Vec<u16> = if share {
                    procs
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| *i != ki && !closed.contains(&(*i as RobotId)))
                        .filter_map(|(_, p)| p.as_ref().map(|p| p.port))
                        .collect()
                } else {
                    Vec::new()
                };
                let waits = connect.len() + 1;
                let extra = vec![
                    "--start".to_string(),
                    format!("{},{}", last_cell.row, last_cell.col),
                    "--clock-offset".to_string(),
                    now.to_string(),
                    "--budget".to_string(),
                    budget.saturating_sub(used).to_string(),
                ];
                let mut o2 = o.clone();
                o2.budget = None; // the remaining budget is in `extra`
                procs[ki] = Some(spawn(
                    &exe,
                    &o2,
                    &fleet(ki),
                    spec,
                    k,
                    waits,
                    &connect,
                    &extra,
                    &tx,
                )?);
                running += 1;
                restarted = true;
            }
        }
    }
    for p in procs.iter_mut().flatten() {
        let _ = p.child.wait();
    }
    if let (Some((k, _)), true) = (killed, share) {
        notes.push(settle_killed(&mut seen, k, killed_steps));
    }
    if let Some((k, at)) = killed {
        match seen_leaving {
            Some((by, wall, members)) => {
                notes.insert(
                    0,
                    format!(
                        "robot {k}'s process was killed at {at:.0} s; robot {by}'s next step, {:.0} ms (wall) later, saw it gone",
                        wall.as_secs_f64() * 1e3
                    ),
                );
                lost.push((k, at, members));
            }
            None => {
                notes.insert(0, format!("robot {k}'s process was killed at {at:.0} s"));
                lost.push((k, at, Vec::new()));
            }
        }
    }

    // The write-up, as for an in-process mission.
    let mut samples: Vec<(f64, Cell)> = Vec::new();
    let mut per_robot = Vec::new();
    for (i, s) in seen.iter().enumerate() {
        let mut trial = Trial::starting_at(&map, &env_cfg, starts[i]);
        for st in &s.steps {
            trial.push_record(&st.record, st.truly_dirty);
            if st.record.score.is_some() {
                samples.push((st.time, st.record.cell));
            }
        }
        let (mut messages, mut bytes) = s.traffic_before;
        if s.done.is_none() && s.lost_at.is_none() {
            // Neither done nor killed: its last step line has its traffic.
            if let Some(last) = s.steps.last() {
                messages += last.messages;
                bytes += last.bytes;
            }
        }
        per_robot.push(RobotReport {
            robot: i as RobotId,
            steps: s.steps.len() as u32,
            vetoed_samples: s.steps.iter().filter(|x| x.vetoed).count(),
            heard_samples: s.steps.last().map_or(0, |x| x.heard),
            end_time: s.steps.last().map_or(0.0, |x| x.time),
            lost_at: s.lost_at,
            messages_sent: messages,
            bytes_sent: bytes,
            payloads_dropped: s.done.as_ref().map_or(0, |d| d.drops),
            trial,
        });
    }
    samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut first: BTreeMap<Cell, f64> = BTreeMap::new();
    let mut duplicates = 0;
    for &(t, c) in &samples {
        if first.insert(c, t).is_some() {
            duplicates += 1;
        }
    }
    let reasons: BTreeSet<String> = seen
        .iter()
        .filter_map(|s| s.done.as_ref().map(|d| d.reason.clone()))
        .collect();
    let mut end_reason = reasons.into_iter().collect::<Vec<_>>().join("; ");
    for note in &notes {
        end_reason.push_str("; ");
        end_reason.push_str(note);
    }
    let end_time = samples
        .iter()
        .map(|s| s.0)
        .chain(per_robot.iter().map(|r| r.end_time))
        .fold(0.0, f64::max);
    Ok(assemble(
        Outcomes {
            map: map.name.clone(),
            controller: o.controller.label(),
            share,
            budget: o.budget.unwrap_or_else(|| default_budget(&map)),
            time_budget: o.time_budget,
            dirty: &dirty,
            samples,
            duplicates,
            end_time,
            end_reason,
            lost,
        },
        per_robot,
    ))
}
