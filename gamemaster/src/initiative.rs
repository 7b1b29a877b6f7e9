//! The order in which a step's actions are resolved (Concordia's randomised initiative): drawn from (seed,
//! step), so a restarted GM draws it again, and split into groups of actions that touch each other (one names
//! another's actor, directly or through a chain). Within a group each resolution sees the outcomes before it;
//! groups share nothing, so they are resolved at the same time and a step's critical path is its longest
//! group, not the whole party.

use bus_schema::Action;
use rand::seq::SliceRandom;

/// The step's actions in initiative order.
pub fn order(mut actions: Vec<Action>, seed: u64, step: u32) -> Vec<Action> {
    actions.shuffle(&mut scenario::draw::rng_for(seed, "gm", step, "initiative"));
    actions
}

/// Indexes into `ordered`, grouped by touching actions; each group in initiative order, the groups by
/// their first member.
pub fn groups(ordered: &[Action]) -> Vec<Vec<usize>> {
    let n = ordered.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (&ordered[i], &ordered[j]);
            if b.id.agent.is_named_in(&a.text) || a.id.agent.is_named_in(&b.text) {
                let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
                parent[ri.max(rj)] = ri.min(rj);
            }
        }
    }
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut group_of_root: Vec<Option<usize>> = vec![None; n];
    for i in 0..n {
        let r = root(&mut parent, i);
        match group_of_root[r] {
            Some(g) => groups[g].push(i),
            None => {
                group_of_root[r] = Some(groups.len());
                groups.push(vec![i]);
            }
        }
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus_schema::{ActionId, InstanceId, ParticipantName, RunId};

    fn action(agent: &str, text: &str) -> Action {
        Action {
            id: ActionId { run: RunId::new("r").unwrap(), agent: ParticipantName::new(agent).unwrap(), step: 1 },
            instance: InstanceId::new("i").unwrap(),
            text: text.into(),
            settled: None,
            acted_on: None,
            usage: Vec::new(),
            reasoning: None,
        }
    }

    #[test]
    fn actions_that_name_each_other_share_a_group_and_others_stand_alone() {
        let ordered = [
            action("Charlie", "Take photos"),
            action("Alice", "Dance with Bob"),
            action("Dave", "Sell lemonade to Eve"),
            action("Bob", "Walk to the bar"),
            action("Eve", "Rest"),
            action("Frank", "Ask Alice about Bob"),
        ];
        assert_eq!(groups(&ordered), vec![vec![0], vec![1, 3, 5], vec![2, 4]]);
    }

    #[test]
    fn the_order_is_drawn_from_seed_and_step() {
        let acts = || (0..6).map(|i| action(&format!("P{i}"), "x")).collect::<Vec<_>>();
        let names = |v: Vec<Action>| v.into_iter().map(|a| a.id.agent.to_string()).collect::<Vec<_>>();
        assert_eq!(names(order(acts(), 3, 2)), names(order(acts(), 3, 2)));
        assert_ne!(names(order(acts(), 3, 2)), names(order(acts(), 3, 3)), "another step, another order");
    }
}
