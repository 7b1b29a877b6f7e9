//! The shape of a scenario file. Unknown keys are refused everywhere, so a typo is an error, not a default.

use crate::clock::ClockTime;
use bus_schema::ParticipantName;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A whole scenario: the world, its desire dimensions and its participants.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in run ids and reports.
    pub name: String,
    /// One line for humans.
    #[serde(default)]
    pub title: String,
    /// The world as the GM narrates it.
    pub environment: String,
    /// Everything participants can use; the GM refuses actions that need anything else.
    #[serde(default)]
    pub facilities: Vec<String>,
    /// Rooms furnished at random per run (the paper's randomised indoor house): each room's basic items
    /// and a draw of its optional ones, from the run seed, join the facilities and the environment text.
    #[serde(default)]
    pub rooms: Vec<Room>,
    /// Simulated time of the first step.
    pub start: ClockTime,
    /// Simulated minutes per step (the paper: 20).
    pub step_minutes: u32,
    /// What every participant observes on its first turn, with `{name}` for the participant (the reference's
    /// "Alice is at the party, she has just arrived"); a participant's own `arrival` replaces it.
    #[serde(default = "default_arrival")]
    pub arrival: String,
    /// The goal the baselines are given, with `{name}` for the participant: the plain one the reference gives
    /// them ("Alice wants to live in the house and choose proper actions"), without D2A's "satisfy your
    /// desires in every dimension" (that framing is D2A's own, `[d2a] goal`).
    #[serde(default = "default_plain_goal")]
    pub plain_goal: String,
    /// Options of the desire-driven agents.
    #[serde(default)]
    pub d2a: D2aOptions,
    /// The desire dimensions of this scenario, in the order they are shown.
    pub dimensions: Vec<Dimension>,
    /// Everyone at the start of the run.
    pub participants: Vec<Participant>,
    /// The run must be `--secure` (authenticated sessions, per-participant access control): `d2a run`
    /// turns it on for such a scenario, so a party meant to span hosts is never run open by mistake.
    #[serde(default)]
    pub secure: bool,
}

/// A room of a randomised house.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    /// The room's name, e.g. `Bedroom`.
    pub name: String,
    /// Items every draw has.
    pub basic: Vec<String>,
    /// Items a draw may have.
    pub optional: Vec<String>,
    /// How many optional items a draw has: `[least, most]`.
    pub pick: [usize; 2],
}

fn default_arrival() -> String {
    "{name} has just arrived.".into()
}

fn default_plain_goal() -> String {
    "{name} wants to spend the day here and choose proper actions.".into()
}

impl Scenario {
    /// The scenario as a run with `seed` sees it: each room furnished with its basic items and a draw of its
    /// optional ones (the same seed, the same house), listed as facilities (`Bedroom: A bed ...`) and
    /// described in the environment. A scenario without rooms is returned as it is.
    pub fn furnished(mut self, seed: u64) -> Self {
        use rand::seq::SliceRandom;
        use rand::Rng;
        let mut described = Vec::new();
        for room in &self.rooms {
            let mut rng = crate::draw::rng_for(seed, "house", 0, &format!("room:{}", room.name));
            let (least, most) = (room.pick[0].min(room.optional.len()), room.pick[1].min(room.optional.len()));
            let n = rng.random_range(least..=most.max(least));
            let mut optional = room.optional.clone();
            optional.shuffle(&mut rng);
            let items: Vec<&String> = room.basic.iter().chain(optional.iter().take(n)).collect();
            self.facilities.extend(items.iter().map(|i| format!("{}: {i}", room.name)));
            let listed: Vec<String> = items.iter().map(|i| lowercase_first(i)).collect();
            described.push(format!("The {} has {}.", room.name.to_lowercase(), listed.join("; ")));
        }
        if !described.is_empty() {
            self.environment = format!("{} {}", self.environment.trim_end(), described.join(" "));
        }
        self.rooms.clear();
        self
    }

    /// The first observation of `name`: its own `arrival` if it has one, else the scenario's.
    pub fn arrival_of(&self, name: &str) -> String {
        let own = self.participant(name).map(|p| p.arrival.as_str()).filter(|a| !a.trim().is_empty());
        own.unwrap_or(&self.arrival).replace("{name}", name)
    }

    /// The plain goal of `name` (a baseline's), its `{name}` filled in.
    pub fn plain_goal_of(&self, name: &str) -> String {
        self.plain_goal.replace("{name}", name)
    }

    /// The participant of that name.
    pub fn participant(&self, name: &str) -> Option<&Participant> {
        self.participants.iter().find(|p| p.name.as_str() == name)
    }
}

/// How the desire-driven agents think (the paper's section 4 and its ablations).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct D2aOptions {
    /// The goal given to desire-driven agents.
    pub goal: String,
    /// Planner width N: candidate activities proposed per step.
    pub width: u32,
    /// How desire values are put into words.
    pub description: DescriptionMode,
    /// Extra attempts after a value update is judged unreasonable.
    pub value_update_retries: u32,
    /// Ablation: keep an hourly plan, rewritten from the desire states at the top of each hour.
    pub hourly_plan: bool,
    /// How the candidates are asked for: free (the paper's equation 3) or one per company slot. Left out:
    /// free on model servers, slots on the embedded 135M model (measured: asked freely it proposed
    /// "Enjoy Your Life", "Choose the Right Activities", "Select a Fun Activity" at every step).
    pub proposal: Option<ProposalMode>,
    /// Characters of memory a prompt may carry: the recent steps verbatim plus a model-written summary of
    /// the older ones, together at most this long.
    pub memory_chars: usize,
}

/// How the planner asks for its N candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProposalMode {
    /// N activities of the model's choosing (the paper's equation 3).
    Free,
    /// One activity per labelled slot: with each person present in turn, and alone. An aid for small models,
    /// which otherwise propose the same company N times.
    Slots,
}

impl Default for D2aOptions {
    fn default() -> Self {
        Self {
            goal: "Choose proper activities to satisfy your desires in every dimension, using only what the \
                   environment provides."
                .into(),
            width: 3,
            description: DescriptionMode::Llm,
            value_update_retries: 1,
            hourly_plan: false,
            proposal: None,
            memory_chars: 3000,
        }
    }
}

/// How numerical desire values reach the planner's prompts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DescriptionMode {
    /// The language model turns each value into a state sentence (the paper's method).
    Llm,
    /// A fixed sentence per dimension and value, from the dimension's `feeling` and an intensity word for
    /// the value (no model call).
    Table,
    /// Numbers only, with each dimension's scale and direction (the paper's "no qualitative description"
    /// ablation).
    Numbers,
}

/// One desire dimension.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dimension {
    /// Name as used in prompts and traces, e.g. `social connectivity`.
    pub name: String,
    /// The character trait that sets its expected value and decay, e.g. `sociable`.
    #[serde(rename = "trait")]
    pub trait_word: String,
    /// True where lower is better (hunger, thirst, sleepiness).
    #[serde(default)]
    pub lower_is_better: bool,
    /// How the expected value follows from the trait degree.
    pub expected: ExpectedRule,
    /// What 0 and 10 mean (the paper's value description), the anchor of every state sentence.
    pub description: String,
    /// The feeling that a value of 10 means, as an adjective ("hungry", "socially connected"): the table
    /// descriptions and the numbers' scale say it. Defaults to the dimension's name.
    #[serde(default)]
    pub feeling: String,
}

impl Dimension {
    /// The feeling a high value means.
    pub fn feeling(&self) -> &str {
        if self.feeling.trim().is_empty() {
            &self.name
        } else {
            &self.feeling
        }
    }
}

/// The paper's expected-value table (appendix "Algorithm to calculate expected value").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExpectedRule {
    /// `3 - degree` (hunger, thirst).
    ThreeMinusDegree,
    /// `7 + degree` (every other dimension).
    SevenPlusDegree,
    /// A fixed value (sleepiness 3, passion 8).
    Fixed(f64),
}

impl ExpectedRule {
    /// The expected value for a trait of this degree.
    pub fn expected(self, degree: Degree) -> f64 {
        match self {
            Self::ThreeMinusDegree => 3.0 - degree.per_hour(),
            Self::SevenPlusDegree => 7.0 + degree.per_hour(),
            Self::Fixed(v) => v,
        }
    }
}

/// Adverb of degree of a trait; also the decay rate per hour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Degree {
    /// 2.0 per hour.
    Extremely,
    /// 1.5 per hour.
    Quite,
    /// 1.0 per hour.
    Moderately,
    /// 0.5 per hour.
    Slightly,
}

impl Degree {
    /// Every degree, for seeded draws.
    pub const ALL: [Degree; 4] = [Degree::Extremely, Degree::Quite, Degree::Moderately, Degree::Slightly];

    /// The paper's degree value: decay steps per hour.
    pub fn per_hour(self) -> f64 {
        match self {
            Self::Extremely => 2.0,
            Self::Quite => 1.5,
            Self::Moderately => 1.0,
            Self::Slightly => 0.5,
        }
    }

    /// The adverb as written in prompts.
    pub fn word(self) -> &'static str {
        match self {
            Self::Extremely => "extremely",
            Self::Quite => "quite",
            Self::Moderately => "moderately",
            Self::Slightly => "slightly",
        }
    }
}

/// What drives a participant. Every kind but `npc` stands in a desire-driven role: its desires are kept by the
/// value system (D2A reasons with them; the baselines and a human player are measured by them, hidden).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AgentKind {
    /// Desire-driven autonomous agent (value system + desire-driven planner).
    D2a,
    /// Background agent acting in character from goal, profile and backstory.
    Npc,
    /// Baseline: reasons, then acts, from the place, its goal and the time alone, as the reference's ReAct.
    React,
    /// Baseline: ReAct that also remembers the day (what it did and observed): not the reference's form, an
    /// option to measure what memory alone gives ReAct.
    ReactMemory,
    /// Baseline: keeps a prioritised task list made from its goal (BabyAGI).
    Babyagi,
    /// Baseline: habits and a motivation from its profile, a daily plan, re-planned when needed (LLMob).
    Llmob,
    /// A person at a terminal.
    Human,
}

impl AgentKind {
    /// Every kind, as `d2a run --agent NAME=KIND` accepts them.
    pub const ALL: [AgentKind; 7] = [
        AgentKind::D2a,
        AgentKind::Npc,
        AgentKind::React,
        AgentKind::ReactMemory,
        AgentKind::Babyagi,
        AgentKind::Llmob,
        AgentKind::Human,
    ];

    /// The kind as written in scenario files and traces.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::D2a => "d2a",
            Self::Npc => "npc",
            Self::React => "react",
            Self::ReactMemory => "react-memory",
            Self::Babyagi => "babyagi",
            Self::Llmob => "llmob",
            Self::Human => "human",
        }
    }

    /// Whether the value system keeps this participant's desires.
    pub fn is_desire_driven(self) -> bool {
        self != Self::Npc
    }
}

impl std::str::FromStr for AgentKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|k| k.as_str() == s).ok_or_else(|| {
            let all: Vec<&str> = Self::ALL.iter().map(|k| k.as_str()).collect();
            format!("{s:?} is not a kind of participant (one of {})", all.join(", "))
        })
    }
}

/// `NAME=KIND`: play one participant of the scenario as another kind for a run (`--agent Alice=babyagi`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KindOverride {
    /// The participant.
    pub name: String,
    /// The kind it plays as.
    pub kind: AgentKind,
}

impl std::str::FromStr for KindOverride {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (name, kind) = s.split_once('=').ok_or_else(|| format!("{s:?}: expected NAME=KIND, e.g. Alice=babyagi"))?;
        Ok(Self { name: name.trim().to_owned(), kind: kind.trim().parse()? })
    }
}

impl Scenario {
    /// Applies `--agent NAME=KIND` overrides; a name that is not a participant is an error naming it.
    pub fn override_kinds(&mut self, overrides: &[KindOverride]) -> Result<(), crate::ScenarioError> {
        for o in overrides {
            let p = self.participants.iter_mut().find(|p| p.name.as_str() == o.name).ok_or_else(|| {
                crate::ScenarioError::Invalid {
                    path: String::new(),
                    problems: vec![crate::Problem {
                        line: None,
                        key: "--agent".into(),
                        message: format!(
                            "{}={}: the scenario has no participant {:?}",
                            o.name,
                            o.kind.as_str(),
                            o.name
                        ),
                    }],
                }
            })?;
            p.kind = o.kind;
        }
        Ok(())
    }
}

/// One participant of the scenario (also the whole content of an NPC file).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Participant {
    /// Name, also its key-expression id.
    pub name: ParticipantName,
    /// What drives it.
    pub kind: AgentKind,
    /// Who it is.
    #[serde(default)]
    pub profile: String,
    /// What it wants (NPCs; a D2A agent gets the scenario's D2A goal).
    #[serde(default)]
    pub goal: String,
    /// Dated memories that shape the character.
    #[serde(default)]
    pub backstory: Vec<String>,
    /// Degree of each dimension's trait; dimensions left out are drawn from the run seed.
    #[serde(default)]
    pub traits: BTreeMap<String, Degree>,
    /// Initial value of each dimension; dimensions left out are drawn from the run seed in 0..=10.
    #[serde(default)]
    pub initial: BTreeMap<String, i32>,
    /// What this participant observes on its first turn, with `{name}`; empty: the scenario's `arrival`.
    #[serde(default)]
    pub arrival: String,
    /// Where this participant is at the start, as the GM's world record has it; empty: not known yet.
    #[serde(default)]
    pub location: String,
}

fn lowercase_first(s: &str) -> String {
    let mut c = s.chars();
    c.next().map(|f| f.to_lowercase().chain(c).collect()).unwrap_or_default()
}
