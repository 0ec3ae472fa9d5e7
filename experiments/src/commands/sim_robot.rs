//! `auditrl sim-robot`: an emulated audit robot behind the robot protocol
//! (see `sim_robot.rs` for its model), for deployment without hardware.

use std::path::PathBuf;

use anyhow::Context;
use auditrl_comms::robot::Ros2Keys;
use auditrl_env::load_map_framed;
use clap::Args;

use crate::robot::sim_robot::{SimRobot, SimRobotConfig};
use crate::zenoh_args::ZenohArgs;

#[derive(Debug, Args)]
pub struct SimRobotArgs {
    /// The map the robot drives (a ROS `map.yaml[@CELL]`, a built-in name,
    /// a `gen:` spec or a file); its dirt is what the sensor reads.
    #[arg(long)]
    pub map: String,
    /// A PGM dirt layer for a ROS map (0 clean, maxval dirtiest).
    #[arg(long)]
    pub dirt: Option<PathBuf>,
    /// The robot's name: its keys are auditrl/robot/<name>/.
    #[arg(long)]
    pub robot: String,
    /// Robot seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Top speed, m/s.
    #[arg(long, default_value_t = 0.25)]
    pub max_speed: f64,
    /// Seconds a sample takes (press, wind, capture).
    #[arg(long, default_value_t = 5.0)]
    pub seconds_per_sample: f64,
    /// Standard deviation of the sensor's Gaussian noise.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Plan 4-connected paths (default: 8-connected).
    #[arg(long)]
    pub no_diagonal: bool,
    /// Speak ROS 2: goals on `goal_pose` (PoseStamped), poses on
    /// `amcl_pose` (PoseWithCovarianceStamped), under --namespace.
    #[arg(long)]
    pub ros2: bool,
    #[arg(long, requires = "ros2")]
    pub namespace: Option<String>,
    /// Seeds the sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fault injection: stop answering after this many goals.
    #[arg(long)]
    pub stop_after_goals: Option<u64>,
    /// Exit after this many seconds without a command.
    #[arg(long)]
    pub idle_exit: Option<f64>,
    /// Fault injection: before each score, publish a score outside [0, 1]
    /// and a pose off the map.
    #[arg(long)]
    pub inject_garbage: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub fn run(a: SimRobotArgs) -> anyhow::Result<()> {
    let (map, frame) = load_map_framed(&a.map, a.dirt.as_deref())
        .with_context(|| format!("loading map {}", a.map))?;
    let cfg = SimRobotConfig {
        speedup: a.speedup,
        max_speed: a.max_speed,
        seconds_per_sample: a.seconds_per_sample,
        noise_sigma: a.noise,
        diagonal: !a.no_diagonal,
        ros2: a.ros2.then(|| Ros2Keys::new(a.namespace.as_deref())),
        seed: a.seed,
        stop_after_goals: a.stop_after_goals,
        idle_exit: a.idle_exit,
        inject_garbage: a.inject_garbage,
        ..SimRobotConfig::default()
    };
    tracing::info!(
        robot = a.robot,
        map = map.name,
        rows = map.rows(),
        cols = map.cols(),
        speedup = a.speedup,
        seed = a.seed,
        ros2 = a.ros2,
        "sim-robot up"
    );
    let mut robot = SimRobot::open(map, frame, &a.robot, &a.zenoh.options()?, cfg)?;
    // Scripts and tests wait for this line before starting deploy.
    println!("sim-robot {} ready", a.robot);
    robot.run()
}
