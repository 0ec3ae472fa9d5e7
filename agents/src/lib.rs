//! auditrl-agents: actor-critic networks, rollouts and on-policy algorithms.
//! (Grows with issue 3; the env crate is all it needs so far.)
pub use auditrl_env as env;
