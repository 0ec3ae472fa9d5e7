//! Command-line parsing and dispatch.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::commands;

#[derive(Debug, Parser)]
#[command(
    name = "auditrl",
    version,
    about = "Reinforcement-learning dirt exploration for cleaning-audit robots"
)]
pub struct Cli {
    /// Log filter (tracing's env-filter syntax), e.g. `info` or `auditrl=debug`.
    #[arg(long, global = true, default_value = "info", env = "AUDITRL_LOG")]
    pub log: String,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The main job: a random-policy trial on paper-1 and its trial table.
    Demo(commands::demo::DemoArgs),
    /// Look at maps and play actions by hand.
    #[command(subcommand)]
    Env(commands::env::EnvCommand),
    /// Benchmarks (run them in release mode).
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(&cli.log);
    let result = match cli.command {
        Command::Demo(a) => commands::demo::run(a),
        Command::Env(c) => commands::env::run(c),
        Command::Bench(c) => commands::bench::run(c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_logging(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_new(filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}
