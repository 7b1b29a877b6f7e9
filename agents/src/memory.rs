//! A participant's memory of its own activities and what it observed, with retrieval for the current turn.

use std::collections::VecDeque;

/// How many memories go into a prompt.
pub const RECALLED: usize = 8;

/// Past activities and observations, oldest first.
#[derive(Debug, Clone, Default)]
pub struct Memory {
    items: VecDeque<String>,
}

impl Memory {
    /// Remembers one line (already time-stamped by the caller).
    pub fn remember(&mut self, line: impl Into<String>) {
        self.items.push_back(line.into());
    }

    /// What matters for this turn, oldest first, at most [`RECALLED`]: the most recent half always, then
    /// older memories that mention `me` (someone addressed me), then the next most recent.
    pub fn recall(&self, me: &str) -> Vec<String> {
        let n = self.items.len();
        let keep = RECALLED.min(n);
        let recent_from = n.saturating_sub(RECALLED / 2);
        let mut chosen: std::collections::BTreeSet<usize> = (recent_from..n).collect();
        let older_mentions = (0..recent_from).rev().filter(|&i| self.items[i].contains(me));
        for i in older_mentions.chain((0..recent_from).rev()) {
            if chosen.len() >= keep {
                break;
            }
            chosen.insert(i);
        }
        chosen.into_iter().map(|i| self.items[i].clone()).collect()
    }

    /// Replaces every memory (restoring after a restart).
    pub fn replace(&mut self, items: &[String]) {
        self.items = items.iter().cloned().collect();
    }

    /// Every memory, oldest first.
    pub fn all(&self) -> impl Iterator<Item = &String> {
        self.items.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recall_keeps_recent_and_addressed() {
        let mut m = Memory::default();
        m.remember("Bob greeted Charlie");
        m.remember("Alice waved at Charlie");
        for i in 0..10 {
            m.remember(format!("filler {i}"));
        }
        let r = m.recall("Charlie");
        assert_eq!(r.len(), RECALLED);
        assert_eq!(r.last().unwrap(), "filler 9");
        assert!(r.iter().any(|l| l == "Alice waved at Charlie"));
    }
}
