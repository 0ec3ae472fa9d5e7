//! `auditrl fleet-certs`: the certificates of a fleet closed by mutual TLS
//! (`comms/src/fleet_tls.rs`): the fleet's authority, one certificate per
//! robot or router, and the roster every member reads. Run again with new
//! members to add them, signed by the same authority.

use std::path::PathBuf;

use anyhow::Context;
use auditrl_comms::fleet_tls;
use clap::Args;

#[derive(Debug, Args)]
pub struct FleetCertsArgs {
    /// The fleet's name (certificates are `<fleet>/<member>`).
    #[arg(long)]
    pub fleet: String,
    /// Members to issue: robot ids and router names, comma-separated
    /// (e.g. 0,1,2,3,router).
    #[arg(long, value_delimiter = ',', required = true)]
    pub members: Vec<String>,
    /// The fleet's TLS directory (created; an authority already there
    /// signs the new members).
    #[arg(long)]
    pub out: PathBuf,
    /// Days the new certificates are valid.
    #[arg(long, default_value_t = 365, value_parser = clap::value_parser!(u32).range(1..=36500))]
    pub days: u32,
}

pub fn run(a: FleetCertsArgs) -> anyhow::Result<()> {
    fleet_tls::issue(&a.out, &a.fleet, &a.members, a.days)
        .with_context(|| format!("issuing certificates in {}", a.out.display()))?;
    tracing::info!(fleet = a.fleet, members = ?a.members, days = a.days, out = %a.out.display(), "fleet-certs");
    println!(
        "{}: certificates of {} for fleet {}; give each member ca.pem, roster.txt and its own directory, keep ca.key with the operator",
        a.out.display(),
        a.members.join(", "),
        a.fleet
    );
    Ok(())
}
