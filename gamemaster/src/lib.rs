//! The Game Master: the clock, the simultaneous-move turn protocol, resolution of actions with environment
//! consistency, who perceives what, the public event log and the run's trace.

mod error;
pub mod initiative;
pub mod perceive;
mod prompts;
mod queries;
pub mod resolve;
mod shared;
pub mod state;
pub mod trace;
mod turns;
pub mod world;

pub use error::GmError;
pub use turns::{journal_path, run, GmConfig, RunSummary};
