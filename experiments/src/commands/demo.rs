//! `auditrl demo`: the README's main job, the true story in a few minutes.
//! First the paper's setting: PPO trained on the four paper maps, evaluated
//! (sampled and greedy) against a random policy, with one trial table and
//! why the paper's reward drives decision accuracy down. Then the audit
//! question: a learned audit policy beside every heuristic, alone and in a
//! fleet sharing over Zenoh or not, at the same time budget on maps of the
//! held-out suite (a small `auditrl study`).

use std::path::PathBuf;
use std::sync::Arc;

use auditrl_agents::baselines::Baseline;
use auditrl_agents::evaluation::{run_baseline, TrialSummary};
use auditrl_env::{load_map, EnvConfig, Trial};
use clap::Args;

use super::eval::{self, EvalArgs};
use crate::study::{self, StudyPlan};
use crate::training::{self, RunOptions, TrainSource};

#[derive(Debug, Args)]
pub struct DemoArgs {
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Env steps of the paper-setting training.
    #[arg(long, default_value_t = 300_000)]
    pub steps: u64,
    /// The run directory.
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Evaluation episodes per map (sampled policy).
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Env steps of the audit policy's training (the `mission` profile,
    /// whose own run, and the study's, is 6 M steps; 2 M take about 2
    /// minutes here).
    #[arg(long, default_value_t = 2_000_000)]
    pub mission_steps: u64,
    /// Robots of the demo's fleet.
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// The unseen maps of the missions (default: the first two seeds of
    /// each family of heldout-v1, and its SLAM map).
    #[arg(long)]
    pub maps: Option<String>,
}

const MAPS: &str = "paper-1,paper-2,paper-3,paper-4";

/// The first two maps of every family of `heldout-v1`.
fn demo_maps() -> anyhow::Result<Vec<String>> {
    Ok(auditrl_env::suite::suite("heldout-v1")?
        .iter()
        .map(|s| s.replace("seed=9000..9008", "seed=9000..9002"))
        .collect())
}

pub fn run(a: DemoArgs) -> anyhow::Result<()> {
    paper_setting(&a)?;
    audit_missions(&a)
}

fn paper_setting(a: &DemoArgs) -> anyhow::Result<()> {
    println!(
        "auditrl demo, part 1: the paper's setting. PPO on {MAPS} for {} env steps (seed {}), \
         then evaluated.\n",
        a.steps, a.seed
    );
    let paper = TrainSource {
        maps: Some(MAPS.into()),
        steps: Some(a.steps),
        seed: Some(a.seed),
        ..TrainSource::default()
    };
    let run_dir = training::train(&paper, Some(a.out.clone()), RunOptions::default())?;
    // A random policy for context.
    let config = EnvConfig::default();
    let mut random = Vec::new();
    for spec in MAPS.split(',') {
        let map = Arc::new(load_map(spec)?);
        for ep in 0..a.episodes {
            random.push(run_baseline(
                Baseline::Random,
                map.clone(),
                config,
                a.seed + ep as u64,
            )?);
        }
    }
    let refs: Vec<&Trial> = random.iter().collect();
    let mut rows = vec![("random policy".to_string(), TrialSummary::of(&refs))];
    for greedy in [false, true] {
        let args = EvalArgs {
            checkpoint: Some(run_dir.clone()),
            baseline: None,
            env_config: None,
            maps: Some(MAPS.into()),
            episodes: if greedy { 1 } else { a.episodes },
            greedy,
            sample: !greedy,
            no_loop_guard: false,
            seed: a.seed,
            out: None,
            all_tables: false,
        };
        let r = eval::evaluate(&args)?;
        if greedy {
            let (name, trials) = &r.per_map[0];
            println!("\nTrial table of the greedy policy on {name} (the paper's Tables 3-6):\n");
            print!("{}", trials[0].to_markdown());
        }
        rows.push((format!("PPO, {}", r.label), r.summary()));
    }
    println!("\nSummary over {MAPS} (decision accuracy is eq. 9; read it next to recall and precision):\n");
    print!("{}", eval::SUMMARY_HEADER);
    for (name, t) in rows {
        print!("{}", eval::summary_row(&name, &t));
    }
    println!(
        "\nWhy PPO's accuracy can fall below the random policy's: eq. 5 pays +1 for every \
         unique sample, clean or dirty, so the learned policy samples every cell it passes, and \
         eq. 9 counts each clean sample as a Type-I error; its recall is what went up. The \
         audit's real measure is how much dirt is found in how much time: part 2.\n"
    );
    println!("Run directory: {}", run_dir.display());
    Ok(())
}

fn audit_missions(a: &DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.robots >= 1, "--robots 0: a fleet has at least one robot");
    let maps = mission_maps(a)?;
    println!(
        "auditrl demo, part 2: audit missions on {} maps no policy was trained on. A learned \
         audit policy (the `mission` profile: time-budget episodes, +1 per dirty cell found, \
         masked actions, choosing the next cell to sample among target waypoints that simple \
         rules propose, seeing what open floor, walls and corners have yielded so far, trained \
         on maps of other sizes and densities; {} env steps, where the profile trains 6 M and \
         the study's A2C 18 M), acting \
         greedily as in deployment, beside the heuristics, alone and as a \
         fleet of {} sharing over Zenoh or not, at a time budget of a third of what one \
         coverage robot needs to sample every free cell.\n",
        maps.len(),
        a.mission_steps,
        a.robots
    );
    std::fs::create_dir_all(&a.out)?;
    let mission = TrainSource {
        profile: "mission".into(),
        steps: Some(a.mission_steps),
        seed: Some(a.seed),
        ..TrainSource::default()
    };
    let learned = training::train(
        &mission,
        Some(a.out.join("audit-train")),
        RunOptions::default(),
    )?;
    let plan = mission_plan(a, maps, learned)?;
    let out = a.out.join("study");
    // A demo run is not resumed: its missions are made anew.
    let _ = std::fs::remove_dir_all(&out);
    study::open_or_check(&out, &plan)?;
    study::run_missions(&out, &plan, &plan.missions(), 2)?;
    let (records, _) = study::read_records(&out, &plan)?;
    let summary = study::summary::write(&out, &plan, &records)?;
    println!("{summary}");
    println!(
        "Study report: {} (the README's tables come from `auditrl study` with 10 training seeds \
         on all 49 maps of heldout-v1)",
        out.join("summary.md").display()
    );
    Ok(())
}

/// The missions' maps: `--maps`, or the demo's share of heldout-v1.
fn mission_maps(a: &DemoArgs) -> anyhow::Result<Vec<String>> {
    if let Some(m) = &a.maps {
        return Ok(auditrl_env::expand_list(m)?);
    }
    let mut v = Vec::new();
    for spec in demo_maps()? {
        v.extend(auditrl_env::expand_spec(&spec)?);
    }
    Ok(v)
}

/// A one-seed study of the learned policy beside every heuristic, alone
/// and as the demo's fleet.
fn mission_plan(a: &DemoArgs, maps: Vec<String>, learned: PathBuf) -> anyhow::Result<StudyPlan> {
    let mut robots = vec![1];
    if a.robots > 1 {
        robots.push(a.robots);
    }
    let mut plan = StudyPlan {
        maps_spec: a
            .maps
            .clone()
            .unwrap_or_else(|| "heldout-v1, 2 maps per family".into()),
        maps,
        learned: vec![("learned".into(), vec![learned])],
        heuristics: auditrl_agents::baselines::BASELINES
            .iter()
            .map(|s| s.to_string())
            .collect(),
        robots,
        seeds: 1,
        budget: 1.0 / 3.0,
        horizon: 1.5,
        sample: false,
        seed: a.seed,
        env: EnvConfig::default(),
        code: crate::CODE.into(),
        checkpoints: Vec::new(),
    };
    plan.check()?;
    plan.record_checkpoints()?;
    Ok(plan)
}
