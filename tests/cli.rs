//! End-to-end: the `auditrl` binary as a user runs it.

mod common;
use common::{auditrl, auditrl_with_env, scratch};

#[test]
fn env_show_prints_the_map() {
    let (ok, out, err) = auditrl(&["env", "show", "paper-1"]);
    assert!(ok, "{err}");
    assert!(out.contains("7 rows x 7 cols"), "{out}");
    assert!(out.contains("#S3456#"), "{out}");
    let (ok, out, _) = auditrl(&["env", "show", "gen:15x12:clusters:rooms:seed=5"]);
    assert!(ok);
    assert!(out.contains("12 rows x 15 cols"), "{out}");
}

#[test]
fn env_step_prints_one_json_line_per_transition() {
    let (ok, out, err) = auditrl(&["env", "step", "paper-1", "--actions", "5,5,2,0"]);
    assert!(ok, "{err}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4);
    // Forward (east) onto 0.3 and sample: +2; again onto 0.4: +2; left =
    // north into the wall: -10.
    assert_eq!(lines[0]["reward"], 2.0);
    assert_eq!(lines[0]["position"]["col"], 2);
    assert_eq!(lines[0]["info"]["score"], 0.3);
    assert_eq!(lines[1]["info"]["episode_reward"], 4.0);
    assert_eq!(lines[2]["reward"], -10.0);
    assert_eq!(lines[2]["info"]["collided"], true);
    assert_eq!(lines[3]["step"], 4);
    for key in [
        "step",
        "position",
        "action",
        "reward",
        "terminated",
        "truncated",
        "info",
    ] {
        assert!(lines[0].get(key).is_some(), "{key}");
    }
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let dir = scratch("cli");
    let bad_map = dir.join("bad.map");
    std::fs::write(&bad_map, "#####\n#S.?#\n#####\n").unwrap();
    let bad_cfg = dir.join("env.toml");
    std::fs::write(&bad_cfg, "[reward]\ndirty = 1.0\n").unwrap();
    let bad_zenoh = dir.join("zenoh.json5");
    std::fs::write(&bad_zenoh, "{ mode: peer, listen: {").unwrap();
    let bad_script = dir.join("script.csv");
    std::fs::write(&bad_script, "1,1,0.5\n1,1,nan?\n").unwrap();
    let bad_dict = dir.join("dict.txt");
    std::fs::write(&bad_dict, "robot:pw\nnocolon\n").unwrap();
    let agent = |extra: &[&str]| -> Vec<String> {
        ["agent", "--fleet", "f", "--id", "0", "--map", "paper-1"]
            .iter()
            .chain(extra)
            .map(|s| s.to_string())
            .collect()
    };
    let bad_zenoh_s = bad_zenoh.display().to_string();
    let bad_script_s = bad_script.display().to_string();
    let bad_dict_s = bad_dict.display().to_string();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (agent(&["--zenoh-config", &bad_zenoh_s]), "zenoh.json5"),
        (agent(&["--script", &bad_script_s]), "script.csv:2: score"),
        (
            ["agent", "--fleet", "lab/*", "--id", "0", "--map", "paper-1"]
                .map(String::from)
                .to_vec(),
            "fleet name \"lab/*\"",
        ),
        (
            agent(&[
                "--fleet-credentials",
                &bad_dict_s,
                "--fleet-dictionary",
                &bad_dict_s,
            ]),
            "dict.txt:2: expected user:password",
        ),
        (
            agent(&["--fleet-tls", &dir.join("no-certs").display().to_string()]),
            "no-certs/ca.pem: no such file",
        ),
        (
            vec!["env".into(), "show".into(), "paper-7".into()],
            "paper-7",
        ),
        (
            vec!["env".into(), "show".into(), bad_map.display().to_string()],
            "bad.map:2:4",
        ),
        (
            vec![
                "env".into(),
                "step".into(),
                "paper-1".into(),
                "--actions".into(),
                "8".into(),
            ],
            "out of range",
        ),
        (
            vec![
                "env".into(),
                "step".into(),
                "paper-1".into(),
                "--actions".into(),
                "1".into(),
                "--env-config".into(),
                bad_cfg.display().to_string(),
            ],
            "dirty",
        ),
        (
            vec![
                "env".into(),
                "step".into(),
                "paper-1".into(),
                "--actions".into(),
                "1".into(),
                "--observation".into(),
                "egocentric:6".into(),
            ],
            "odd",
        ),
        (
            [
                "train",
                "--steps",
                "0",
                "--out",
                &dir.join("t0").display().to_string(),
            ]
            .map(String::from)
            .to_vec(),
            "--steps 0",
        ),
        (
            [
                "eval",
                "--baseline",
                "coverage",
                "--maps",
                "paper-1",
                "--episodes",
                "0",
            ]
            .map(String::from)
            .to_vec(),
            "--episodes 0",
        ),
        (
            ["train", "--profile", "missions"]
                .map(String::from)
                .to_vec(),
            "expected default, paper or mission",
        ),
    ];
    for (args, needle) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, _, err) = auditrl(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// Zenoh reads `ZENOH_RUNTIME` when its first runtime starts and panics on
/// one it cannot read; auditrl refuses it first, naming it and the field.
#[test]
fn a_malformed_zenoh_runtime_is_refused_by_name() {
    for (value, names) in [
        ("garbage(", "garbage"),
        ("(rx: (worker_threadz: 1))", "worker_threadz"),
    ] {
        let (ok, _, err) = auditrl_with_env(
            &["agent", "--fleet", "f", "--id", "0", "--map", "paper-1"],
            &[("ZENOH_RUNTIME", value)],
        );
        assert!(!ok, "{value}: {err}");
        assert!(
            err.contains("ZENOH_RUNTIME=") && err.contains(names),
            "{value}: {err}"
        );
        assert!(!err.contains("panicked"), "{value}: {err}");
    }
}

#[test]
fn demo_trains_evaluates_and_prints_the_summary() {
    let dir = std::env::temp_dir().join(format!("auditrl-demo-{}", std::process::id()));
    let out_dir = dir.display().to_string();
    let (ok, out, err) = auditrl(&[
        "demo",
        "--steps",
        "1280",
        "--episodes",
        "1",
        "--mission-steps",
        "1280",
        "--maps",
        "gen:8x8:floor:dirt=0.2:seed=9000",
        "--out",
        &out_dir,
    ]);
    assert!(ok, "{err}");
    assert!(
        out.contains("| Waypoint | Location on map (m) | Decision | Result |"),
        "{out}"
    );
    assert!(out.contains("| random policy |"), "{out}");
    assert!(
        out.contains("| PPO, sampled |") && out.contains("| PPO, greedy+guard |"),
        "{out}"
    );
    assert!(dir.join("checkpoints/latest").is_file());
    // The audit part: the learned policy beside every heuristic, alone and
    // as a fleet of 4 over Zenoh, with and without sharing.
    for needle in [
        "| learned | coverage |",
        "| adaptive |",
        "| 4 | learned | over Zenoh |",
        "| 4 | coverage | none |",
    ] {
        assert!(out.contains(needle), "{needle} not in {out}");
    }
    assert!(dir.join("study/summary.md").is_file());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn fleet_flags_that_do_not_parse_are_named() {
    let (ok, _, err) = auditrl(&[
        "fleet",
        "--checkpoint",
        "nowhere",
        "--size-checkpoint",
        "1",
        "--maps",
        "paper-1",
    ]);
    assert!(!ok);
    assert!(
        err.contains("--size-checkpoint \"1\": expected N=DIR"),
        "{err}"
    );
    let (ok, _, err) = auditrl(&[
        "fleet",
        "--checkpoint",
        "nowhere",
        "--processes",
        "--kill",
        "1@x",
        "--maps",
        "paper-1",
    ]);
    assert!(!ok);
    assert!(err.contains("--kill \"1@x\": seconds"), "{err}");
    // --kill needs --processes; --restart-after needs --kill.
    let (ok, _, err) = auditrl(&["fleet", "--checkpoint", "x", "--kill", "1@5"]);
    assert!(!ok && err.contains("--processes"), "{err}");
    let (ok, _, err) = auditrl(&[
        "fleet",
        "--checkpoint",
        "x",
        "--processes",
        "--restart-after",
        "5",
    ]);
    assert!(!ok && err.contains("--kill"), "{err}");
}

/// `--algo` holds with every profile: `--profile mission --algo a2c` once
/// trained PPO and wrote PPO into the run's config.
#[test]
fn train_with_a_profile_trains_the_algorithm_it_is_given() {
    let dir = std::env::temp_dir().join(format!("auditrl-algo-{}", std::process::id()));
    let out = dir.display().to_string();
    let (ok, _, err) = auditrl(&[
        "--threads",
        "1",
        "train",
        "--profile",
        "mission",
        "--algo",
        "a2c",
        "--maps",
        "gen:8x8:floor:dirt=0.2:seed=1",
        "--steps",
        "200",
        "--set",
        "num_envs=2",
        "--quiet",
        "--no-tensorboard",
        "--out",
        &out,
    ]);
    assert!(ok, "{err}");
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(config.contains("name = \"a2c\""), "{config}");
    assert!(config.contains("num_steps = 5"), "{config}");
    assert!(config.contains("target_waypoints = true"), "{config}");
    // A config file (as a study's `--train NAME=FILE`) or `--set` naming
    // another algorithm starts from its defaults, not from PPO's keys.
    let file = dir.join("a2c.toml");
    std::fs::write(&file, "[algorithm]\nname = \"a2c\"\nent_coef = 0.01\n").unwrap();
    let file = file.display().to_string();
    let tiny = ["--maps", "gen:8x8:floor:dirt=0.2:seed=1", "--steps", "128"];
    for (flag, value, name) in [
        ("--config", file.as_str(), "a2c"),
        ("--set", "algorithm.name=vpg", "vpg"),
    ] {
        let run = dir.join(name).display().to_string();
        let mut args = vec![
            "--threads",
            "1",
            "train",
            "--profile",
            "mission",
            flag,
            value,
        ];
        args.extend(tiny);
        args.extend([
            "--set",
            "num_envs=2",
            "--quiet",
            "--no-tensorboard",
            "--out",
            &run,
        ]);
        let (ok, _, err) = auditrl(&args);
        assert!(ok, "{flag} {value}: {err}");
        let config = std::fs::read_to_string(dir.join(name).join("config.toml")).unwrap();
        assert!(config.contains(&format!("name = \"{name}\"")), "{config}");
        assert!(config.contains("num_steps = 64"), "{config}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
