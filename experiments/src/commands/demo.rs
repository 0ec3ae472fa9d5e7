//! `auditrl demo`: the README's main job. Trains a policy on the four paper
//! maps, evaluates it (sampled and greedy) against a random policy, and
//! prints the summaries and one trial table; then trains one policy shared
//! by a fleet of 3 robots and runs 3-robot audit missions over Zenoh, with
//! and without sharing, and prints the comparison.

use std::path::PathBuf;
use std::sync::Arc;

use auditrl_agents::evaluation::TrialSummary;
use auditrl_env::{load_map, AuditEnv, EnvConfig, GridMap, Trial};
use clap::Args;
use rand::{Rng, SeedableRng};

use super::eval::{self, EvalArgs};
use super::fleet::{self, FleetArgs};
use super::train::{self, TrainArgs};

#[derive(Debug, Args)]
pub struct DemoArgs {
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Env steps of training.
    #[arg(long, default_value_t = 300_000)]
    pub steps: u64,
    /// The run directory.
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Evaluation episodes per map (sampled policy).
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Env steps (summed over robots) of the fleet policy's training.
    #[arg(long, default_value_t = 300_000)]
    pub fleet_steps: u64,
    /// Robots of the demo's fleet.
    #[arg(long, default_value_t = 3)]
    pub robots: usize,
}

const MAPS: &str = "paper-1,paper-2,paper-3,paper-4";

pub fn run(a: DemoArgs) -> anyhow::Result<()> {
    println!(
        "auditrl demo: train PPO on {MAPS} for {} env steps (seed {}), then evaluate.\n",
        a.steps, a.seed
    );
    let run_dir = train::run(TrainArgs {
        config: None,
        profile: "default".into(),
        algo: "ppo".into(),
        maps: Some(MAPS.into()),
        steps: Some(a.steps),
        seed: Some(a.seed),
        robots: None,
        separate_policies: false,
        out: Some(a.out.clone()),
        set: Vec::new(),
        resume: None,
        quiet: false,
    })?;
    // A random policy for context.
    let config = EnvConfig::default();
    let mut random = Vec::new();
    for spec in MAPS.split(',') {
        let map = Arc::new(load_map(spec)?);
        for ep in 0..a.episodes {
            random.push(random_trial(map.clone(), config, a.seed + ep as u64)?);
        }
    }
    let refs: Vec<&Trial> = random.iter().collect();
    let rnd = TrialSummary::of(&refs);
    let mut rows = vec![("random policy".to_string(), rnd)];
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
    println!("\nRun directory: {} (config.toml, metrics.csv, learning_curve.png, checkpoints/, eval reports)", run_dir.display());

    let n = a.robots;
    println!(
        "\nFleet: train one policy shared by {n} robots on {MAPS} ({} env steps over all robots; \
         robots share the sampled set, block each other and see each other), then {n}-robot audit missions \
         (greedy + loop guard, until 90 % of the dirt is found or each robot has spent twice \
         the map's free cells in steps), each robot with its own policy instance and Zenoh session.\n",
        a.fleet_steps
    );
    let fleet_run = train::run(TrainArgs {
        config: None,
        profile: "default".into(),
        algo: "ppo".into(),
        maps: Some(MAPS.into()),
        steps: Some(a.fleet_steps),
        seed: Some(a.seed),
        robots: Some(n),
        separate_policies: false,
        out: Some(a.out.join("fleet-train")),
        // Each robot sees where the others stand (recall 68 % against 48 %
        // without, 3 robots on the paper maps, seed 0).
        set: vec!["env.robots_channel=true".into()],
        resume: None,
        quiet: false,
    })?;
    let out = a.out.join("fleet");
    let reports = fleet::missions(&FleetArgs {
        robots: vec![n],
        checkpoint: Some(fleet_run),
        baseline: None,
        size_checkpoints: Vec::new(),
        maps: MAPS.into(),
        no_share: false,
        recall: 0.9,
        budget: None,
        time_budget: None,
        sample: false,
        seed: a.seed,
        lose: None,
        processes: false,
        speedup: 20.0,
        kill: None,
        restart_after: None,
        out: out.clone(),
        brief: true,
    })?;
    println!(
        "\n{n}-robot missions, mean over {MAPS} (sharing: every sample published over Zenoh and \
         merged by the others before they act):\n"
    );
    print!("{}", fleet::mean_comparison(&reports));
    println!(
        "\nFleet reports: {} (fleet.md with every robot's trial table, fleet.json, fleet.png per map)",
        out.display()
    );
    Ok(())
}

/// One episode of a uniformly random policy, recorded as a trial.
pub fn random_trial(map: Arc<GridMap>, config: EnvConfig, seed: u64) -> anyhow::Result<Trial> {
    let mut env = AuditEnv::new(map.clone(), config)?;
    env.reset(Some(seed));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut trial = Trial::new(&map, &config);
    loop {
        let a = rng.random_range(0..env.num_actions());
        let t = env.step(a)?;
        trial.record(&t.info);
        if t.terminated || t.truncated {
            return Ok(trial);
        }
    }
}
