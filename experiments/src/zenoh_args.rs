//! The Zenoh options the commands on Zenoh share (`agent`, `deploy`,
//! `sim-robot`); closing a fleet by TLS is a fleet member's (`agent`).

use std::path::PathBuf;

use anyhow::bail;
use anyhow::Context;
use auditrl_comms::zenoh_link::{free_port, loopback_endpoint, loopback_tls_endpoint};
use auditrl_comms::{ClosedFleet, FleetTls, RobotId, ZenohMode, ZenohOptions};
use clap::{Args, ValueEnum};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModeArg {
    Peer,
    Client,
    Router,
}

#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// Zenoh's own JSON5 configuration file (mode, endpoints, TLS, auth,
    /// access control...); the flags below override it where given.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh session mode (default: peer, or the config file's).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable). Default
    /// for a peer without a config file: a free port on loopback.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint of another member or a router (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Close the fleet: a file with this member's `user:password` line...
    #[arg(long, requires = "fleet_dictionary")]
    pub fleet_credentials: Option<PathBuf>,
    /// ...and the `user:password` lines of everyone allowed to connect.
    #[arg(long, requires = "fleet_credentials")]
    pub fleet_dictionary: Option<PathBuf>,
    /// Close the fleet by mutual TLS (`agent` only): the directory
    /// `auditrl fleet-certs` wrote, with ca.pem, roster.txt and this
    /// member's <name>/cert.pem and key.pem; every endpoint tls/...
    #[arg(long)]
    pub fleet_tls: Option<PathBuf>,
    /// This member's name in `--fleet-tls` (default: its robot id; a
    /// router's, e.g. `router`).
    #[arg(long, requires = "fleet_tls")]
    pub tls_name: Option<String>,
}

impl ZenohArgs {
    /// The options of a robot link (`deploy`, `sim-robot`).
    pub fn options(&self) -> anyhow::Result<ZenohOptions> {
        if self.fleet_tls.is_some() {
            bail!("--fleet-tls closes a fleet (agent); a robot link takes TLS in a --zenoh-config file");
        }
        self.member_options(0)
    }

    /// The options of fleet member `robot` (`agent`).
    pub fn member_options(&self, robot: RobotId) -> anyhow::Result<ZenohOptions> {
        let tls = self.fleet_tls.as_ref().map(|dir| {
            let name = self.tls_name.clone().unwrap_or_else(|| robot.to_string());
            FleetTls::in_dir(dir, &name)
        });
        let mode = self.mode.map(|m| match m {
            ModeArg::Peer => ZenohMode::Peer,
            ModeArg::Client => ZenohMode::Client,
            ModeArg::Router => ZenohMode::Router,
        });
        let mut listen = self.listen.clone();
        let is_client = mode == Some(ZenohMode::Client);
        if listen.is_empty() && self.zenoh_config.is_none() && !is_client {
            let port = free_port()?;
            listen.push(match tls {
                Some(_) => loopback_tls_endpoint(port),
                None => loopback_endpoint(port),
            });
        }
        let closed = match (&self.fleet_credentials, &self.fleet_dictionary) {
            (Some(cred), Some(dict)) => {
                let text = std::fs::read_to_string(cred)
                    .with_context(|| format!("reading {}", cred.display()))?;
                let line = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
                let (user, password) = line
                    .trim()
                    .split_once(':')
                    .with_context(|| format!("{}:1: expected user:password", cred.display()))?;
                Some(ClosedFleet {
                    user: user.into(),
                    password: password.into(),
                    dictionary_file: dict.clone(),
                })
            }
            _ => None,
        };
        Ok(ZenohOptions {
            config_file: self.zenoh_config.clone(),
            mode,
            listen,
            connect: self.connect.clone(),
            closed,
            tls,
            ..ZenohOptions::default()
        })
    }
}
