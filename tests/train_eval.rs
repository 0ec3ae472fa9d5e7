//! End-to-end: `auditrl train`, `--resume` and `auditrl eval` as a user runs
//! them, on a tiny map with a small network.

use std::path::Path;
mod common;
use common::{auditrl, scratch};

fn tiny_map(dir: &Path) -> String {
    let p = dir.join("tiny.map");
    std::fs::write(&p, "#####\n#S5.#\n#.#6#\n#4..#\n#####\n").unwrap();
    p.display().to_string()
}

const SMALL: &[&str] = &[
    "--set",
    "network.hidden=[32, 32]",
    "--set",
    "num_envs=4",
    "--set",
    "num_steps=32",
    "--set",
    "checkpoint_every=4",
    "--quiet",
];

fn rows(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(String::from)
        .collect()
}

#[test]
fn train_writes_a_run_directory_and_resume_continues_it() {
    let d = scratch("train");
    let map = tiny_map(&d);
    let run = d.join("run");
    let run_s = run.display().to_string();
    let mut args = vec![
        "train", "--maps", &map, "--steps", "1024", "--seed", "3", "--out", &run_s,
    ];
    args.extend_from_slice(SMALL);
    let (ok, out, err) = auditrl(&args);
    assert!(ok, "{err}");
    assert!(out.contains("trained 1024 env steps"), "{out}");
    for f in [
        "config.toml",
        "metrics.csv",
        "learning_curve.png",
        "checkpoints/latest",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        cfg.contains("seed = 3") && cfg.contains("hidden = [32, 32]"),
        "{cfg}"
    );
    let m = rows(&run.join("metrics.csv"));
    assert_eq!(m.len(), 1 + 8, "{m:?}");
    for col in [
        "env_steps",
        "reward_mean",
        "policy_loss",
        "value_loss",
        "entropy",
        "approx_kl",
        "clip_fraction",
        "explained_variance",
    ] {
        assert!(m[0].contains(col), "{col} not in {}", m[0]);
    }
    // Resume to 2048 steps: the run continues where it stopped.
    let (ok, _, err) = auditrl(&["train", "--resume", &run_s, "--steps", "2048", "--quiet"]);
    assert!(ok, "{err}");
    let m = rows(&run.join("metrics.csv"));
    assert_eq!(m.len(), 1 + 16, "{m:?}");
    assert!(m[16].starts_with("16,2048,"), "{}", m[16]);
    // The extension's learning rate is the schedule of a 16-update run
    // from update 8 on (README: what an extended resume does); the first
    // 8 rows keep the 8-update run's.
    let lr = |row: &str| -> f64 { row.split(',').nth(4).unwrap().parse().unwrap() };
    let lr0 = lr(&m[1]);
    for (k, row) in m.iter().enumerate().skip(1) {
        let (u, total) = ((k - 1) as f64, if k <= 8 { 8.0 } else { 16.0 });
        let want = lr0 * (1.0 - u / total);
        assert!(
            (lr(row) - want).abs() < 1e-12,
            "update {k}: {row}, want {want}"
        );
    }
    // A length below the steps done is refused by name.
    let (ok, _, err) = auditrl(&["train", "--resume", &run_s, "--steps", "1000", "--quiet"]);
    assert!(
        !ok && err.contains("--steps") && err.contains("2048"),
        "{err}"
    );
    // Flags a resume would ignore are refused by name, and nothing is
    // written.
    let (ok, _, err) = auditrl(&[
        "train",
        "--resume",
        &run_s,
        "--steps",
        "4096",
        "--seed",
        "3",
        "--set",
        "gamma=0.9",
    ]);
    assert!(!ok && err.contains("--seed, --set"), "{err}");
    assert_eq!(rows(&run.join("metrics.csv")).len(), 1 + 16);
}

#[test]
fn eval_prints_trial_tables_and_a_summary() {
    let d = scratch("eval");
    let map = tiny_map(&d);
    let run = d.join("run");
    let run_s = run.display().to_string();
    let mut args = vec!["train", "--maps", &map, "--steps", "512", "--out", &run_s];
    args.extend_from_slice(SMALL);
    let (ok, _, err) = auditrl(&args);
    assert!(ok, "{err}");
    for mode in ["--sample", "--greedy"] {
        let (ok, out, err) = auditrl(&["eval", "--checkpoint", &run_s, "--episodes", "2", mode]);
        assert!(ok, "{err}");
        assert!(
            out.contains("| Waypoint | Location on map (m) | Decision | Result |"),
            "{out}"
        );
        assert!(
            out.contains("decision accuracy")
                && out.contains("recall")
                && out.contains("precision"),
            "{out}"
        );
    }
    assert!(run.join("eval-sampled/summary.md").is_file());
    assert!(run.join("eval-greedy+guard/trial.png").is_file());
    // A map of another size does not fit a global-observation policy.
    let (ok, _, err) = auditrl(&["eval", "--checkpoint", &run_s, "--maps", "paper-1"]);
    assert!(!ok);
    assert!(err.contains("observation"), "{err}");
}

#[test]
fn an_ensemble_of_two_seeds_evaluates_like_a_checkpoint_and_is_not_exported() {
    let d = scratch("ensemble");
    let map = tiny_map(&d);
    let mut runs = Vec::new();
    for seed in ["1", "2"] {
        let run = d.join(format!("run-{seed}")).display().to_string();
        let mut args = vec![
            "train", "--maps", &map, "--steps", "512", "--seed", seed, "--out", &run,
        ];
        args.extend_from_slice(SMALL);
        let (ok, _, err) = auditrl(&args);
        assert!(ok, "{err}");
        runs.push(run);
    }
    let ens = d.join("ens").display().to_string();
    let members = runs.join(",");
    let (ok, out, err) = auditrl(&["ensemble", "--members", &members, "--out", &ens]);
    assert!(ok, "{err}");
    assert!(out.contains("2 members, digest"), "{out}");
    let cfg = std::fs::read_to_string(d.join("ens/config.json")).unwrap();
    assert!(
        cfg.contains("\"ensemble\"") && cfg.contains(&runs[1]),
        "{cfg}"
    );
    let (ok, out, err) = auditrl(&["eval", "--checkpoint", &ens, "--episodes", "1", "--greedy"]);
    assert!(ok, "{err}");
    assert!(out.contains("decision accuracy"), "{out}");
    let onnx = d.join("ens.onnx").display().to_string();
    let (ok, _, err) = auditrl(&["export", "--checkpoint", &ens, "--onnx", &onnx]);
    assert!(!ok);
    assert!(err.contains("an ensemble of 2 networks"), "{err}");
    assert!(!d.join("ens.onnx").exists());
    // Written once: the same directory again is refused, and kept.
    let (ok, _, err) = auditrl(&["ensemble", "--members", &members, "--out", &ens]);
    assert!(!ok && err.contains("exists"), "{err}");
    assert!(d.join("ens/config.json").is_file());
}

#[test]
fn bad_train_config_names_the_field() {
    let d = scratch("badcfg");
    let cfg = d.join("train.toml");
    std::fs::write(&cfg, "[algorithm]\nname = \"ppo\"\nupdate_epoch = 3\n").unwrap();
    let (ok, _, err) = auditrl(&["train", "--config", cfg.to_str().unwrap(), "--steps", "10"]);
    assert!(!ok);
    assert!(
        err.contains("update_epoch") && err.contains("train.toml"),
        "{err}"
    );
    let (ok, _, err) = auditrl(&["train", "--set", "learning_rate=-1", "--steps", "10"]);
    assert!(!ok);
    assert!(err.contains("learning_rate"), "{err}");
    let (ok, _, err) = auditrl(&["eval", "--checkpoint", d.to_str().unwrap()]);
    assert!(!ok && err.contains("not a checkpoint"), "{err}");
}

/// metrics.csv without its timing columns (wall seconds, steps/s).
fn untimed(p: &Path) -> Vec<String> {
    rows(p)
        .iter()
        .map(|r| {
            let c: Vec<&str> = r.split(',').collect();
            [&c[..2], &c[4..]].concat().join(",")
        })
        .collect()
}

#[test]
fn the_same_seed_gives_the_same_run_on_one_thread_and_on_two() {
    let d = scratch("threads");
    let map = tiny_map(&d);
    let mut runs = Vec::new();
    for threads in ["1", "2"] {
        let run = d.join(format!("run-{threads}"));
        let run_s = run.display().to_string();
        // Layers wider than one product block (128), so that the products
        // are cut into blocks that two threads share.
        let (ok, _, err) = auditrl(&[
            "--threads",
            threads,
            "train",
            "--maps",
            &map,
            "--steps",
            "1024",
            "--seed",
            "5",
            "--out",
            &run_s,
            "--set",
            "network.hidden=[300, 200]",
            "--set",
            "num_envs=4",
            "--set",
            "num_steps=64",
            "--quiet",
        ]);
        assert!(ok, "{err}");
        let (ok, report, err) = auditrl(&[
            "--threads",
            threads,
            "eval",
            "--checkpoint",
            &run_s,
            "--episodes",
            "3",
        ]);
        assert!(ok, "{err}");
        runs.push((run, report));
    }
    let (one, two) = (&runs[0], &runs[1]);
    assert_eq!(
        untimed(&one.0.join("metrics.csv")),
        untimed(&two.0.join("metrics.csv"))
    );
    let weights = |run: &Path| {
        let latest = std::fs::read_to_string(run.join("checkpoints/latest")).unwrap();
        std::fs::read(
            run.join("checkpoints")
                .join(latest.trim())
                .join("model.safetensors"),
        )
        .unwrap()
    };
    assert!(weights(&one.0) == weights(&two.0), "weights differ");
    // The reports differ only in the folder they name.
    assert_eq!(
        one.1,
        two.1.replace("run-2", "run-1"),
        "eval reports differ"
    );
}
