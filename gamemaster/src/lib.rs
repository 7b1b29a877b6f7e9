//! The Game Master: the clock, the simultaneous-move turn protocol, resolution of actions with environment
//! consistency, who perceives what, the public event log and the run's trace.

mod error;
pub mod perceive;
mod prompts;
pub mod resolve;
pub mod trace;
mod turns;

pub use error::GmError;
pub use turns::{run, GmConfig, RunSummary};
