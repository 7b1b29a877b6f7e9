//! What a caller asks of a model.

use serde::{Deserialize, Serialize};

/// Why a call is made; every call is labelled so usage can be accounted per purpose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Purpose {
    /// Turning a desire value into a state sentence.
    Describe,
    /// D2A activity proposal.
    Proposal,
    /// D2A activity evaluation: imagined desire states.
    Imagine,
    /// D2A activity selection.
    Select,
    /// Rating a desire value after an outcome.
    ValueUpdate,
    /// "Was the change reasonable?"
    Check,
    /// Why a change was not reasonable.
    Reflect,
    /// GM resolution of an action.
    Resolve,
    /// An NPC choosing its action.
    NpcAct,
    /// Pairwise human-likeness judgement.
    Judge,
    /// The optional multi-step (hourly) plan of the planning ablation.
    Plan,
    /// Folding older memories into the running summary.
    Summarize,
    /// A ReAct baseline's thought and action.
    React,
    /// A BabyAGI baseline making tasks (a first list, or new ones from a result).
    Tasks,
    /// A BabyAGI baseline putting its tasks in order.
    Prioritize,
    /// An LLMob baseline's habits (what it would likely do).
    Habits,
    /// An LLMob baseline's motivation.
    Motivation,
    /// An LLMob baseline's schedule.
    Schedule,
    /// An LLMob baseline deciding whether to re-plan.
    Replan,
    /// A BabyAGI baseline explaining why its last action did or did not succeed.
    Analyze,
    /// An LLMob baseline acting on its plan and what is happening now.
    Act,
}

impl Purpose {
    /// The label used in accounting and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Describe => "describe",
            Self::Proposal => "proposal",
            Self::Imagine => "imagine",
            Self::Select => "select",
            Self::ValueUpdate => "value-update",
            Self::Check => "check",
            Self::Reflect => "reflect",
            Self::Resolve => "resolve",
            Self::NpcAct => "npc-act",
            Self::Judge => "judge",
            Self::Plan => "plan",
            Self::Summarize => "summarize",
            Self::React => "react",
            Self::Tasks => "tasks",
            Self::Prioritize => "prioritize",
            Self::Habits => "habits",
            Self::Motivation => "motivation",
            Self::Schedule => "schedule",
            Self::Replan => "replan",
            Self::Analyze => "analyze",
            Self::Act => "act",
        }
    }
}

/// Who speaks a chat message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Standing instructions.
    System,
    /// The prompt.
    User,
    /// An earlier answer (used when re-asking).
    Assistant,
}

/// One chat message.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ChatMessage {
    /// Speaker.
    pub role: Role,
    /// Text.
    pub content: String,
}

impl ChatMessage {
    /// A system message.
    pub fn system(content: impl Into<String>) -> Self {
        Self { role: Role::System, content: content.into() }
    }
    /// A user message.
    pub fn user(content: impl Into<String>) -> Self {
        Self { role: Role::User, content: content.into() }
    }
    /// An assistant message.
    pub fn assistant(content: impl Into<String>) -> Self {
        Self { role: Role::Assistant, content: content.into() }
    }
}

/// A JSON Schema the answer must follow, with a name servers show in logs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Schema {
    /// Short identifier (letters, digits, `_`), e.g. `proposal`.
    pub name: String,
    /// The schema itself.
    pub schema: serde_json::Value,
}

impl Schema {
    /// A named schema.
    pub fn new(name: impl Into<String>, schema: serde_json::Value) -> Self {
        Self { name: name.into(), schema }
    }
}

/// One request to a backend.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChatRequest {
    /// Why the call is made.
    pub purpose: Purpose,
    /// The conversation.
    pub messages: Vec<ChatMessage>,
    /// Structured output, when the answer is not prose.
    pub schema: Option<Schema>,
    /// Most tokens to generate.
    pub max_tokens: u32,
    /// 0 for greedy decoding.
    pub temperature: f32,
    /// Sampling seed, for reproducible sampling where the backend honours it.
    pub seed: Option<u64>,
}
