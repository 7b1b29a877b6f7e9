//! Prompt templates are files (`agents/prompts/*.j2`), compiled into the binary so it runs from anywhere.

use crate::error::AgentError;
use minijinja::Environment;
use serde::Serialize;
use std::sync::OnceLock;

const TEMPLATES: &[(&str, &str)] = &[
    ("d2a_system", include_str!("../prompts/d2a_system.j2")),
    ("d2a_value_system", include_str!("../prompts/d2a_value_system.j2")),
    ("context", include_str!("../prompts/context.j2")),
    ("describe", include_str!("../prompts/describe.j2")),
    ("propose", include_str!("../prompts/propose.j2")),
    ("imagine", include_str!("../prompts/imagine.j2")),
    ("select", include_str!("../prompts/select.j2")),
    ("event", include_str!("../prompts/event.j2")),
    ("rate", include_str!("../prompts/rate.j2")),
    ("check", include_str!("../prompts/check.j2")),
    ("reflect", include_str!("../prompts/reflect.j2")),
    ("npc_system", include_str!("../prompts/npc_system.j2")),
    ("npc_act", include_str!("../prompts/npc_act.j2")),
    ("plan", include_str!("../prompts/plan.j2")),
    ("summarize", include_str!("../prompts/summarize.j2")),
    ("observed", include_str!("../prompts/observed.j2")),
    ("react", include_str!("../prompts/react.j2")),
    ("baseline_system", include_str!("../prompts/baseline_system.j2")),
    ("babyagi_habits", include_str!("../prompts/babyagi_habits.j2")),
    ("babyagi_analyze", include_str!("../prompts/babyagi_analyze.j2")),
    ("babyagi_init", include_str!("../prompts/babyagi_init.j2")),
    ("babyagi_create", include_str!("../prompts/babyagi_create.j2")),
    ("babyagi_prioritize", include_str!("../prompts/babyagi_prioritize.j2")),
    ("llmob_habits", include_str!("../prompts/llmob_habits.j2")),
    ("llmob_motivation", include_str!("../prompts/llmob_motivation.j2")),
    ("llmob_plan", include_str!("../prompts/llmob_plan.j2")),
    ("llmob_replan", include_str!("../prompts/llmob_replan.j2")),
    ("llmob_act", include_str!("../prompts/llmob_act.j2")),
];

fn env() -> &'static Environment<'static> {
    static ENV: OnceLock<Environment<'static>> = OnceLock::new();
    ENV.get_or_init(|| {
        let mut env = Environment::new();
        env.set_trim_blocks(true);
        for (name, source) in TEMPLATES {
            env.add_template(name, source).expect("bundled templates are valid");
        }
        env
    })
}

/// Renders the named template with `context`.
pub fn render(name: &'static str, context: impl Serialize) -> Result<String, AgentError> {
    env()
        .get_template(name)
        .and_then(|t| t.render(context))
        .map(|s| s.trim().to_owned())
        .map_err(|e| AgentError::Template { name, message: format!("{e:#}") })
}

#[cfg(test)]
mod tests {
    use super::*;
    use minijinja::context;

    #[test]
    fn every_template_compiles_and_renders() {
        let ctx = context! {
            name => "Alice", environment => "a park", profile => "p", goal => "g", facilities => vec!["tea"],
            roster => vec!["Alice", "Bob"], start => "09:00 AM", end => "09:20 AM", minutes => 20,
            memory => Vec::<String>::new(), desires => Vec::<String>::new(), width => 3, activity => "x",
            keys => "{}", candidates => Vec::<String>::new(), anchor => "a", dimension => "hunger", value => 3,
            previous => 2, current => 3, action => "eat", outcome => "ate", reflections => vec!["r"],
            options => Vec::<String>::new(), backstory => vec!["b"], plan => "", labels => vec!["1. alone"],
            example => "{}", traits => vec!["Alice is extremely sociable"], summary => "s", lines => vec!["l"],
            max_chars => 100, slotted => false, tasks => vec!["t"], current => "c", result => "r", count => 3,
            habits => "h", motivation => "m", situation => vec!["s"], observed => vec!["o"],
            analyses => vec!["a"], remembers => true, others => vec!["Bob waves"],
        };
        for (name, _) in TEMPLATES {
            let text = render(name, &ctx).unwrap();
            assert!(!text.is_empty(), "{name} rendered empty");
        }
        assert!(render("propose", &ctx).unwrap().contains("nothing yet"));
    }
}
