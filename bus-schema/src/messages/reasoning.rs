//! What a desire-driven agent thought while answering a turn, carried in its [`super::Action`] so the trace
//! can show a researcher why it did what it did.

use serde::{Deserialize, Serialize};

/// The reasoning behind one answer.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Reasoning {
    /// The planner's work for this step; None on the closing turn.
    pub plan: Option<PlanRecord>,
    /// One entry per desire dimension: how the previous step's outcome was rated (empty on step 1).
    pub updates: Vec<ValueUpdateRecord>,
}

/// The desire-driven planner's candidates and choice for one step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanRecord {
    /// The usable candidates, in the order proposed.
    pub candidates: Vec<CandidateRecord>,
    /// 1-based index of the chosen candidate among `candidates`; None when there was only one, or when the
    /// model gave no usable choice (the action is then a candidate drawn from the seed, and the log says so).
    pub choice: Option<u32>,
}

/// One proposed activity and the desire states imagined after it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CandidateRecord {
    /// The activity as proposed (the action text it would become).
    pub activity: String,
    /// (dimension, imagined feeling) per desire dimension; empty when nothing was imagined (width 1, or no
    /// usable imagination from the model).
    pub imagined: Vec<(String, String)>,
}

/// How one dimension's value was updated from an outcome.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ValueUpdateRecord {
    /// The desire dimension.
    pub dimension: String,
    /// The value before the outcome.
    pub previous: i32,
    /// The value kept.
    pub value: i32,
    /// Every rating made, in order: the first, then one per retry after a reflection.
    pub attempts: Vec<RatingAttempt>,
}

/// One rating with its reasonableness check.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RatingAttempt {
    /// The value the rating proposed.
    pub value: i32,
    /// The model's reason for it.
    pub reason: String,
    /// The check's answer: true when the change was judged reasonable.
    pub reasonable: bool,
    /// The reflection on why it was unreasonable (asked before the next attempt); None when not asked.
    pub reflection: Option<String>,
}
