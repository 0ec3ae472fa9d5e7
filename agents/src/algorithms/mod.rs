//! One file per on-policy algorithm.

pub mod a2c;
pub mod ppo;
pub mod ppo_kl;
pub mod vpg;
