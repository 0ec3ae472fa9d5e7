//! `auditrl export --checkpoint RUN --onnx policy.onnx [--reference ref.json]`:
//! a trained policy as an ONNX model for ONNX Runtime in a robot's own node
//! (the graph and its metadata: `auditrl_agents::onnx`).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context as _;
use auditrl_agents::checkpoint::write_atomic;
use auditrl_agents::onnx;
use auditrl_agents::policy::Policy;
use auditrl_env::load_maps;
use clap::Args;

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// A run directory (its latest checkpoint) or a checkpoint directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Where to write the ONNX model.
    #[arg(long)]
    pub onnx: PathBuf,
    /// Also write observations of real episodes with candle's logits,
    /// value, mask and greedy action (JSON), to check a runtime against.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Observations in the reference.
    #[arg(long, default_value_t = 1000)]
    pub observations: usize,
    /// Maps of the reference episodes (default: the policy's training maps).
    #[arg(long)]
    pub maps: Option<String>,
    /// Seed of the reference episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(a: ExportArgs) -> anyhow::Result<()> {
    let policy = Policy::load(&a.checkpoint)?;
    if policy.is_ensemble() {
        anyhow::bail!(
            "--checkpoint {}: an ensemble of {} networks acts on the product of their distributions, which one ONNX graph of one network does not hold; export each member (its config.json names them under `ensemble`)",
            a.checkpoint.display(),
            policy.config.ensemble.len()
        );
    }
    let env = policy.env_config();
    let maps_spec = a
        .maps
        .clone()
        .unwrap_or_else(|| policy.config.train.maps.join(","));
    let maps = load_maps(&maps_spec).with_context(|| format!("--maps {maps_spec}"))?;
    let metadata = onnx_metadata(&policy, &map_size(env, &maps))?;
    let model = onnx::export(&policy.net, &metadata)?;
    write_atomic(&a.onnx, &model).with_context(|| format!("cannot write {}", a.onnx.display()))?;
    println!("wrote {} ({} bytes)", a.onnx.display(), model.len());
    if let Some(path) = &a.reference {
        if a.observations == 0 {
            anyhow::bail!("--observations: needs 1 or more");
        }
        let maps: Vec<_> = maps.into_iter().map(Arc::new).collect();
        let r = onnx::reference(&policy, &maps, a.observations, a.seed)?;
        write_atomic(path, serde_json::to_string(&r)?.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {} ({} observations)", path.display(), r.obs.len());
    }
    Ok(())
}

/// The map size the exported network expects: any for an egocentric
/// window, else the training maps' one size.
fn map_size(env: &auditrl_env::EnvConfig, maps: &[auditrl_env::GridMap]) -> String {
    let sizes: std::collections::BTreeSet<(usize, usize)> =
        maps.iter().map(|m| (m.rows(), m.cols())).collect();
    match (env.observation, sizes.len()) {
        (auditrl_env::ObservationLayout::Egocentric { .. }, _) => "any".to_string(),
        (_, 1) => {
            let (r, c) = sizes.iter().next().expect("one size");
            format!("{r}x{c}")
        }
        _ => "the training maps' sizes differ".to_string(),
    }
}

/// The graph's metadata: how to build its input and read its outputs.
fn onnx_metadata(policy: &Policy, map_size: &str) -> anyhow::Result<Vec<(String, String)>> {
    let env = policy.env_config();
    Ok(vec![
        ("auditrl_version".into(), env!("CARGO_PKG_VERSION").into()),
        ("observation".into(), env.observation.to_string()),
        ("obs_dim".into(), policy.config.obs_dim.to_string()),
        ("action_set".into(), env.action_set.name().into()),
        ("num_actions".into(), policy.config.num_actions.to_string()),
        (
            "action_index".into(),
            if env.target_waypoints {
                "2 * movement + sample, then one per target waypoint rule (nearest, wall, corner, next-to-dirt, probe, then likely and fresh where switched on)"
            } else {
                "2 * movement + sample"
            }
            .into(),
        ),
        ("target_waypoints".into(), env.target_waypoints.to_string()),
        ("target_yields".into(), env.target_yields.to_string()),
        ("target_clustering".into(), env.target_clustering.to_string()),
        ("target_likely".into(), env.target_likely.to_string()),
        ("target_fresh".into(), env.target_fresh.to_string()),
        ("target_chance".into(), env.target_chance.to_string()),
        ("target_rate".into(), env.target_rate.to_string()),
        ("map_size".into(), map_size.into()),
        ("mask_actions".into(), env.mask_actions.to_string()),
        ("summary_regions".into(), env.summary_regions.to_string()),
        ("robots_channel".into(), env.robots_channel.to_string()),
        ("env_config".into(), serde_json::to_string(env)?),
        (
            "outputs".into(),
            "logits [N, num_actions] (softmax: pi(a|s)), value [N, 1]".into(),
        ),
    ])
}
