//! The fleet runtime: what drives a robot (`controller`), one robot and
//! its step rule (`audit_robot`), audit missions
//! of N robots in one process on one discrete-event clock (`mission`), and
//! missions with every robot its own `auditrl agent` process on the wall
//! clock (`processes`, the parent; `member`, a robot's process).

pub mod audit_robot;
pub mod controller;
pub mod member;
pub mod mission;
pub mod processes;
