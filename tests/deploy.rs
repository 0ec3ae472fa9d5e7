//! Deployment end to end: `auditrl deploy` drives `auditrl sim-robot` over
//! Zenoh on loopback (two processes), on the example SLAM map and on small
//! grid maps; in the robot protocol's JSON and in ROS 2 mode; and with the
//! robot's faults (it stops answering, goals fail, garbage payloads).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;

use common::{auditrl, scratch};
use serde_json::Value;

const OFFICE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/env/maps/ros/office.yaml");

/// A port to listen on (below the ephemeral range: see comms' free_port).
fn free_port() -> u16 {
    auditrl_comms::zenoh_link::free_port().unwrap()
}

/// A tiny policy for `map` (compass moves, global observation), trained once
/// per map for this test binary.
fn policy(map: &str) -> PathBuf {
    static RUNS: OnceLock<std::sync::Mutex<Vec<(String, PathBuf)>>> = OnceLock::new();
    let runs = RUNS.get_or_init(Default::default);
    let mut runs = runs.lock().unwrap();
    if let Some((_, p)) = runs.iter().find(|(m, _)| m == map) {
        return p.clone();
    }
    // Kept for every test of this binary, so not a scratch folder (removed
    // on drop): in the target folder, under a fixed name trained again
    // each run, so runs do not pile up.
    let run = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("deploy-policy-{}", runs.len()));
    let _ = std::fs::remove_dir_all(&run);
    train(map, &run, &[]);
    runs.push((map.to_string(), run.clone()));
    run
}

/// Trains a tiny policy for `map` into `run`: 2,048 steps, compass moves,
/// and `--set` for each of `settings`.
fn train(map: &str, run: &Path, settings: &[&str]) {
    let mut args = vec!["train", "--maps", map, "--steps", "2048", "--seed", "1"];
    for s in std::iter::once("env.action_set=\"compass\"").chain(settings.iter().copied()) {
        args.extend(["--set", s]);
    }
    args.extend(["--out", run.to_str().unwrap(), "--quiet"]);
    let (ok, _, err) = auditrl(&args);
    assert!(ok, "{err}");
}

/// Starts `sim-robot` listening on a free port; returns it and the port
/// once it says it is ready.
fn sim_robot(map: &str, name: &str, extra: &[&str]) -> (Child, u16) {
    use std::io::{BufRead, BufReader};
    let port = free_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_auditrl"))
        .args(["sim-robot", "--map", map, "--robot", name])
        .args(["--speedup", "100", "--idle-exit", "20"])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(extra)
        .env("AUDITRL_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn sim-robot");
    let mut line = String::new();
    BufReader::new(child.stdout.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("ready"), "sim-robot said {line:?}");
    (child, port)
}

fn deploy(
    checkpoint: &Path,
    map: &str,
    name: &str,
    port: u16,
    out: &Path,
    extra: &[&str],
) -> (bool, String, String) {
    let mut args = vec![
        "deploy",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--map",
        map,
        "--robot",
        name,
        "--out",
        out.to_str().unwrap(),
    ];
    let connect = format!("tcp/127.0.0.1:{port}");
    args.extend(["--connect", &connect]);
    args.extend(extra);
    auditrl(&args)
}

fn report(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("deploy.json")).unwrap()).unwrap()
}

fn stop(mut c: Child) {
    let _ = c.kill();
    let _ = c.wait();
}

#[test]
fn deploy_drives_the_sim_robot_through_a_trial_on_the_example_slam_map() {
    let ckpt = policy(OFFICE);
    let dir = scratch("deploy-office");
    let (sim, port) = sim_robot(OFFICE, "beluga", &[]);
    let (ok, stdout, err) = deploy(&ckpt, OFFICE, "beluga", port, &dir, &[]);
    stop(sim);
    assert!(ok, "{err}");
    assert!(stdout.contains("decision accuracy"), "{stdout}");
    for f in [
        "deploy.md",
        "trial.csv",
        "deploy.json",
        "config.json",
        "trial.png",
        "hotspots.png",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let r = report(&dir);
    assert_eq!(r["complete"], true);
    let wps = r["waypoints"].as_array().unwrap();
    // The policy's episode: 35 steps or the reward cap.
    assert!(
        !wps.is_empty() && wps.len() <= 35,
        "{} waypoints",
        wps.len()
    );
    assert!(
        r["ended"].as_str().unwrap().contains("steps done")
            || r["ended"].as_str().unwrap().contains("reward cap")
    );
    assert_eq!(r["refused"], serde_json::json!({}));
    // Poses are in the map frame of office.yaml (origin -1, -2): every
    // waypoint lies inside the 6 m x 4 m map.
    for w in wps {
        let (x, y) = (
            w["pose"][0].as_f64().unwrap(),
            w["pose"][1].as_f64().unwrap(),
        );
        assert!((-1.0..5.0).contains(&x) && (-2.0..2.0).contains(&y), "{w}");
    }
    // Robot time: driving at 0.25 m/s plus 5 s per sample, at least.
    let samples = r["trial"]["samples"].as_u64().unwrap() as f64;
    let path = r["trial"]["path_length_m"].as_f64().unwrap();
    let t = r["robot_time_s"].as_f64().unwrap();
    assert!(
        t >= 5.0 * samples + path / 0.25 - 1.0,
        "robot time {t} for {samples} samples, {path} m"
    );
    let md = std::fs::read_to_string(dir.join("deploy.md")).unwrap();
    assert!(md.contains("| Waypoint | Location on map (m) | Decision | Score | Result | Goal |"));
}

#[test]
fn a_heuristic_drives_the_sim_robot_as_a_policy_does() {
    // The adaptive heuristic on a small room, 20 steps: every goal sent
    // and reached, samples taken, the report written as for a policy.
    let dir = scratch("deploy-heuristic");
    let map = dir.join("room.map");
    std::fs::write(&map, "#######\n#S..3.#\n#.....#\n#.7...#\n#######\n").unwrap();
    let map = map.to_str().unwrap();
    let (sim, port) = sim_robot(map, "h1", &[]);
    let connect = format!("tcp/127.0.0.1:{port}");
    let out = dir.join("out");
    let (ok, stdout, err) = auditrl(&[
        "deploy",
        "--baseline",
        "adaptive",
        "--map",
        map,
        "--robot",
        "h1",
        "--max-steps",
        "20",
        "--connect",
        &connect,
        "--out",
        out.to_str().unwrap(),
    ]);
    stop(sim);
    assert!(ok, "{err}");
    assert!(stdout.contains("decision accuracy"), "{stdout}");
    let r = report(&out);
    assert_eq!(r["complete"], true, "{r}");
    assert_eq!(r["waypoints"].as_array().unwrap().len(), 20);
    assert!(r["trial"]["samples"].as_u64().unwrap() > 0);
    assert_eq!(r["trial"]["collisions"].as_u64().unwrap_or(0), 0, "{r}");
    let md = std::fs::read_to_string(out.join("deploy.md")).unwrap();
    assert!(md.contains("heuristic adaptive"), "{md}");
    // A policy and a heuristic at once are refused.
    let (ok, _, err) = auditrl(&[
        "deploy",
        "--baseline",
        "coverage",
        "--checkpoint",
        "x",
        "--map",
        map,
        "--robot",
        "h1",
    ]);
    assert!(!ok && err.contains("cannot be used with"), "{err}");
}

#[test]
fn deploy_in_ros2_mode_speaks_goal_pose_and_amcl_pose() {
    let ckpt = policy(OFFICE);
    let dir = scratch("deploy-ros2");
    let ns = ["--ros2", "--namespace", "beluga"];
    let (sim, port) = sim_robot(OFFICE, "beluga", &ns);
    let (ok, _, err) = deploy(&ckpt, OFFICE, "beluga", port, &dir, &ns);
    stop(sim);
    assert!(ok, "{err}");
    let r = report(&dir);
    assert_eq!(r["complete"], true);
    assert_eq!(r["failed_goals"], 0);
    assert!(!r["waypoints"].as_array().unwrap().is_empty());
}

#[test]
fn a_robot_that_stops_answering_ends_deploy_with_a_partial_report() {
    let ckpt = policy(OFFICE);
    for ros2 in [false, true] {
        let dir = scratch(&format!("deploy-silent-{ros2}"));
        let mode: &[&str] = if ros2 { &["--ros2"] } else { &[] };
        let mut sim_args = vec!["--stop-after-goals", "4"];
        sim_args.extend(mode);
        let (sim, port) = sim_robot(OFFICE, "b2", &sim_args);
        let mut args = vec!["--timeout", "1"];
        args.extend(mode);
        let (ok, _, err) = deploy(&ckpt, OFFICE, "b2", port, &dir, &args);
        stop(sim);
        assert!(!ok, "ros2 {ros2}");
        assert!(err.contains("robot b2 stopped answering"), "{err}");
        assert!(err.contains("partial report"), "{err}");
        let r = report(&dir);
        assert_eq!(r["complete"], false);
        // Blocked moves send no goal, so at least the 4 answered goals are in.
        let n = r["waypoints"].as_array().unwrap().len();
        assert!((4..35).contains(&n), "{n} waypoints (ros2 {ros2})");
        assert!(dir.join("trial.png").is_file());
    }
}

#[test]
fn a_policy_trained_to_end_when_all_is_sampled_ends_its_deployment_there() {
    // Target waypoints with masking sample a cell at every arrival, so the
    // six free cells are sampled in six waypoints, well inside 100 steps.
    let dir = scratch("deploy-all-sampled");
    let map = dir.join("tiny.map");
    std::fs::write(&map, "S.1\n..2\n").unwrap();
    let map = map.to_str().unwrap();
    let run = dir.join("run");
    train(
        map,
        &run,
        &[
            "env.target_waypoints=true",
            "env.mask_actions=true",
            "env.episode.end_when_all_sampled=true",
            "env.episode.max_steps=100",
            "env.episode.max_reward=1000",
        ],
    );
    let (sim, port) = sim_robot(map, "t1", &[]);
    let out = dir.join("out");
    let (ok, _, err) = deploy(&run, map, "t1", port, &out, &[]);
    stop(sim);
    assert!(ok, "{err}");
    let r = report(&out);
    assert_eq!(r["ended"], "every free cell sampled", "{r}");
    assert_eq!(r["complete"], true);
    // It stopped at the sixth sample, not at the step limit.
    let wps = r["waypoints"].as_array().unwrap();
    assert!(wps.len() < 100, "{wps:?}");
    let last = wps.last().unwrap();
    assert_eq!(last["decision"], "Sample", "{last}");
}

#[test]
fn failed_goals_are_recorded_and_the_policy_goes_on() {
    // The robot's own map has obstacles that deploy's map does not: goals
    // into them fail, and the robot stays where it was.
    let dir = scratch("deploy-failed");
    let deploy_map = dir.join("open.map");
    std::fs::write(&deploy_map, "S.1..\n.....\n..2..\n...1.\n.....\n").unwrap();
    let robot_map = dir.join("walled.map");
    std::fs::write(&robot_map, "S#1#.\n.#.#.\n..2..\n##.##\n.....\n").unwrap();
    let (deploy_map, robot_map) = (deploy_map.to_str().unwrap(), robot_map.to_str().unwrap());
    let ckpt = policy(deploy_map);
    let (sim, port) = sim_robot(robot_map, "b3", &[]);
    let out = dir.join("out");
    let (ok, _, err) = deploy(
        &ckpt,
        deploy_map,
        "b3",
        port,
        &out,
        &["--max-steps", "30", "--sample", "--seed", "2"],
    );
    stop(sim);
    assert!(ok, "{err}");
    let r = report(&out);
    let wps = r["waypoints"].as_array().unwrap();
    assert_eq!(wps.len(), 30);
    let failed: Vec<&Value> = wps
        .iter()
        .filter(|w| w["goal_result"].as_str().unwrap().starts_with("failed"))
        .collect();
    assert_eq!(r["failed_goals"].as_u64().unwrap() as usize, failed.len());
    assert!(!failed.is_empty(), "no goal failed: {wps:?}");
    let walls = [
        (0, 1),
        (0, 3),
        (1, 1),
        (1, 3),
        (3, 0),
        (3, 1),
        (3, 3),
        (3, 4),
    ];
    for w in &failed {
        assert!(
            w["goal_result"]
                .as_str()
                .unwrap()
                .contains("in an obstacle"),
            "{w}"
        );
        // The robot is not in the wall the goal was in.
        let cell = (
            w["cell"]["row"].as_u64().unwrap(),
            w["cell"]["col"].as_u64().unwrap(),
        );
        assert!(!walls.contains(&cell), "{w}");
    }
}

#[test]
fn garbage_from_the_robot_is_refused_and_counted() {
    let ckpt = policy(OFFICE);
    let dir = scratch("deploy-garbage");
    let (sim, port) = sim_robot(OFFICE, "b4", &["--inject-garbage"]);
    let (ok, _, err) = deploy(&ckpt, OFFICE, "b4", port, &dir, &[]);
    stop(sim);
    assert!(ok, "{err}");
    let r = report(&dir);
    let samples = r["trial"]["samples"].as_u64().unwrap();
    assert!(samples > 0, "the policy never sampled");
    assert_eq!(r["refused"]["score outside [0, 1]"].as_u64(), Some(samples));
    assert_eq!(r["refused"]["pose off the map"].as_u64(), Some(samples));
    // Every score kept is a real one.
    for w in r["waypoints"].as_array().unwrap() {
        if let Some(s) = w["score"].as_f64() {
            assert!((0.0..=1.0).contains(&s));
        }
    }
}

#[test]
fn deploy_bad_input_is_named() {
    let dir = scratch("deploy-bad");
    let bad = dir.join("bad.yaml");
    std::fs::write(
        &bad,
        "image: none.pgm\nresolution: fast\norigin: [0, 0, 0]\n",
    )
    .unwrap();
    let ckpt = policy(OFFICE);
    let (ok, _, err) = auditrl(&[
        "deploy",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--map",
        bad.to_str().unwrap(),
        "--robot",
        "x",
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(
        err.contains("bad.yaml") && err.contains("resolution"),
        "{err}"
    );
    let (ok, _, err) = auditrl(&[
        "deploy",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--map",
        OFFICE,
        "--robot",
        "x",
        "--dirty-threshold",
        "1.5",
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(err.contains("--dirty-threshold"), "{err}");
    // Nobody there: a clear message after the timeout, no report.
    let port = free_port();
    let (ok, _, err) = deploy(
        &ckpt,
        OFFICE,
        "ghost",
        port,
        &dir.join("g"),
        &["--timeout", "0.5"],
    );
    assert!(!ok);
    assert!(err.contains("robot ghost is not there"), "{err}");
}
