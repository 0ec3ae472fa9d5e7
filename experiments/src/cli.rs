//! Command-line parsing and dispatch.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::commands;

#[derive(Debug, Parser)]
#[command(
    name = "auditrl",
    version = crate::CODE,
    about = "Reinforcement-learning dirt exploration for cleaning-audit robots"
)]
pub struct Cli {
    /// Log filter (tracing's env-filter syntax), e.g. `info` or `auditrl=debug`.
    #[arg(long, global = true, default_value = "info", env = "AUDITRL_LOG")]
    pub log: String,
    /// CPU threads for the network's products in training, evaluation and
    /// missions; results do not depend on it. Default: every core this
    /// process may use, or 1 where a command runs several jobs at once
    /// (`--jobs` above 1), and in a fleet member's process (`agent`).
    #[arg(long, global = true, env = "AUDITRL_THREADS")]
    pub threads: Option<usize>,
    #[command(subcommand)]
    pub command: Command,
}

/// The threads the network's products run on.
pub fn threads() -> usize {
    auditrl_agents::parallel::threads()
}

/// `--threads` when not given: the cores this process may use, but one
/// per job where jobs already share them, and one for a fleet member's
/// process (`fleet --processes` starts one per robot, side by side).
fn default_threads(command: &Command) -> usize {
    let jobs = match command {
        Command::Sweep(a) => a.run.jobs,
        Command::Study(a) => a.jobs,
        Command::Agent(_) => usize::MAX,
        _ => 1,
    };
    if jobs > 1 {
        return 1;
    }
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The main job: the paper's setting reproduced, then learned policies
    /// beside the heuristics in audit missions on unseen maps.
    Demo(commands::demo::DemoArgs),
    /// Train a policy (writes a run directory).
    Train(commands::train::TrainArgs),
    /// Evaluate a trained policy: trial tables and a summary.
    Eval(commands::eval::EvalArgs),
    /// Compare algorithms and baselines over seeds and maps, with rliable's
    /// statistics; `sweep merge DIR...` joins sharded sweeps.
    Sweep(commands::sweep::SweepArgs),
    /// Look at maps and play actions by hand.
    #[command(subcommand)]
    Env(commands::env::EnvCommand),
    /// Audit missions of N robots sharing their samples over Zenoh, with and
    /// without sharing; several sizes make a scaling study.
    Fleet(commands::fleet::FleetArgs),
    /// One fleet member as its own process on its own Zenoh session
    /// (replays a scripted list of samples).
    Agent(commands::agent::AgentArgs),
    /// Certificates of a fleet closed by mutual TLS (agent --fleet-tls):
    /// each robot may write only its own keys, in a peer mesh too.
    FleetCerts(commands::fleet_certs::FleetCertsArgs),
    /// Drive one robot (real, bridged or `sim-robot`) with a trained
    /// policy over Zenoh: the paper's Algorithm 2 and its trial report.
    Deploy(commands::deploy::DeployArgs),
    /// Policies trained with one configuration and several seeds as one
    /// policy (the product of their distributions): a checkpoint like
    /// any other.
    Ensemble(commands::ensemble::EnsembleArgs),
    /// A trained policy as an ONNX model (observation in; logits and value
    /// out), optionally with reference observations to check a runtime.
    Export(commands::export::ExportArgs),
    /// An emulated audit robot behind the robot protocol (A*, 0.25 m/s,
    /// time per sample, sensor noise).
    SimRobot(commands::sim_robot::SimRobotArgs),
    /// The audit benchmark: every learned configuration and heuristic in
    /// 1-, 2-, 4- and 8-robot missions on a held-out suite, with rliable
    /// statistics (summary.md).
    Study(commands::study::StudyArgs),
    /// Benchmarks (run them in release mode).
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    // candle's own products (only the reference forward pass uses them)
    // stay on one thread; the network's run on auditrl's pool.
    std::env::set_var("RAYON_NUM_THREADS", "1");
    if matches!(
        cli.command,
        Command::Agent(_) | Command::Deploy(_) | Command::SimRobot(_)
    ) {
        // One Zenoh member, whose links may be TLS (`--fleet-tls`, or a
        // `--zenoh-config` file): its links' reads and writes on one
        // thread, before any session starts (fleet_tls::SERIAL_LINK_IO).
        auditrl_comms::fleet_tls::serialize_link_io();
    }
    if let Err(e) = auditrl_comms::fleet_tls::check_zenoh_runtime() {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    let threads = cli.threads.unwrap_or_else(|| default_threads(&cli.command));
    if let Err(e) = auditrl_agents::parallel::set_threads(threads) {
        eprintln!("error: --threads: {e}");
        return ExitCode::FAILURE;
    }
    init_logging(&cli.log);
    let result = match cli.command {
        Command::Demo(a) => commands::demo::run(a),
        Command::Train(a) => commands::train::run(a).map(|_| ()),
        Command::Eval(a) => commands::eval::run(a),
        Command::Sweep(a) => commands::sweep::run(a),
        Command::Env(c) => commands::env::run(c),
        Command::Agent(a) => commands::agent::run(a),
        Command::Fleet(a) => commands::fleet::run(a),
        Command::FleetCerts(a) => commands::fleet_certs::run(a),
        Command::Bench(c) => commands::bench::run(c),
        Command::Study(a) => commands::study::run(a),
        Command::Deploy(a) => commands::deploy::run(a),
        Command::Ensemble(a) => commands::ensemble::run(a),
        Command::Export(a) => commands::export::run(a),
        Command::SimRobot(a) => commands::sim_robot::run(a),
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
    // Zenoh logs every session open and close at info; keep it to warnings
    // unless the filter names zenoh itself. Its admin space warns when a
    // link event reaches a session as it closes ("Unable to find transport
    // for link event": 11 times in a study of 7,744 missions), which says
    // nothing of a mission: errors only there.
    let filter = if filter.contains("zenoh") {
        filter.to_string()
    } else {
        format!("{filter},zenoh=warn,zenoh::api::admin=error")
    };
    let filter = tracing_subscriber::EnvFilter::try_new(&filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}
