//! The GM's prompt templates (`gamemaster/prompts/*.j2`), compiled into the binary.

use crate::error::GmError;
use minijinja::Environment;
use serde::Serialize;
use std::sync::OnceLock;

const TEMPLATES: &[(&str, &str)] = &[
    ("resolve_system", include_str!("../prompts/resolve_system.j2")),
    ("resolve", include_str!("../prompts/resolve.j2")),
    ("resolve_small_system", include_str!("../prompts/resolve_small_system.j2")),
    ("resolve_small", include_str!("../prompts/resolve_small.j2")),
];

/// Renders the named template with `context`.
pub fn render(name: &'static str, context: impl Serialize) -> Result<String, GmError> {
    static ENV: OnceLock<Environment<'static>> = OnceLock::new();
    let env = ENV.get_or_init(|| {
        let mut env = Environment::new();
        env.set_trim_blocks(true);
        for (name, source) in TEMPLATES {
            env.add_template(name, source).expect("bundled templates are valid");
        }
        env
    });
    env.get_template(name)
        .and_then(|t| t.render(context))
        .map(|s| s.trim().to_owned())
        .map_err(|e| GmError::Template { name, message: format!("{e:#}") })
}
