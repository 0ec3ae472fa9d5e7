//! auditrl-agents: the paper's RL engine (sections 4.2, 4.3, 5; Fig. 3;
//! Table 2; Algorithm 2) on candle, CPU.
//!
//! - [`network`]: the actor-critic of Fig. 3; [`init`]: orthogonal init;
//!   [`kernels`]: fused CPU kernels; [`optim`]: Adam + gradient clipping;
//!   [`parallel`]: the products on several threads, the same results at any
//!   thread count, on the [`pool`].

pub mod algorithm;
pub mod algorithms;
pub mod baselines;
pub mod buffer;
pub mod checkpoint;
pub mod distribution;
pub mod ensemble;
pub mod error;
pub mod evaluation;
pub mod init;
pub mod kernels;
pub mod learner;
pub mod loss;
pub mod network;
pub mod onnx;
pub mod optim;
pub mod parallel;
pub mod policy;
pub mod pool;
pub mod protobuf;
pub mod territory;
pub mod trainer;

pub use error::{AgentError, Result};
pub use network::{ActorCritic, NetworkConfig};
pub use optim::{Adam, AdamConfig};
