//! A participant's memory of the day (the paper's a_{0:t-1} and o_{0:t-1}): the most recent lines verbatim
//! plus a running summary of everything older, together within a budget in characters.
//!
//! Every line is time-stamped by the caller in one form (`[09:20 AM] ...`). When the lines outgrow their
//! share of the budget, the oldest are folded into the summary; a desire-driven agent asks the model to
//! write the new summary (as the reference's observation summary does), a background agent simply lets the
//! oldest lines go. The summary is kept to its share as well, so a prompt's memory never exceeds the budget.

use bus_schema::Turn;
use scenario::Scenario;
use std::collections::VecDeque;

/// The part of the budget the verbatim lines may use; the summary gets the rest.
const RECENT_SHARE: f64 = 0.6;

/// Past activities and observations.
#[derive(Debug, Clone, PartialEq)]
pub struct Memory {
    recent: VecDeque<String>,
    summary: String,
    budget: usize,
}

/// The oldest lines that no longer fit verbatim, to be folded into the summary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fold {
    /// The summary so far (empty at first).
    pub summary: String,
    /// The lines to fold, oldest first.
    pub lines: Vec<String>,
    /// Longest summary that fits, in characters.
    pub max_chars: usize,
}

impl Memory {
    /// An empty memory whose prompts carry at most `budget` characters.
    pub fn new(budget: usize) -> Self {
        Self { recent: VecDeque::new(), summary: String::new(), budget }
    }

    /// Remembers one line (already time-stamped by the caller).
    pub fn remember(&mut self, line: impl Into<String>) {
        self.recent.push_back(line.into());
    }

    /// The verbatim lines, oldest first.
    pub fn recent(&self) -> impl Iterator<Item = &String> {
        self.recent.iter()
    }

    /// What `name` chose to do last, as its "chose to" line remembers it (None before its first choice, or
    /// once that line is folded into the summary).
    pub fn last_choice(&self, name: &str) -> Option<&str> {
        let marker = format!("] {name} chose to: ");
        self.recent.iter().rev().find_map(|l| l.split_once(&marker).map(|(_, text)| text))
    }

    /// The summary of everything older than the verbatim lines (empty while everything fits verbatim).
    pub fn summary(&self) -> &str {
        &self.summary
    }

    /// Characters a prompt would carry now.
    pub fn chars(&self) -> usize {
        self.summary.chars().count() + self.recent.iter().map(|l| l.chars().count()).sum::<usize>()
    }

    fn recent_cap(&self) -> usize {
        (self.budget as f64 * RECENT_SHARE) as usize
    }

    /// How many of the oldest lines must go so that the newest fit their share (at least the newest line
    /// stays, cut to the share if it alone is longer).
    fn overflow(&self) -> usize {
        let cap = self.recent_cap();
        let mut used = 0;
        let mut keep = 0;
        for line in self.recent.iter().rev() {
            used += line.chars().count();
            if used > cap && keep > 0 {
                break;
            }
            keep += 1;
        }
        self.recent.len() - keep
    }

    /// The lines to fold into the summary, when the memory has outgrown its budget. With no lines to fold
    /// (only the newest line is too long), folding just cuts that line.
    pub fn to_fold(&self) -> Option<Fold> {
        if self.chars() <= self.budget && self.recent_chars() <= self.recent_cap() {
            return None;
        }
        let n = self.overflow();
        let lines: Vec<String> = self.recent.iter().take(n).cloned().collect();
        // The summary keeps to its share, so it is never cut later when newer lines use theirs.
        let max_chars = self.budget - self.recent_cap();
        Some(Fold { summary: self.summary.clone(), lines, max_chars })
    }

    /// Replaces the folded lines by `summary` (cut to fit), and cuts a newest line that alone is too long.
    pub fn fold(&mut self, fold: &Fold, summary: &str) {
        self.recent.drain(..fold.lines.len().min(self.recent.len()));
        self.summary = cut(summary.trim(), fold.max_chars);
        let cap = self.recent_cap();
        if let Some(last) = self.recent.back_mut() {
            if last.chars().count() > cap {
                *last = cut(last, cap);
            }
        }
    }

    /// Lets the oldest lines go without a summary (background agents).
    pub fn forget_overflow(&mut self) {
        if let Some(fold) = self.to_fold() {
            let keep = self.summary.clone();
            self.fold(&fold, &keep);
        }
    }

    fn recent_chars(&self) -> usize {
        self.recent.iter().map(|l| l.chars().count()).sum()
    }

    /// Restores a saved memory (after a restart).
    pub fn restore(&mut self, recent: &[String], summary: &str) {
        self.recent = recent.iter().cloned().collect();
        self.summary = summary.to_owned();
    }
}

/// Remembers what the turn tells, time-stamped as every memory is (`[09:20 AM] ...`): the outcome of my
/// last action and what I perceived of the others (the GM stamps perceptions itself).
pub fn observe(memory: &mut Memory, scenario: &Scenario, turn: &Turn) {
    if let Some(o) = &turn.last_outcome {
        let at = scenario.start.plus(o.step.saturating_sub(1).saturating_mul(scenario.step_minutes)).label();
        memory.remember(format!("[{at}] {}", o.text));
    }
    for p in &turn.perceptions {
        memory.remember(p.clone());
    }
}

/// `text` cut to at most `max` characters, at a word boundary where there is one, marked with an ellipsis.
fn cut(text: &str, max: usize) -> String {
    if text.chars().count() <= max {
        return text.to_owned();
    }
    let head: String = text.chars().take(max.saturating_sub(1)).collect();
    let head = match head.rfind(' ') {
        Some(i) if i > head.len() / 2 => &head[..i],
        _ => head.as_str(),
    };
    format!("{head}…")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn day(memory: &mut Memory, steps: u32) -> Vec<usize> {
        let mut sizes = Vec::new();
        for step in 0..steps {
            let minutes = 9 * 60 + step * 20;
            let at = format!("[{:02}:{:02}]", minutes / 60, minutes % 60);
            memory.remember(format!("{at} Alice chose to: walk to the juice bar and order a fresh orange juice"));
            memory.remember(format!("{at} Bob greets the guests in the networking lounge with a big smile"));
            if let Some(fold) = memory.to_fold().filter(|f| !f.lines.is_empty()) {
                // A stand-in summariser: keeps the summary's first line and adds the newest folded one.
                let first = fold.summary.lines().next().unwrap_or(&fold.lines[0]).to_owned();
                let summary = format!("{first}\n{}", fold.lines.last().unwrap());
                memory.fold(&fold, &summary);
            }
            sizes.push(memory.chars());
        }
        sizes
    }

    #[test]
    fn a_whole_day_stays_within_the_budget_and_keeps_its_first_step_in_the_summary() {
        let mut memory = Memory::new(600);
        let sizes = day(&mut memory, 24);
        assert!(sizes.iter().all(|&s| s <= 600), "sizes {sizes:?}");
        assert!(memory.summary().starts_with("[09:00]"), "summary: {}", memory.summary());
        assert!(memory.recent().last().unwrap().starts_with("[16:40]"));
    }

    #[test]
    fn nothing_is_folded_while_everything_fits() {
        let mut memory = Memory::new(3000);
        day(&mut memory, 3);
        assert_eq!(memory.summary(), "");
        assert_eq!(memory.recent().count(), 6);
        assert_eq!(memory.to_fold(), None);
    }

    #[test]
    fn a_single_overlong_line_is_cut_to_fit() {
        let mut memory = Memory::new(400);
        memory.remember("x".repeat(1000));
        let fold = memory.to_fold().expect("too long");
        assert!(fold.lines.is_empty(), "the newest line stays verbatim");
        memory.fold(&fold, "");
        assert!(memory.chars() <= 400, "{}", memory.chars());
    }

    #[test]
    fn forgetting_drops_the_oldest_lines() {
        let mut memory = Memory::new(400);
        for i in 0..20 {
            memory.remember(format!("[09:{i:02}] line number {i} with some words in it"));
            memory.forget_overflow();
        }
        assert!(memory.chars() <= 400);
        assert!(memory.recent().last().unwrap().contains("number 19"));
        assert!(!memory.recent().any(|l| l.contains("number 0 ")));
    }
}
