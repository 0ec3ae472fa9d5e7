//! End-to-end: a fleet policy trained with `train --robots 3`, then
//! `auditrl fleet` missions over Zenoh on loopback, with and without
//! sharing, and with a robot lost mid-mission.

use std::path::Path;
use std::sync::Arc;

use auditrl_agents::evaluation::EvalMode;
use auditrl_env::{Cell, EnvConfig, GridMap};
use auditrl_experiments::fleet::audit_robot::AuditRobot;
use auditrl_experiments::fleet::controller::ControllerSpec;
use serde_json::Value;

mod common;
use common::{auditrl, scratch};

/// A two-row corridor: every robot has to pass the same cells, so robots
/// that do not share sample each other's cells.
fn corridor(dir: &Path) -> String {
    let p = dir.join("corridor.map");
    std::fs::write(&p, "#########\n#S.3.5.7#\n#..2.4.6#\n#########\n").unwrap();
    p.display().to_string()
}

/// A tiny policy trained in fleets of 3 robots on `map`.
fn train_fleet_policy(dir: &Path, map: &str) -> String {
    train_policy(dir, map, 3, &[])
}

/// A tiny policy trained on `map` with `robots` robots per env, then `extra`.
fn train_policy(dir: &Path, map: &str, robots: usize, extra: &[&str]) -> String {
    let run = dir.join("run").display().to_string();
    let robots = robots.to_string();
    let mut args = vec![
        "train",
        "--robots",
        &robots,
        "--maps",
        map,
        "--steps",
        "3072",
        "--out",
        &run,
        "--set",
        "network.hidden=[32, 32]",
        "--set",
        "num_envs=4",
        "--set",
        "num_steps=32",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    let (ok, _, err) = auditrl(&args);
    assert!(ok, "{err}");
    run
}

/// `auditrl fleet` with 3 robots on `map`, sampled actions, 30 steps each,
/// until all the dirt is found, then `extra`.
fn mission_args<'a>(run: &'a str, map: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "fleet",
        "--robots",
        "3",
        "--checkpoint",
        run,
        "--maps",
        map,
        "--sample",
        "--budget",
        "30",
        "--recall",
        "1.0",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    args
}

fn fleet(args: &[&str]) -> Vec<Value> {
    let (ok, out, err) = auditrl(args);
    assert!(ok, "{err}");
    assert!(out.contains("| duplicate samples |"), "{out}");
    let i = args.iter().position(|a| *a == "--out").unwrap();
    let json = std::fs::read_to_string(Path::new(args[i + 1]).join("fleet.json")).unwrap();
    serde_json::from_str::<Vec<Value>>(&json).unwrap()
}

/// The mission lost robot 1 (at 10 s or later) and the others saw members
/// [0, 2]; returns the `lost` entries.
fn assert_robot_1_lost_after_10_s(mission: &Value) -> &Vec<Value> {
    let lost = mission["lost"].as_array().unwrap();
    assert_eq!(lost.len(), 1, "{mission}");
    assert_eq!(lost[0][0], 1);
    assert!(lost[0][1].as_f64().unwrap() >= 10.0);
    assert_eq!(
        lost[0][2],
        serde_json::json!([0, 2]),
        "the others see it gone"
    );
    lost
}

#[test]
fn sharing_over_zenoh_leaves_no_duplicates_and_not_sharing_does() {
    let d = scratch("share");
    let map = corridor(&d);
    let run = train_fleet_policy(&d, &map);
    let out = d.join("missions").display().to_string();
    let args = mission_args(&run, &map, &out, &["--seed", "4"]);
    let runs = fleet(&args);
    assert_eq!(runs.len(), 2);
    let (shared, alone) = (&runs[0], &runs[1]);
    assert_eq!(shared["share"], true);
    assert_eq!(shared["duplicates"], 0, "{shared}");
    assert!(shared["samples"].as_u64().unwrap() > 0);
    assert!(shared["messages_sent"].as_u64().unwrap() > 0);
    assert_eq!(alone["share"], false);
    assert!(alone["duplicates"].as_u64().unwrap() > 0, "{alone}");
    assert_eq!(alone["messages_sent"], 0);
    assert_eq!(shared["per_robot"].as_array().unwrap().len(), 3);
    let dir = d.join("missions/corridor-robots3");
    assert!(dir.join("fleet.png").is_file());
    assert!(dir.join("trial-shared-robot2.csv").is_file());

    // Same seed, same numbers.
    let again = fleet(&args);
    assert_eq!(again, runs);
}

#[test]
fn a_lost_robot_is_reported_and_the_others_carry_on() {
    let d = scratch("lose");
    let map = corridor(&d);
    let run = train_fleet_policy(&d, &map);
    let out = d.join("missions").display().to_string();
    let runs = fleet(&mission_args(&run, &map, &out, &["--lose", "1@10"]));
    let shared = &runs[0];
    assert_robot_1_lost_after_10_s(shared);
    let robots = shared["per_robot"].as_array().unwrap();
    let steps = |r: usize| robots[r]["steps"].as_u64().unwrap();
    assert!(steps(1) < steps(0) && steps(1) < steps(2));
    assert!(robots[1]["lost_at"].is_number());
    assert_eq!(shared["duplicates"], 0);
    let md = std::fs::read_to_string(d.join("missions/fleet.md")).unwrap();
    assert!(md.contains("robot 1 lost"), "{md}");
}

#[test]
fn robot_processes_share_and_a_killed_robot_restarts_with_the_fleets_set() {
    // `fleet --processes`: each robot an `auditrl agent` process with its
    // own policy and Zenoh session, in scaled real time.
    let d = scratch("processes");
    let map = corridor(&d);
    let run = train_fleet_policy(&d, &map);
    let out = d.join("missions").display().to_string();
    let fast = ["--processes", "--speedup", "200", "--seed", "4"];
    let runs = fleet(&mission_args(&run, &map, &out, &fast));
    let (shared, alone) = (&runs[0], &runs[1]);
    assert_few_wall_clock_duplicates(shared, alone);
    for r in shared["per_robot"].as_array().unwrap() {
        assert!(r["steps"].as_u64().unwrap() > 0, "{r}");
    }

    // Kill robot 1's process at 10 s of its clock; restart it 20 s later.
    let mut args = fast.to_vec();
    args.extend(["--kill", "1@10", "--restart-after", "20"]);
    let runs = fleet(&mission_args(&run, &map, &out, &args));
    let shared = &runs[0];
    let lost = assert_robot_1_lost_after_10_s(shared);
    let ended = shared["end_reason"].as_str().unwrap();
    assert!(ended.contains("robot 1's process was killed"), "{ended}");
    // Its samples count as the survivors hold them: all it published but
    // those that died with it (a sample still in the process at the kill).
    let settled: Vec<u64> = ended
        .split("the fleet holds ")
        .nth(1)
        .unwrap_or_else(|| panic!("no settlement in {ended}"))
        .split(|c: char| !c.is_ascii_digit())
        .filter(|w| !w.is_empty())
        .take(2)
        .map(|n| n.parse().unwrap())
        .collect();
    let (held, published) = (settled[0], settled[1]);
    let lost_with_it = if held < published {
        assert!(
            ended.contains(&format!("({} lost with it)", published - held)),
            "{ended}"
        );
        published - held
    } else {
        0
    };
    assert!(held <= published && lost_with_it <= 1, "{ended}");
    // It came back under the same id holding the fleet's set.
    let recovered: u64 = ended
        .split("it recovered ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no restart in {ended}"));
    let robots = shared["per_robot"].as_array().unwrap();
    let lost_at = lost[0][1].as_f64().unwrap();
    let samples_before: usize = robots
        .iter()
        .flat_map(|r| r["trial"]["waypoints"].as_array().unwrap().iter())
        .filter(|w| w["score"].is_number())
        .count();
    assert!(
        recovered > 0 && recovered as usize <= samples_before,
        "{ended}"
    );
    // ...and went on after the restart.
    assert!(
        robots[1]["end_time"].as_f64().unwrap() > lost_at + 20.0,
        "{}",
        robots[1]
    );
    assert_few_wall_clock_duplicates(shared, &runs[1]);
}

/// Robot processes run on the wall clock, so two of them can step onto
/// one cell before either hears the other's sample: with sharing, a
/// duplicate is possible but rare (at most one in 20 samples, and far
/// fewer than without sharing). Zero is asserted only for the in-process
/// missions, which are deterministic.
fn assert_few_wall_clock_duplicates(shared: &Value, alone: &Value) {
    let n = |v: &Value, k: &str| v[k].as_u64().unwrap();
    assert!(n(shared, "samples") > 0, "{shared}");
    assert!(
        n(shared, "duplicates") <= (n(shared, "samples") / 20).max(1),
        "{shared}"
    );
    assert!(
        n(shared, "duplicates") < n(alone, "duplicates"),
        "shared {shared} alone {alone}"
    );
}

#[test]
fn a_separate_policy_per_robot_trains_and_drives_its_robot() {
    let d = scratch("separate");
    let map = corridor(&d);
    let run = train_policy(&d, &map, 3, &["--separate-policies"]);
    let latest = std::fs::read_to_string(Path::new(&run).join("checkpoints/latest")).unwrap();
    let ck = Path::new(&run).join("checkpoints").join(latest.trim());
    for f in [
        "model.safetensors",
        "model-robot1.safetensors",
        "model-robot2.safetensors",
    ] {
        assert!(ck.join(f).is_file(), "{f} missing");
    }
    let out = d.join("missions").display().to_string();
    let runs = fleet(&mission_args(&run, &map, &out, &["--seed", "4"]));
    assert_eq!(runs[0]["duplicates"], 0, "{}", runs[0]);
    assert_eq!(runs[0]["per_robot"].as_array().unwrap().len(), 3);
}

/// `auditrl fleet --baseline NAME` on the corridor, 3 robots, until all the
/// dirt is found or `time` mission seconds, then `extra`.
fn heuristic_args<'a>(
    name: &'a str,
    map: &'a str,
    out: &'a str,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec![
        "fleet",
        "--robots",
        "3",
        "--baseline",
        name,
        "--maps",
        map,
        "--recall",
        "1.0",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    args
}

#[test]
fn heuristic_fleets_share_over_zenoh_and_stop_at_the_time_budget() {
    let d = scratch("heuristic");
    let map = corridor(&d);
    let out = d.join("missions").display().to_string();
    for name in ["coverage", "wall-follow", "adaptive", "bayes", "random"] {
        let runs = fleet(&heuristic_args(name, &map, &out, &["--time-budget", "150"]));
        let (shared, alone) = (&runs[0], &runs[1]);
        assert_eq!(shared["controller"], name);
        assert_eq!(shared["duplicates"], 0, "{name}: {shared}");
        assert!(shared["messages_sent"].as_u64().unwrap() > 0);
        assert_eq!(alone["messages_sent"], 0);
        for r in [shared, alone] {
            assert_eq!(r["time_budget"], 150.0);
            for s in r["sample_times"].as_array().unwrap() {
                assert!(
                    s[0].as_f64().unwrap() <= 150.0,
                    "{name}: a sample after the budget"
                );
            }
            assert!(r["end_time"].as_f64().unwrap() <= 150.0, "{r}");
        }
        if name == "coverage" {
            // Alone, every robot sweeps the whole corridor.
            assert!(alone["duplicates"].as_u64().unwrap() > 0, "{alone}");
        }
    }
    // With sharing, the coverage fleet samples every cell once and finds
    // all the dirt sooner than one robot.
    let runs = fleet(&heuristic_args(
        "coverage",
        &map,
        &out,
        &["--robots", "1,3", "--no-share"],
    ));
    let (one, three) = (&runs[0], &runs[1]);
    assert_eq!(one["recall"], 1.0);
    let shared = fleet(&heuristic_args("coverage", &map, &out, &["--share-only"]));
    assert_eq!(shared.len(), 1, "--share-only runs the shared fleet only");
    assert_eq!(shared[0]["share"], true);
    assert_eq!(shared[0]["recall"], 1.0);
    assert!(
        shared[0]["end_time"].as_f64().unwrap() < one["end_time"].as_f64().unwrap(),
        "3 sharing {} vs 1 {}",
        shared[0]["end_time"],
        one["end_time"]
    );
    assert_eq!(three["recall"], 1.0);
}

#[test]
fn heuristic_robot_processes_share_their_samples() {
    let d = scratch("heuristic-processes");
    let map = corridor(&d);
    let out = d.join("missions").display().to_string();
    let fast = ["--processes", "--speedup", "200", "--no-share"];
    let alone = fleet(&heuristic_args("coverage", &map, &out, &fast));
    assert_eq!(alone[0]["controller"], "coverage");
    assert!(alone[0]["duplicates"].as_u64().unwrap() > 0, "{}", alone[0]);
    let shared = fleet(&heuristic_args("coverage", &map, &out, &fast[..3]));
    assert_few_wall_clock_duplicates(&shared[0], &alone[0]);
    // With a time budget only the clock ends a robot, in both runtimes.
    let timed = ["--share-only", "--time-budget", "300"];
    let in_process = fleet(&heuristic_args("coverage", &map, &out, &timed));
    let processes = fleet(&heuristic_args(
        "coverage",
        &map,
        &out,
        &[&timed[..], &fast[..3]].concat(),
    ));
    for m in [&in_process[0], &processes[0]] {
        assert_eq!(m["budget"], Value::Null, "{m}");
        assert_eq!(m["time_budget"], 300.0, "{m}");
    }
}

#[test]
fn fleet_flags_that_make_no_sense_are_refused_by_name() {
    let d = scratch("fleet-flags");
    let map = corridor(&d);
    let out = d.join("missions").display().to_string();
    for (extra, needle) in [
        (vec!["--baseline", "sweeper"], "coverage"),
        (vec!["--robots", "0"], "--robots 0"),
        (vec!["--recall", "1.5"], "--recall 1.5"),
        (vec!["--time-budget", "0"], "--time-budget 0"),
        (vec!["--time-budget=-3"], "--time-budget -3"),
        (vec!["--robots", "2", "--lose", "7@10"], "robots 0 to 1"),
        (vec!["--checkpoint", "x"], "cannot be used with"),
        (vec!["--no-share", "--share-only"], "cannot be used with"),
    ] {
        let mut args = vec!["fleet", "--maps", &map, "--out", &out];
        if extra[0] != "--baseline" {
            args.extend(["--baseline", "coverage"]);
        }
        args.extend_from_slice(&extra);
        let (ok, _, err) = auditrl(&args);
        assert!(!ok, "{extra:?} was taken");
        assert!(err.contains(needle), "{extra:?}: {err}");
    }
}

#[test]
fn a_target_waypoint_policy_trains_and_its_fleet_keeps_to_territories() {
    // A policy that chooses among target waypoints (every target action
    // walks to an unsampled cell and samples it): trained for a few
    // updates, it still samples one new cell per arrival, so a fleet of 3
    // sharing its samples finds all the dirt of the corridor with no
    // duplicate, each robot first in its own territory.
    let d = scratch("targets");
    let map = corridor(&d);
    let run = train_policy(
        &d,
        &map,
        1,
        &[
            "--set",
            "env.target_waypoints=true",
            "--set",
            "env.mask_actions=true",
            "--set",
            "env.action_set=\"compass\"",
        ],
    );
    let out = d.join("missions").display().to_string();
    let runs = fleet(&mission_args(&run, &map, &out, &["--seed", "2"]));
    let shared = &runs[0];
    assert_eq!(shared["duplicates"], 0, "{shared}");
    assert_eq!(shared["recall"], 1.0, "{shared}");
    // Each robot samples its own stretch of the corridor (territories by
    // path distance): the robots' mean sampled columns lie apart.
    let mut means: Vec<f64> = (0..3)
        .map(|r| {
            let csv = std::fs::read_to_string(d.join(format!(
                "missions/corridor-robots3/trial-shared-robot{r}.csv"
            )))
            .unwrap();
            let cols: Vec<f64> = csv
                .lines()
                .skip(1)
                .map(|l| l.split(',').collect::<Vec<_>>())
                .filter(|f| f[5] == "Sample")
                .map(|f| f[2].parse().unwrap())
                .collect();
            cols.iter().sum::<f64>() / cols.len() as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    assert!(
        means[1] - means[0] >= 1.5 && means[2] - means[1] >= 1.5,
        "mean sampled columns {means:?}"
    );
    target_paths_give_way(&run, &map);
    refuses_an_env_without_targets(&run, &map);
}

/// The map and the controller of `run`, greedy with the loop guard, as the
/// study runs it.
fn greedy_robot_of(run: &str, map: &str) -> (Arc<GridMap>, ControllerSpec) {
    let grid = Arc::new(auditrl_env::catalog::load_map(map).unwrap());
    let mode = EvalMode::new(false, true);
    let spec = ControllerSpec::from_flags(Some(Path::new(run)), None, mode).unwrap();
    (grid, spec)
}

/// A target-waypoint policy in an env without target waypoints (other
/// actions, other inputs) is refused by the setting's name.
fn refuses_an_env_without_targets(run: &str, map: &str) {
    let (grid, spec) = greedy_robot_of(run, map);
    let controller = spec.build(&grid, 0, 1, false).unwrap();
    let env = EnvConfig {
        target_waypoints: false,
        ..controller.mission_env(&EnvConfig::default())
    };
    let err = AuditRobot::new(0, grid.clone(), env, controller, Cell::new(1, 1), 0)
        .err()
        .expect("refused");
    let msg = format!("{err:#}");
    assert!(
        msg.contains("target_waypoints") && msg.contains("trained with true"),
        "{msg}"
    );
}

/// A target's path ignores the other robots (as a heuristic's does), so it
/// gives way to them: with robots on both free neighbours of the start,
/// every target's first move is blocked, and the robot waits instead of
/// colliding, whatever the policy chose.
fn target_paths_give_way(run: &str, map: &str) {
    let (grid, spec) = greedy_robot_of(run, map);
    let blockers = [Cell::new(1, 2), Cell::new(2, 1)];
    for seed in 0..8 {
        let controller = spec.build(&grid, 0, 3, true).unwrap();
        let env = controller.mission_env(&EnvConfig::default());
        let mut robot =
            AuditRobot::new(0, grid.clone(), env, controller, Cell::new(1, 1), seed).unwrap();
        for _ in 0..5 {
            let step = robot.step(&blockers).unwrap();
            assert!(!step.info.collided, "seed {seed}: moved into a robot");
            assert_eq!(robot.env.position(), Cell::new(1, 1));
        }
    }
}
