//! One file per on-policy algorithm.

pub mod ppo;
