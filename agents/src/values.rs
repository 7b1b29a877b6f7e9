//! The value system's numbers (paper section 4.1-4.2 and the appendix tables): traits, expected values,
//! decay and dissatisfaction. Values are integers 0..=10; hunger, thirst and sleepiness are better low.

use crate::random::rng_for;
use bus_schema::{DesireReading, DesireReport};
use rand::Rng;
use scenario::{Degree, Dimension, Participant, Scenario};

/// One desire dimension of one agent.
#[derive(Debug, Clone)]
pub struct DesireState {
    /// The scenario's definition.
    pub dimension: Dimension,
    /// The trait degree, fixed in the scenario or drawn from the run seed.
    pub degree: Degree,
    /// What this agent wants the value to be.
    pub expected: f64,
    /// The current value, 0..=10.
    pub value: i32,
}

/// How far a value falls short of its expected value, counted in its bad direction.
pub fn shortfall(value: i32, expected: f64, lower_is_better: bool) -> f64 {
    let v = f64::from(value);
    if lower_is_better {
        (v - expected).max(0.0)
    } else {
        (expected - v).max(0.0)
    }
}

/// The chance per step that a value worsens by 1: degree per hour spread over the steps of an hour.
pub fn decay_probability(degree: Degree, step_minutes: u32) -> f64 {
    (degree.per_hour() / (60.0 / f64::from(step_minutes))).min(1.0)
}

/// `value` of `d` after step `step`'s decay draw.
fn decayed(d: &DesireState, value: i32, step_minutes: u32, seed: u64, name: &str, step: u32) -> i32 {
    let p = decay_probability(d.degree, step_minutes);
    if rng_for(seed, name, step, &format!("decay:{}", d.dimension.name)).random_bool(p) {
        worsen(value, d.dimension.lower_is_better)
    } else {
        value
    }
}

/// All desire dimensions of one agent.
#[derive(Debug, Clone)]
pub struct ValueSystem {
    /// The dimensions, in the scenario's order.
    pub desires: Vec<DesireState>,
    step_minutes: u32,
}

impl ValueSystem {
    /// Sets up traits, expected and initial values: fixed where the scenario says, else drawn from the seed.
    pub fn new(scenario: &Scenario, me: &Participant, seed: u64) -> Self {
        let name = me.name.as_str();
        let desires = scenario
            .dimensions
            .iter()
            .map(|d| {
                let degree = me.traits.get(&d.name).copied().unwrap_or_else(|| {
                    Degree::ALL[rng_for(seed, name, 0, &format!("trait:{}", d.name)).random_range(0..Degree::ALL.len())]
                });
                let value = me
                    .initial
                    .get(&d.name)
                    .copied()
                    .unwrap_or_else(|| rng_for(seed, name, 0, &format!("initial:{}", d.name)).random_range(0..=10));
                DesireState { expected: d.expected.expected(degree), dimension: d.clone(), degree, value }
            })
            .collect();
        Self { desires, step_minutes: scenario.step_minutes }
    }

    /// Quantitative value deduction at the start of a step: each value worsens by 1 with its probability.
    pub fn decay(&mut self, seed: u64, name: &str, step: u32) {
        let step_minutes = self.step_minutes;
        for d in &mut self.desires {
            d.value = decayed(d, d.value, step_minutes, seed, name, step);
        }
    }

    /// What `value` of desire `d` becomes when step `step` decays it: the same draw [`decay`](Self::decay)
    /// makes, so a caller can know it before the decay runs (to describe the value ahead of time).
    pub fn decayed(&self, d: &DesireState, value: i32, seed: u64, name: &str, step: u32) -> i32 {
        decayed(d, value, self.step_minutes, seed, name, step)
    }

    /// The paper's dissatisfaction: the sum of shortfalls.
    pub fn dissatisfaction(&self) -> f64 {
        self.desires.iter().map(|d| shortfall(d.value, d.expected, d.dimension.lower_is_better)).sum()
    }

    /// The state as reported on the bus and in the trace, with the descriptions the agent used.
    pub fn report(&self, descriptions: &[String]) -> DesireReport {
        DesireReport {
            readings: self
                .desires
                .iter()
                .enumerate()
                .map(|(i, d)| DesireReading {
                    dimension: d.dimension.name.clone(),
                    value: d.value,
                    expected: d.expected,
                    lower_is_better: d.dimension.lower_is_better,
                    description: descriptions.get(i).cloned().unwrap_or_default(),
                })
                .collect(),
            dissatisfaction: self.dissatisfaction(),
        }
    }
}

/// One step toward the bad end of the scale, staying in 0..=10.
pub fn worsen(value: i32, lower_is_better: bool) -> i32 {
    if lower_is_better {
        (value + 1).min(10)
    } else {
        (value - 1).max(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scenario::ExpectedRule;

    #[test]
    fn expected_values_follow_the_paper_table() {
        assert_eq!(ExpectedRule::ThreeMinusDegree.expected(Degree::Extremely), 1.0);
        assert_eq!(ExpectedRule::ThreeMinusDegree.expected(Degree::Slightly), 2.5);
        assert_eq!(ExpectedRule::SevenPlusDegree.expected(Degree::Extremely), 9.0);
        assert_eq!(ExpectedRule::SevenPlusDegree.expected(Degree::Quite), 8.5);
        assert_eq!(ExpectedRule::Fixed(3.0).expected(Degree::Quite), 3.0);
    }

    #[test]
    fn shortfall_counts_only_the_bad_direction() {
        assert_eq!(shortfall(5, 2.5, true), 2.5);
        assert_eq!(shortfall(1, 2.5, true), 0.0);
        assert_eq!(shortfall(3, 9.0, false), 6.0);
        assert_eq!(shortfall(10, 9.0, false), 0.0);
    }

    #[test]
    fn decay_probability_per_step() {
        assert_eq!(decay_probability(Degree::Extremely, 20), 2.0 / 3.0);
        assert_eq!(decay_probability(Degree::Slightly, 20), 0.5 / 3.0);
        assert_eq!(decay_probability(Degree::Extremely, 60), 1.0);
    }

    #[test]
    fn decay_frequency_matches_probability_within_one_percent() {
        for degree in Degree::ALL {
            let p = decay_probability(degree, 20);
            let hits = (0..10_000u32).filter(|&step| rng_for(42, "Alice", step, "decay:hunger").random_bool(p)).count();
            let freq = hits as f64 / 10_000.0;
            assert!((freq - p).abs() < 0.01, "{degree:?}: frequency {freq} vs p {p}");
        }
    }

    fn party() -> Scenario {
        scenario::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml")))
            .unwrap()
    }

    #[test]
    fn the_same_seed_draws_the_same_traits_and_values() {
        let s = party();
        let mut alice = s.participant("Alice").unwrap().clone();
        alice.traits.clear();
        alice.initial.clear();
        let draw = |seed| {
            let v = ValueSystem::new(&s, &alice, seed);
            v.desires.iter().map(|d| (d.degree, d.value)).collect::<Vec<_>>()
        };
        assert_eq!(draw(17), draw(17));
        assert_ne!(draw(17), draw(18), "another seed draws another agent");
        assert!(draw(17).iter().all(|(_, v)| (0..=10).contains(v)));
    }

    #[test]
    fn fixed_traits_and_values_come_from_the_scenario() {
        let s = party();
        let v = ValueSystem::new(&s, s.participant("Alice").unwrap(), 1);
        let social = v.desires.iter().find(|d| d.dimension.name == "social connectivity").unwrap();
        assert_eq!((social.degree, social.expected, social.value), (Degree::Extremely, 9.0, 1));
        let hunger = v.desires.iter().find(|d| d.dimension.name == "hunger").unwrap();
        assert_eq!((hunger.degree, hunger.expected, hunger.value), (Degree::Slightly, 2.5, 1));
    }

    #[test]
    fn dissatisfaction_of_hand_made_states() {
        let s = party();
        let mut v = ValueSystem::new(&s, s.participant("Alice").unwrap(), 1);
        // Paper's case study start: hunger 1 (ok), thirst 1 (ok), comfort 9 vs 7.5 (ok), sleepiness 1 vs 3 (ok),
        // joy 9 vs 7.5, spiritual 9 vs 7.5, and four extremely-held desires at 1 vs 9: 4 x 8 = 32.
        assert_eq!(v.dissatisfaction(), 32.0);
        for d in &mut v.desires {
            d.value = 10;
        }
        // All at 10: only the lower-is-better ones fall short: hunger 7.5 + thirst 7.5 + sleepiness 7.
        assert_eq!(v.dissatisfaction(), 22.0);
        let report = v.report(&[]);
        assert_eq!(report.dissatisfaction, 22.0);
        assert_eq!(report.readings.len(), 10);
    }

    #[test]
    fn worsen_respects_direction_and_bounds() {
        assert_eq!(worsen(3, true), 4);
        assert_eq!(worsen(10, true), 10);
        assert_eq!(worsen(3, false), 2);
        assert_eq!(worsen(0, false), 0);
    }
}
