//! End-to-end: `auditrl sweep` on a tiny map, its resume and its shards.

mod common;
use common::{auditrl, scratch};
use std::path::{Path, PathBuf};

fn sweep_args<'a>(map: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "sweep",
        "--algos",
        "ppo,a2c,coverage",
        "--seeds",
        "2",
        "--maps",
        map,
        "--steps",
        "512",
        "--episodes",
        "2",
        "--reps",
        "200",
        "--out",
        out,
        "--set",
        "network.hidden=[16]",
        "--set",
        "num_envs=4",
    ]
}

fn tiny_maps(dir: &Path) -> String {
    let a = dir.join("a.map");
    let b = dir.join("b.map");
    std::fs::write(&a, "#####\n#S5.#\n#.#6#\n#4..#\n#####\n").unwrap();
    std::fs::write(&b, "#####\n#S..#\n#3#.#\n#..7#\n#####\n").unwrap();
    format!("{},{}", a.display(), b.display())
}

fn sorted_lines(p: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    v.sort();
    v
}

#[test]
fn sweep_summarises_resumes_and_shards_merge_to_the_same_results() {
    let d = scratch("all");
    let maps = tiny_maps(&d);
    let full = d.join("full").display().to_string();
    let (ok, out, err) = auditrl(&sweep_args(&maps, &full));
    assert!(ok, "{err}");
    for needle in [
        "IQM",
        "optimality gap",
        "Probability of improvement",
        "| ppo |",
        "| coverage |",
    ] {
        assert!(out.contains(needle), "{needle} missing: {out}");
    }
    let full = PathBuf::from(full);
    for f in ["summary.md", "results.csv", "profiles.png", "curves.png"] {
        assert!(full.join(f).is_file(), "{f}");
    }
    // Without --resume an existing sweep is refused.
    let (ok, _, err) = auditrl(&sweep_args(&maps, full.to_str().unwrap()));
    assert!(!ok && err.contains("--resume"), "{err}");
    // A lost run is redone by --resume; the finished ones are kept as they were.
    let kept = full.join("runs/ppo-seed0/result.json");
    let kept_before = std::fs::read(&kept).unwrap();
    let kept_mtime = std::fs::metadata(&kept).unwrap().modified().unwrap();
    let lost = full.join("runs/a2c-seed1/result.json");
    let lost_before = std::fs::read(&lost).unwrap();
    std::fs::remove_file(&lost).unwrap();
    let mut args = sweep_args(&maps, full.to_str().unwrap());
    args.push("--resume");
    let (ok, _, err) = auditrl(&args);
    assert!(ok, "{err}");
    assert_eq!(
        std::fs::read(&lost).unwrap(),
        lost_before,
        "a redone run gives the same result"
    );
    assert_eq!(std::fs::read(&kept).unwrap(), kept_before);
    // Not recomputed (a recomputation would write the same bytes anew).
    assert_eq!(
        std::fs::metadata(&kept).unwrap().modified().unwrap(),
        kept_mtime
    );
    // Two shards, merged, equal the unsharded sweep.
    let s0 = d.join("s0").display().to_string();
    let s1 = d.join("s1").display().to_string();
    for (s, shard) in [(&s0, "0/2"), (&s1, "1/2")] {
        let mut args = sweep_args(&maps, s);
        args.extend(["--shard", shard]);
        let (ok, _, err) = auditrl(&args);
        assert!(ok, "{err}");
    }
    let merged = d.join("merged").display().to_string();
    let (ok, _, err) = auditrl(&[
        "sweep", "merge", &s0, &s1, "--out", &merged, "--reps", "200",
    ]);
    assert!(ok, "{err}");
    assert_eq!(
        sorted_lines(&PathBuf::from(&merged).join("results.csv")),
        sorted_lines(&full.join("results.csv"))
    );
    assert_eq!(
        std::fs::read_to_string(PathBuf::from(&merged).join("summary.md")).unwrap(),
        std::fs::read_to_string(full.join("summary.md")).unwrap()
    );
    let (ok, _, err) = auditrl(&[
        "sweep",
        "--algos",
        "dqn",
        "--out",
        d.join("x").to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("dqn"), "{err}");
}

#[test]
fn a_resume_or_merge_of_runs_made_with_other_settings_is_refused() {
    let d = scratch("settings");
    let maps = tiny_maps(&d);
    let small = |out: &str, steps: &'static str| {
        let mut a = sweep_args(&maps, out);
        a.retain(|x| *x != "ppo,a2c,coverage");
        a.insert(2, "coverage,ppo");
        let i = a.iter().position(|x| *x == "--steps").unwrap();
        a[i + 1] = steps;
        a.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let one = d.join("one").display().to_string();
    let args: Vec<String> = small(&one, "256");
    let (ok, _, err) = auditrl(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{err}");
    // Resuming with other --steps would mix runs of two settings.
    let mut other: Vec<String> = small(&one, "512");
    other.push("--resume".into());
    let (ok, _, err) = auditrl(&other.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!ok, "a resume with other --steps ran");
    assert!(
        err.contains("--steps") && err.contains("result.json"),
        "{err}"
    );
    // The same flags resume.
    let mut same = args.clone();
    same.push("--resume".into());
    let (ok, _, err) = auditrl(&same.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{err}");
    // Runs of a binary built from other code are not resumed either (as
    // if an older build had written the sweep: its code and its hash).
    let edit = |path: std::path::PathBuf, key: &str, value: &str| {
        let mut j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let old = j[key].as_str().unwrap().to_string();
        j[key] = value.into();
        std::fs::write(&path, j.to_string()).unwrap();
        old
    };
    let sweep_json = Path::new(&one).join("sweep.json");
    let result = Path::new(&one).join("runs/coverage-seed0/result.json");
    let code = edit(sweep_json.clone(), "code", "0.0.1 (an older commit)");
    let hash = edit(result.clone(), "settings_hash", "0000000000000000");
    let (ok, _, err) = auditrl(&same.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!ok && err.contains("code (0.0.1"), "{err}");
    edit(sweep_json, "code", &code);
    edit(result, "settings_hash", &hash);
    // A merge of sweeps made with other settings is refused.
    let two = d.join("two").display().to_string();
    let args2: Vec<String> = small(&two, "512");
    let (ok, _, err) = auditrl(&args2.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{err}");
    let merged = d.join("merged").display().to_string();
    let (ok, _, err) = auditrl(&[
        "sweep", "merge", &one, &two, "--out", &merged, "--reps", "50",
    ]);
    assert!(!ok && err.contains("different settings"), "{err}");
}
