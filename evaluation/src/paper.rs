//! The paper's figures and tables a report makes. Each experiment spec names the items of the paper its
//! runs make (`[[paper]]` in `experiments/*.toml`), `d2a experiment` copies them into its
//! `experiment.json`, and `d2a report` puts the paper's number and caption on those figures and lists every
//! item at the top of the page, saying which could not be made and why. Kept in the specs, not in code, so
//! that a user's own experiment can say which figure of theirs it reproduces.

use crate::error::EvalError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The file of an experiment directory that carries its items.
pub const EXPERIMENT_FILE: &str = "experiment.json";

/// Which of the report's figures (or tables) an item of the paper is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Made {
    /// Total dissatisfaction per step, one line per kind (with `lines`: only those, on a figure of its own).
    Dissatisfaction,
    /// Dissatisfaction per desire dimension.
    Dimensions,
    /// One kind's desire values against their expected values (the case studies).
    Desires,
    /// The word clouds of each kind's actions.
    Wordclouds,
    /// The shares of the six action categories.
    Categories,
    /// The judge's win-rate heatmap.
    Heatmap,
    /// People's agreement with the judge (`d2a judge --import-human`).
    Consistency,
}

/// One figure or table of the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperItem {
    /// A short id, unique in a report: the page marks the figure with it (`data-paper="fig4a"`).
    pub id: String,
    /// The paper's number, as its captions give it: `Figure 4 (a)`, `Table 1`.
    pub number: String,
    /// The paper's caption (shortened where it is long).
    pub caption: String,
    /// Which of the report's figures it is.
    pub figure: Made,
    /// The experiment's setting it is drawn from (`random-8`); none for items of no setting.
    #[serde(default)]
    pub setting: String,
    /// Only these lines (kinds or variants): for `dissatisfaction`, a figure of its own with only them (an
    /// ablation's panel); for `desires` and `wordclouds`, the kinds whose figures are the item.
    #[serde(default)]
    pub lines: Vec<String>,
}

impl PaperItem {
    /// Whether the item is the figure drawn for `setting` and line `line` (None: a figure of every line).
    pub fn is(&self, made: Made, setting: &str, line: Option<&str>) -> bool {
        self.figure == made
            && self.setting == setting
            && match line {
                None => self.lines.is_empty(),
                Some(l) => self.lines.is_empty() || self.lines.iter().any(|x| x == l),
            }
    }
}

/// The paper's items no experiment draws, and where their content is instead (the index of a report that
/// lists the paper's items names them too, so that the list is the paper's whole).
pub const ELSEWHERE: [(&str, &str); 7] = [
    ("Figure 1", "a drawing of the idea: none to make"),
    ("Figure 2", "the framework's diagram: DESIGN.md and the README describe the processes that implement it"),
    ("Tables 2-5", "Alice's traits, levels and initial values: the scenario files, and each trace's initial_desires"),
    ("Table 6", "traits and their feelings: each [[dimensions]] entry's trait and feeling in the scenario files"),
    ("Table 7", "the decay steps per hour of each degree: scenario::Degree::per_hour (scenario/src/model.rs)"),
    ("Table 8", "the expected-value formula: each dimension's expected rule (scenario/src/model.rs), in every trace"),
    ("Figure 15", "another backbone (Qwen2.5-72B): any experiment with --llm ollama --model qwen2.5:72b"),
];

/// How the index orders the paper's items: figures before tables, then by number, then by panel
/// (`Figure 4 (a)` before `Figure 4 (b)` before `Figure 10`).
pub fn order(number: &str) -> (String, u32, String) {
    let mut words = number.splitn(2, ' ');
    let kind = words.next().unwrap_or("").trim_end_matches('s').to_owned();
    let rest = words.next().unwrap_or("");
    let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
    (kind, digits.parse().unwrap_or(u32::MAX), rest[digits.len()..].to_owned())
}

/// `dir` itself when it holds `file`, then each directory directly below it that holds one, in name order,
/// each with the prefix its settings take in a report (`""` for `dir`, `"outdoor/"` below it): the layout
/// of `d2a reproduce`, one experiment per child.
pub fn holding(dir: &Path, file: &str) -> Result<Vec<(String, std::path::PathBuf)>, EvalError> {
    let mut out = Vec::new();
    if dir.join(file).is_file() {
        out.push((String::new(), dir.to_owned()));
    }
    let mut children: Vec<_> = std::fs::read_dir(dir)
        .map_err(EvalError::io(dir))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.join(file).is_file())
        .collect();
    children.sort();
    for child in children {
        let name = child.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        out.push((format!("{name}/"), child));
    }
    Ok(out)
}

/// The items of the experiment in `dir` and of each experiment directly below it (the layout of `d2a
/// reproduce`), with the settings as the report names them there (`outdoor/random-8`).
pub fn items(dir: &Path) -> Result<Vec<PaperItem>, EvalError> {
    let mut out = Vec::new();
    for (prefix, experiment) in holding(dir, EXPERIMENT_FILE)? {
        out.extend(of_experiment(&experiment, &prefix)?);
    }
    Ok(out)
}

/// The items `dir/experiment.json` names (none when it has no such file or key), settings prefixed.
fn of_experiment(dir: &Path, prefix: &str) -> Result<Vec<PaperItem>, EvalError> {
    let path = dir.join(EXPERIMENT_FILE);
    let Ok(bytes) = std::fs::read(&path) else { return Ok(Vec::new()) };
    let malformed = |message: String| EvalError::Malformed { path: path.clone(), message };
    let value: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| malformed(format!("not an experiment summary: {e}")))?;
    let Some(items) = value.get("paper") else { return Ok(Vec::new()) };
    let mut items: Vec<PaperItem> =
        serde_json::from_value(items.clone()).map_err(|e| malformed(format!("its paper items: {e}")))?;
    for item in &mut items {
        // An item of no setting (people's agreement) is the experiment's as a whole.
        item.setting = if item.setting.is_empty() {
            prefix.trim_end_matches('/').to_owned()
        } else {
            format!("{prefix}{}", item.setting)
        };
    }
    Ok(items)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn items_below_come_with_their_experiments_name_and_a_bad_one_is_named() {
        let root = tempfile::tempdir().unwrap();
        let item = serde_json::json!({"id": "fig5", "number": "Figure 5", "caption": "outdoor",
                                      "figure": "dissatisfaction", "setting": "random-8"});
        std::fs::create_dir_all(root.path().join("outdoor")).unwrap();
        std::fs::write(root.path().join("outdoor/experiment.json"), serde_json::json!({"paper": [item]}).to_string())
            .unwrap();
        std::fs::create_dir_all(root.path().join("plain")).unwrap();
        std::fs::write(root.path().join("plain/experiment.json"), "{}").unwrap();
        let found = items(root.path()).unwrap();
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].setting, "outdoor/random-8");
        assert!(found[0].is(Made::Dissatisfaction, "outdoor/random-8", None));
        assert!(!found[0].is(Made::Dissatisfaction, "random-8", None));
        assert_eq!(items(&root.path().join("outdoor")).unwrap()[0].setting, "random-8");

        std::fs::write(root.path().join("plain/experiment.json"), r#"{"paper": [{"id": 1}]}"#).unwrap();
        let err = items(root.path()).unwrap_err().to_string();
        assert!(err.contains("plain/experiment.json") && err.contains("paper items"), "{err}");
    }

    #[test]
    fn items_are_listed_in_the_papers_order() {
        let mut numbers = vec!["Table 1", "Figure 10", "Figure 4 (b)", "Tables 2-5", "Figure 4 (a)", "Figure 3"];
        numbers.sort_by_key(|n| order(n));
        assert_eq!(numbers, ["Figure 3", "Figure 4 (a)", "Figure 4 (b)", "Figure 10", "Table 1", "Tables 2-5"]);
    }

    #[test]
    fn an_item_with_lines_is_only_those_lines_figures() {
        let item = PaperItem {
            id: "fig8".into(),
            number: "Figure 8".into(),
            caption: String::new(),
            figure: Made::Desires,
            setting: "random-8".into(),
            lines: vec!["d2a".into()],
        };
        assert!(item.is(Made::Desires, "random-8", Some("d2a")));
        assert!(!item.is(Made::Desires, "random-8", Some("react")));
        assert!(!item.is(Made::Desires, "random-8", None), "not a figure of every line");
    }
}
