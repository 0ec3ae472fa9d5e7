//! auditrl-comms: the fleet protocol (grows with issue 5).
pub use auditrl_env as env;
