//! `auditrl ensemble --members RUN_A,RUN_B --out DIR`: independently
//! trained policies of one configuration as one policy acting on the
//! product of their distributions (`auditrl_agents::ensemble`). The
//! directory it writes is a checkpoint that `eval`, `fleet`, `study` and
//! `deploy` take like any other.

use std::path::PathBuf;

use anyhow::Context as _;
use auditrl_agents::ensemble;
use clap::Args;

#[derive(Debug, Args)]
pub struct EnsembleArgs {
    /// Comma-separated run or checkpoint directories: seeds of one
    /// training configuration (2 to 16).
    #[arg(long, value_delimiter = ',', required = true)]
    pub members: Vec<PathBuf>,
    /// The checkpoint directory to write (must not exist).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(a: EnsembleArgs) -> anyhow::Result<()> {
    let dir = ensemble::write(&a.members, &a.out).context("ensemble")?;
    let digest = auditrl_agents::checkpoint::digest(&dir)?;
    println!(
        "wrote {} ({} members, digest {digest})",
        dir.display(),
        a.members.len()
    );
    Ok(())
}
