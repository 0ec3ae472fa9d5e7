//! End-to-end: `auditrl study` on tiny maps with the heuristics (the
//! figures come from running the command, not from these tests): it runs,
//! shards, resumes, writes its summary, and refuses what would make its
//! numbers meaningless.

mod common;
use common::{auditrl, scratch};

const MAPS: &str = "gen:8x8:floor:dirt=0.2:seed=1..3";

fn study(out: &str, extra: &[&str]) -> (bool, String, String) {
    let mut args = vec![
        "study",
        "--maps",
        MAPS,
        "--baselines",
        "coverage,random,adaptive",
        "--robots",
        "1,2",
        "--seeds",
        "2",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    auditrl(&args)
}

#[test]
fn a_study_shards_resumes_and_writes_its_summary() {
    let d = scratch("study");
    let out = d.join("s").display().to_string();
    let (ok, stdout, err) = study(&out, &["--shard", "0/2"]);
    assert!(ok, "{err}");
    assert!(stdout.contains("not in"), "{stdout}");
    assert!(!d.join("s/summary.md").exists());
    // A report of half a study is refused, naming what is missing.
    let (ok, _, err) = auditrl(&["study", "--report-only", "--out", &out]);
    assert!(
        !ok && err.contains("missing") && err.contains("study.json"),
        "{err}"
    );
    let (ok, _, err) = study(&out, &["--shard", "1/2", "--jobs", "2"]);
    assert!(ok, "{err}");
    let (ok, stdout, err) = study(&out, &[]);
    assert!(ok, "{err}");
    // 3 controllers x (1 robot + 2 robots shared and not) x 2 maps x 2 seeds.
    assert!(stdout.contains("0 missions run"), "{stdout}");
    let summary = std::fs::read_to_string(d.join("s/summary.md")).unwrap();
    for needle in [
        "One robot: recall at the budget",
        "| time to 50 % recall, median (missions reaching it) | time to 90 % recall",
        "| coverage |",
        "Probability of improvement",
        "| 2 | coverage | over Zenoh |",
        "against the coverage fleet",
        "### By map family",
        "| gen:8x8:floor:dirt=0.2 | 2 |",
        "### Where the samples went",
    ] {
        assert!(summary.contains(needle), "{needle} not in {summary}");
    }
    assert!(d.join("s/recall-2-robots.png").is_file());
    per_map_ratios_are_the_fleet_tables(&summary, &d.join("s/per-map.csv"));
    let missions = files(&d.join("s/missions")).len();
    assert_eq!(missions, 3 * 3 * 2 * 2);
    // Each sample's kind of cell is kept beside its time.
    for f in files(&d.join("s/missions")) {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
        let kinds = r["sample_kinds"].as_array().map_or(0, Vec::len);
        assert_eq!(kinds, r["sample_times"].as_array().unwrap().len(), "{f:?}");
    }

    // Other flags on the same directory are refused by name.
    let (ok, _, err) = study(&out, &["--budget", "0.5"]);
    assert!(!ok);
    assert!(
        err.contains("budget") && err.contains("other settings"),
        "{err}"
    );
    // So are missions of a binary built from other code (the plan names
    // the code; here as if an older build had written it).
    let plan = d.join("s/study.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    assert!(summary.contains(&format!(
        "code `{}`",
        json["plan"]["code"].as_str().unwrap()
    )));
    json["plan"]["code"] = "0.0.1 (an older commit)".into();
    std::fs::write(&plan, json.to_string()).unwrap();
    let (ok, _, err) = study(&out, &[]);
    assert!(!ok && err.contains("code"), "{err}");
    // Their summary can still be written again by this build's report,
    // which says so, from the plan in the directory (no flags). The
    // missions' records name their plan's hash, which names the code.
    let old: auditrl_experiments::study::StudyPlan =
        serde_json::from_value(json["plan"].clone()).unwrap();
    rehash_records(&d.join("s/missions"), &old.hash());
    std::fs::remove_file(d.join("s/summary.md")).unwrap();
    let (ok, stdout, err) = auditrl(&["study", "--report-only", "--out", &out]);
    assert!(ok, "{err}");
    let again = std::fs::read_to_string(d.join("s/summary.md")).unwrap();
    assert!(stdout.contains(&again) && again.contains("0.0.1 (an older commit)"));
    assert!(
        again.contains("This summary was written by code"),
        "{again}"
    );
    assert_eq!(files(&d.join("s/missions")).len(), missions);
    let fleet = again
        .lines()
        .find(|l| l.starts_with("| 2 | coverage | over Zenoh |"))
        .unwrap();
    assert!(
        fleet.contains("x [") && fleet.contains(", 2 maps)"),
        "{fleet}"
    );
    // A record whose sample kinds do not fit its samples is refused by
    // its file and field, not read past.
    let file = files(&d.join("s/missions"))
        .into_iter()
        .find(|f| std::fs::read_to_string(f).unwrap().contains("sample_kinds"))
        .unwrap();
    let text = std::fs::read_to_string(&file).unwrap();
    let name = file.file_name().unwrap().to_str().unwrap();
    // So is one that disagrees with its file's mission (its map index
    // would read past the study's tables) or holds times no mission gives.
    let tampered: [(&str, &str, serde_json::Value); 5] = [
        ("sample_kinds", "sample_kinds", serde_json::json!([7])),
        ("key", "map", 99.into()),
        ("t_cov", "t_cov", (-1.0).into()),
        (
            "recall_curve",
            "recall_curve",
            serde_json::json!([[3.0, 2.0]]),
        ),
        ("time_to_90", "time_to_90", (-5.0).into()),
    ];
    for (field, inner, value) in tampered {
        let mut r: serde_json::Value = serde_json::from_str(&text).unwrap();
        match field {
            "key" => r[field][inner] = value,
            _ => r[field] = value,
        }
        std::fs::write(&file, r.to_string()).unwrap();
        let (ok, _, err) = auditrl(&["study", "--report-only", "--out", &out]);
        assert!(!ok && err.contains(field) && err.contains(name), "{err}");
    }
    std::fs::write(&file, &text).unwrap();
    let (ok, _, err) = auditrl(&[
        "study",
        "--report-only",
        "--out",
        &d.join("none").display().to_string(),
    ]);
    assert!(!ok && err.contains("study.json"), "{err}");
}

/// `per-map.csv` has a row per map, controller and sharing of the 2-robot
/// fleets, each ratio its two times' quotient, and the summary's per-map
/// table shows the shared ones.
fn per_map_ratios_are_the_fleet_tables(summary: &str, csv: &std::path::Path) {
    let csv = std::fs::read_to_string(csv).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 2 * 3 * 2, "{csv}");
    assert!(
        summary.contains("### Per map, 2 robots sharing"),
        "{summary}"
    );
    let mut shown = 0;
    for r in rows
        .iter()
        .filter(|r| r[1] == "\"coverage\"" || r[1] == "\"adaptive\"")
    {
        let (t90, alone, ratio) = (r[4], r[5], r[6]);
        let t90: f64 = t90.parse().unwrap_or_else(|_| panic!("{csv}"));
        let alone: f64 = alone.parse().unwrap();
        let ratio: f64 = ratio.parse().unwrap();
        assert!((ratio - t90 / alone).abs() < 1e-3, "{r:?}");
        if r[3] == "true" {
            let map = r[0].trim_matches('"');
            let line = summary
                .lines()
                .find(|l| l.starts_with(&format!("| {map} |")))
                .unwrap();
            assert!(
                line.contains(&format!(" {ratio:.2}x |")),
                "{line} against {r:?}"
            );
            shown += 1;
        }
    }
    assert_eq!(shown, 2 * 2);
}

/// Every mission record below `dir` as if its plan's hash were `hash`.
fn rehash_records(dir: &std::path::Path, hash: &str) {
    for p in files(dir) {
        let mut r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        r["plan_hash"] = hash.into();
        std::fs::write(&p, r.to_string()).unwrap();
    }
}

/// Every file below `dir`.
fn files(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(files(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn a_policy_trained_on_a_map_of_the_study_is_refused() {
    let d = scratch("study-held-out");
    let run = d.join("run").display().to_string();
    let (ok, _, err) = auditrl(&[
        "train",
        "--maps",
        "gen:8x8:floor:dirt=0.2:seed=2",
        "--steps",
        "256",
        "--set",
        "network.hidden=[16]",
        "--set",
        "num_envs=2",
        "--set",
        "num_steps=64",
        "--set",
        "env.action_set=\"compass\"",
        "--out",
        &run,
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let learned = format!("tiny={run}");
    let out = d.join("s").display().to_string();
    let study_on = |maps: &str| {
        auditrl(&[
            "study",
            "--maps",
            maps,
            "--learned",
            &learned,
            "--seeds",
            "1",
            "--out",
            &out,
        ])
    };
    let (ok, _, err) = study_on(MAPS);
    assert!(!ok);
    assert!(err.contains("trained on gen:8x8:floor"), "{err}");
    // So on its floor plan under other dirt: the policy has seen the rooms.
    let (ok, _, err) = study_on("gen:8x8:uniform:seed=2:dirt-seed=4");
    assert!(!ok && err.contains("trained on gen:8x8:floor"), "{err}");
    // On maps it never saw, the same policy is studied.
    let unseen = || {
        auditrl(&[
            "study",
            "--maps",
            "gen:8x8:floor:dirt=0.2:seed=5",
            "--learned",
            &learned,
            "--seeds",
            "1",
            "--baselines",
            "coverage",
            "--robots",
            "1",
            "--out",
            &out,
        ])
    };
    let (ok, stdout, err) = unseen();
    assert!(ok, "{err}");
    assert!(stdout.contains("| tiny | coverage |"), "{stdout}");
    // Trained further in place, the run keeps its path but not its
    // weights: a resume of the study on it is refused, naming the run.
    let (ok, _, err) = auditrl(&["train", "--resume", &run, "--steps", "512", "--quiet"]);
    assert!(ok, "{err}");
    let (ok, _, err) = unseen();
    assert!(
        !ok && err.contains("other checkpoints") && err.contains(&run),
        "{err}"
    );
}

#[test]
fn study_input_that_makes_no_sense_is_refused_by_name() {
    let d = scratch("study-bad");
    let out = d.join("s").display().to_string();
    let config = d.join("tiny.toml");
    std::fs::write(&config, "total_steps = 64\n").unwrap();
    let train = format!("tiny={}", config.display());
    for (args, needle) in [
        (vec!["study", "--suite", "heldout-v0"], "heldout-v1"),
        (vec!["study", "--baselines", "sweeper"], "coverage"),
        (vec!["study", "--seeds", "0"], "--seeds 0"),
        (vec!["study", "--budget", "0"], "--budget 0"),
        (vec!["study", "--learned", "x"], "NAME="),
        (vec!["study", "--shard", "2/2"], "--shard"),
        (vec!["study", "--maps", "gen:8x8:dirt=2"], "(0, 1]"),
        (
            vec!["study", "--train", &train, "--shard", "0/2"],
            "--train-only",
        ),
    ] {
        let mut a = args.clone();
        a.extend(["--out", &out]);
        let (ok, _, err) = auditrl(&a);
        assert!(!ok, "{args:?} was taken");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}
