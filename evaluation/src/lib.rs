//! What turns traces into results: the metric math (dissatisfaction curves from delta^0, mean and spread
//! across trials), the action categories, the pairwise judge and its aggregation, the figures and
//! `report.html`, and the live page of `d2a watch`. `launch` only wires the commands to it.

#![warn(missing_docs)]

pub mod activity;
pub mod agreement;
pub mod categories;
pub mod error;
pub mod figures;
pub mod human_judges;
pub mod judge;
pub mod metrics;
pub mod model;
pub mod paper;
pub mod report;
pub mod runs;
pub mod trace;
pub mod usage;
pub mod watch;
pub mod wordcloud;

pub use error::EvalError;
pub use model::{Evaluator, EvaluatorArgs};
