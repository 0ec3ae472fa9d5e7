//! `auditrl demo`: the README's main job. For now a random-policy trial on
//! paper-1 with its trial table; training and a fleet come with later issues.

use std::sync::Arc;

use auditrl_env::{load_map, AuditEnv, EnvConfig, GridMap, Trial};
use clap::Args;
use rand::{Rng, SeedableRng};

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Seed of the random policy.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The map of the trial.
    #[arg(long, default_value = "paper-1")]
    pub map: String,
}

pub fn run(a: DemoArgs) -> anyhow::Result<()> {
    let config = EnvConfig::default();
    tracing::info!(seed = a.seed, map = %a.map, config = %serde_json::to_string(&config)?, "demo");
    let map = Arc::new(load_map(&a.map)?);
    let trial = random_trial(map, config, a.seed)?;
    println!("Random-policy trial on {} (seed {}):\n", a.map, a.seed);
    print!("{}", trial.to_markdown());
    println!("\n{}", trial.summary_line());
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
