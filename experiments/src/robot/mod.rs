//! The robot runtime: Algorithm 2 driving one robot over the robot protocol
//! (`deploy`), and an emulated robot behind the same keys (`sim_robot`).

pub mod deploy;
pub mod sim_robot;
