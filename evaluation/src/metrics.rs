//! The paper's numbers (section 6.3.2): dissatisfaction per step from delta^0 (the initial values'
//! dissatisfaction), in total and per dimension, and each desire's trajectory, with mean and spread across
//! trials.

use crate::trace::Record;
use serde::Serialize;
use std::collections::BTreeMap;

/// Dimensions where lower is better (the value system's rule; every other dimension wants more).
pub const LOWER_IS_BETTER: [&str; 3] = ["hunger", "thirst", "sleepiness"];

/// The shortfall of `value` from `expected`, in the dimension's bad direction (never negative).
pub fn shortfall(dimension: &str, value: f64, expected: f64) -> f64 {
    let gap = if LOWER_IS_BETTER.contains(&dimension) { value - expected } else { expected - value };
    gap.max(0.0)
}

/// One point of a curve: the mean and the spread of the trials' values at one step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Point {
    /// Step 0 is the initial state.
    pub step: u32,
    /// Mean across trials.
    pub mean: f64,
    /// Population standard deviation across trials (0 for one trial).
    pub std: f64,
    /// Trials with a value at this step.
    pub trials: usize,
}

/// Mean and population standard deviation of `values` (None when empty).
pub fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// One participant's series over one trial: step -> value.
pub type Series = BTreeMap<u32, f64>;

/// Folds per-trial series into a curve of mean and spread per step.
pub fn curve(series: &[Series]) -> Vec<Point> {
    let mut by_step: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for s in series {
        for (step, v) in s {
            by_step.entry(*step).or_default().push(*v);
        }
    }
    by_step
        .into_iter()
        .filter_map(|(step, vs)| mean_std(&vs).map(|(mean, std)| Point { step, mean, std, trials: vs.len() }))
        .collect()
}

/// Total dissatisfaction per step of one participant's records (one trial), step 0 being delta^0.
pub fn total_series(records: &[&Record]) -> Series {
    let mut s = Series::new();
    for r in records {
        if let Some(d0) = r.initial_dissatisfaction.filter(|_| r.step == 1) {
            s.insert(0, d0);
        }
        if let Some(d) = r.dissatisfaction {
            s.insert(r.step, d);
        }
    }
    s
}

/// Dissatisfaction per dimension per step (one trial), step 0 from the initial values against the
/// expected ones.
pub fn dimension_series(records: &[&Record]) -> BTreeMap<String, Series> {
    let mut out: BTreeMap<String, Series> = BTreeMap::new();
    for r in records {
        if let (1, Some(initial), Some(expected)) = (r.step, &r.initial_desires, &r.expected) {
            for (dim, v) in initial {
                if let Some(e) = expected.get(dim) {
                    out.entry(dim.clone()).or_default().insert(0, shortfall(dim, f64::from(*v), *e));
                }
            }
        }
        for (dim, gap) in r.dissatisfaction_by_dimension.iter().flatten() {
            out.entry(dim.clone()).or_default().insert(r.step, *gap);
        }
    }
    out
}

/// Each desire's value per step (one trial), step 0 the initial value.
pub fn desire_series(records: &[&Record]) -> BTreeMap<String, Series> {
    let mut out: BTreeMap<String, Series> = BTreeMap::new();
    for r in records {
        if let Some(initial) = r.initial_desires.as_ref().filter(|_| r.step == 1) {
            for (dim, v) in initial {
                out.entry(dim.clone()).or_default().insert(0, f64::from(*v));
            }
        }
        for (dim, v) in r.desires.iter().flatten() {
            out.entry(dim.clone()).or_default().insert(r.step, f64::from(*v));
        }
    }
    out
}

/// The expected value of each desire (the latest record's; traits do not change within a run).
pub fn expected(records: &[&Record]) -> BTreeMap<String, f64> {
    records.iter().rev().find_map(|r| r.expected.clone()).unwrap_or_default()
}

/// The curves of one group across its trials.
#[derive(Debug, Clone, Serialize)]
pub struct GroupCurves {
    /// Total dissatisfaction.
    pub total: Vec<Point>,
    /// Dissatisfaction per dimension.
    pub by_dimension: BTreeMap<String, Vec<Point>>,
    /// Each desire's value.
    pub desires: BTreeMap<String, Vec<Point>>,
    /// Each desire's expected value (mean over trials).
    pub expected: BTreeMap<String, f64>,
}

impl GroupCurves {
    /// The curves of a participant over trials (each entry: that participant's records in one trial).
    pub fn of(trials: &[Vec<&Record>]) -> Self {
        let total = curve(&trials.iter().map(|t| total_series(t)).collect::<Vec<_>>());
        let per = |f: fn(&[&Record]) -> BTreeMap<String, Series>| {
            let mut by: BTreeMap<String, Vec<Series>> = BTreeMap::new();
            for t in trials {
                for (dim, s) in f(t) {
                    by.entry(dim).or_default().push(s);
                }
            }
            by.into_iter().map(|(d, ss)| (d, curve(&ss))).collect::<BTreeMap<_, _>>()
        };
        let mut expected_values: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for t in trials {
            for (d, e) in expected(t) {
                expected_values.entry(d).or_default().push(e);
            }
        }
        let expected = expected_values.into_iter().filter_map(|(d, es)| mean_std(&es).map(|(m, _)| (d, m))).collect();
        Self { total, by_dimension: per(dimension_series), desires: per(desire_series), expected }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::parse;
    use std::path::Path;

    fn record(step: u32, d: f64, hunger: i32, joy: i32, initial: Option<(i32, i32, f64)>) -> Record {
        let mut json = serde_json::json!({
            "run": "r", "step": step, "agent": "Alice", "kind": "d2a", "start": "09:00 AM", "end": "09:20 AM",
            "action": "x", "llm": {}, "dissatisfaction": d,
            "desires": {"hunger": hunger, "joyfulness": joy},
            "expected": {"hunger": 2.0, "joyfulness": 8.0},
            "dissatisfaction_by_dimension": {"hunger": (f64::from(hunger) - 2.0).max(0.0), "joyfulness": (8.0 - f64::from(joy)).max(0.0)},
        });
        if let Some((h, j, d0)) = initial {
            json["initial_desires"] = serde_json::json!({"hunger": h, "joyfulness": j});
            json["initial_dissatisfaction"] = serde_json::json!(d0);
        }
        parse(Path::new("t"), &json.to_string()).unwrap().remove(0)
    }

    #[test]
    fn shortfall_counts_only_the_bad_direction() {
        assert_eq!(shortfall("hunger", 5.0, 2.0), 3.0);
        assert_eq!(shortfall("hunger", 1.0, 2.0), 0.0, "less hunger than expected is no shortfall");
        assert_eq!(shortfall("joyfulness", 5.0, 8.0), 3.0);
        assert_eq!(shortfall("joyfulness", 9.0, 8.0), 0.0);
    }

    #[test]
    fn mean_and_population_spread() {
        assert_eq!(mean_std(&[]), None);
        assert_eq!(mean_std(&[4.0]), Some((4.0, 0.0)));
        let (m, s) = mean_std(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!((m, s), (5.0, 2.0));
    }

    #[test]
    fn curves_start_at_delta_zero_and_average_across_trials() {
        // Trial 1: initial hunger 6 (4 over 2), joy 2 (6 under 8): delta^0 = 10.
        let t1 = [record(1, 7.0, 5, 4, Some((6, 2, 10.0))), record(2, 3.0, 3, 6, None)];
        // Trial 2: the same start; step 1 ends worse.
        let t2 = [record(1, 9.0, 6, 3, Some((6, 2, 10.0))), record(2, 5.0, 4, 5, None)];
        let trials = vec![t1.iter().collect::<Vec<_>>(), t2.iter().collect()];
        let c = GroupCurves::of(&trials);
        let steps: Vec<_> = c.total.iter().map(|p| (p.step, p.mean, p.std, p.trials)).collect();
        assert_eq!(steps, vec![(0, 10.0, 0.0, 2), (1, 8.0, 1.0, 2), (2, 4.0, 1.0, 2)]);
        // Per dimension, step 0 comes from the initial values against the expected ones.
        let hunger: Vec<_> = c.by_dimension["hunger"].iter().map(|p| (p.step, p.mean)).collect();
        assert_eq!(hunger, vec![(0, 4.0), (1, 3.5), (2, 1.5)]);
        let joy: Vec<_> = c.by_dimension["joyfulness"].iter().map(|p| (p.step, p.mean)).collect();
        assert_eq!(joy, vec![(0, 6.0), (1, 4.5), (2, 2.5)]);
        let joy_values: Vec<_> = c.desires["joyfulness"].iter().map(|p| (p.step, p.mean)).collect();
        assert_eq!(joy_values, vec![(0, 2.0), (1, 3.5), (2, 5.5)]);
        assert_eq!(c.expected["joyfulness"], 8.0);
    }

    #[test]
    fn a_trial_that_stopped_early_leaves_later_steps_to_the_others() {
        let t1 = [record(1, 7.0, 5, 4, Some((6, 2, 10.0)))];
        let t2 = [record(1, 9.0, 6, 3, Some((6, 2, 10.0))), record(2, 5.0, 4, 5, None)];
        let c = GroupCurves::of(&[t1.iter().collect(), t2.iter().collect()]);
        let last = c.total.last().unwrap();
        assert_eq!((last.step, last.mean, last.trials), (2, 5.0, 1));
    }
}
