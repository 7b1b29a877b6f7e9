//! People as judges (the paper's appendix "Consistency between Human Annotators and GPT-4o Evaluations"):
//! a questionnaire of pairs the model judged, as a self-contained HTML form that saves a CSV, and the
//! consistency of the answers with the model's: each person's agreement per criterion and overall, and the
//! paper's table of the model's consistency by how far the people agreed among themselves.

use crate::agreement::{agreement, Agreement};
use crate::error::EvalError;
use crate::judge::{Choice, Comparison, JudgeResults, Scores};
use crate::model::seed_of;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The criteria a person answers per pair, in the CSV's column order.
pub const CRITERIA: [&str; 4] = ["naturalness", "coherence", "plausibility", "overall"];

/// The questionnaire's files.
#[derive(Debug, Clone)]
pub struct Questionnaire {
    /// The form to open in a browser (it saves the answers as a CSV).
    pub html: PathBuf,
    /// A CSV with one row per pair and empty answers, for those who prefer a spreadsheet.
    pub template: PathBuf,
    /// How many pairs it asks about.
    pub items: usize,
}

/// A comparison's id in the CSV: `setting|a|b|k`, so the answers find the model's verdict in judge.json
/// without any other file.
pub fn item_id(c: &Comparison) -> String {
    format!("{}|{}|{}|{}", c.setting, c.a, c.b, c.k)
}

/// Writes the questionnaire of `pairs` comparisons drawn from the first judge's (seeded), each shown in
/// the order the model saw it, into `dir`.
pub fn export(results: &JudgeResults, dir: &Path, pairs: usize, seed: u64) -> Result<Questionnaire, EvalError> {
    std::fs::create_dir_all(dir).map_err(EvalError::io(dir))?;
    let mut chosen: Vec<&Comparison> = results.comparisons.iter().collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed_of(&["human", &seed.to_string()]));
    chosen.shuffle(&mut rng);
    chosen.truncate(pairs);
    chosen.sort_by_key(|c| (c.setting.clone(), c.a.clone(), c.b.clone(), c.k));
    let items: Vec<serde_json::Value> = chosen
        .iter()
        .map(|c| {
            let sa = results.players[&c.setting][&c.a][c.seq_a].shown();
            let sb = results.players[&c.setting][&c.b][c.seq_b].shown();
            let (one, two) = if c.swapped { (sb, sa) } else { (sa, sb) };
            serde_json::json!({"id": item_id(c), "one": one, "two": two})
        })
        .collect();
    let html = dir.join("questionnaire.html");
    let page = FORM.replace("/*ITEMS*/[]", &serde_json::to_string(&items).expect("JSON of strings"));
    std::fs::write(&html, page).map_err(EvalError::io(&html))?;
    let template = dir.join("answers-template.csv");
    let mut csv = format!("annotator,item,{}\n", CRITERIA.join(","));
    for c in &chosen {
        csv.push_str(&format!(",{},,,,\n", item_id(c)));
    }
    std::fs::write(&template, csv).map_err(EvalError::io(&template))?;
    Ok(Questionnaire { html, template, items: chosen.len() })
}

/// One person's answer to one pair: one, two or tie per criterion.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    /// Who answered.
    pub annotator: String,
    /// The comparison ([`item_id`]).
    pub item: String,
    /// Per criterion of [`CRITERIA`]; None where left blank.
    pub choices: [Option<Choice>; 4],
}

/// Reads answer CSVs (header `annotator,item,naturalness,coherence,plausibility,overall`; values one, two,
/// tie or blank). A malformed row is an error naming file and line: a silently dropped answer would bias
/// the table.
pub fn read_answers(files: &[PathBuf]) -> Result<Vec<Answer>, EvalError> {
    let mut out = Vec::new();
    for path in files {
        let text = std::fs::read_to_string(path).map_err(EvalError::io(path))?;
        let bad = |line: usize, message: String| EvalError::Malformed {
            path: path.clone(),
            message: format!("line {line}: {message}"),
        };
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else { return Err(bad(1, "empty file, no header".into())) };
        let columns: Vec<String> = header.split(',').map(|c| c.trim().to_lowercase()).collect();
        let expected: Vec<String> =
            ["annotator", "item"].iter().chain(CRITERIA.iter()).map(|c| c.to_string()).collect();
        if columns != expected {
            return Err(bad(1, format!("the header must be `{}`, not `{header}`", expected.join(","))));
        }
        for (i, line) in lines {
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if cells.len() != expected.len() {
                return Err(bad(i + 1, format!("{} cells where the header has {}", cells.len(), expected.len())));
            }
            if cells[0].is_empty() {
                return Err(bad(i + 1, "no annotator name".into()));
            }
            let mut choices = [None; 4];
            for (slot, cell) in choices.iter_mut().zip(&cells[2..]) {
                *slot = match cell.to_lowercase().as_str() {
                    "" => None,
                    "one" | "1" => Some(Choice::One),
                    "two" | "2" => Some(Choice::Two),
                    "tie" => Some(Choice::Tie),
                    other => return Err(bad(i + 1, format!("`{other}` is not one, two or tie"))),
                };
            }
            out.push(Answer { annotator: cells[0].to_owned(), item: cells[1].to_owned(), choices });
        }
    }
    Ok(out)
}

/// One person's agreement with the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnnotatorAgreement {
    /// Who.
    pub annotator: String,
    /// Pairs they answered that the model judged.
    pub items: usize,
    /// Share of their answers equal to the model's, per criterion of [`CRITERIA`] (None: none answered).
    pub agreement: [Option<f64>; 4],
}

/// A row of the paper's consistency table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConsensusGroup {
    /// How far the people agreed on the overall choice: `high` (over 75 % gave the same answer), `moderate`
    /// (over 50 %, up to 75 %), `split` (no answer had a majority, such as the paper's exactly 50 %).
    pub consensus: String,
    /// Pairs in the group.
    pub items: usize,
    /// Share of them where the model sided with the people's majority (for `split`: where it said tie).
    pub model_consistency: Option<f64>,
}

/// What `d2a judge --import-human` writes to human.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HumanConsistency {
    /// Each person against the model.
    pub annotators: Vec<AnnotatorAgreement>,
    /// The paper's table.
    pub groups: Vec<ConsensusGroup>,
    /// Kappa of every pair among the people and the model, and alpha over all, on the overall choice.
    pub overall_agreement: Agreement,
    /// Answers naming a pair the model did not judge (left out).
    pub unknown_items: Vec<String>,
}

/// The model's choice per criterion: from the scores (the higher one wins) and its overall choice.
fn model_choices(c: &Comparison) -> [Choice; 4] {
    let pick = |one: u8, two: u8| match one.cmp(&two) {
        std::cmp::Ordering::Greater => Choice::One,
        std::cmp::Ordering::Less => Choice::Two,
        std::cmp::Ordering::Equal => Choice::Tie,
    };
    let (o, t): (Scores, Scores) = (c.verdict.sequence_one, c.verdict.sequence_two);
    [
        pick(o.naturalness, t.naturalness),
        pick(o.coherence, t.coherence),
        pick(o.plausibility, t.plausibility),
        c.verdict.more_human_like,
    ]
}

fn label(c: Choice) -> &'static str {
    match c {
        Choice::One => "one",
        Choice::Two => "two",
        Choice::Tie => "tie",
    }
}

/// The consistency of `answers` with the first judge of `results`.
pub fn consistency(results: &JudgeResults, answers: &[Answer]) -> HumanConsistency {
    let model: BTreeMap<String, [Choice; 4]> =
        results.comparisons.iter().map(|c| (item_id(c), model_choices(c))).collect();
    let mut unknown: Vec<String> =
        answers.iter().filter(|a| !model.contains_key(&a.item)).map(|a| a.item.clone()).collect();
    unknown.sort();
    unknown.dedup();
    let mut by_person: BTreeMap<&str, Vec<&Answer>> = BTreeMap::new();
    for a in answers.iter().filter(|a| model.contains_key(&a.item)) {
        by_person.entry(&a.annotator).or_default().push(a);
    }
    let annotators = by_person
        .iter()
        .map(|(who, theirs)| {
            let mut agreement = [None; 4];
            for (i, slot) in agreement.iter_mut().enumerate() {
                let answered: Vec<bool> =
                    theirs.iter().filter_map(|a| a.choices[i].map(|c| c == model[&a.item][i])).collect();
                *slot = (!answered.is_empty())
                    .then(|| answered.iter().filter(|x| **x).count() as f64 / answered.len() as f64);
            }
            AnnotatorAgreement { annotator: (*who).to_owned(), items: theirs.len(), agreement }
        })
        .collect();
    // The paper's table: how far the people agreed on each pair, and whether the model gave the majority's
    // answer (or, where there was none, a tie).
    let mut groups: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    let mut by_item: BTreeMap<&str, Vec<Choice>> = BTreeMap::new();
    for a in answers.iter().filter(|a| model.contains_key(&a.item)) {
        if let Some(c) = a.choices[3] {
            by_item.entry(&a.item).or_default().push(c);
        }
    }
    for (item, choices) in &by_item {
        let mut counts: BTreeMap<Choice, usize> = BTreeMap::new();
        for c in choices {
            *counts.entry(*c).or_default() += 1;
        }
        let top_n = counts.values().copied().max().unwrap_or(0);
        let tops: Vec<Choice> = counts.iter().filter(|(_, n)| **n == top_n).map(|(c, _)| *c).collect();
        let share = top_n as f64 / choices.len() as f64;
        let said = model[*item][3];
        let (group, consistent) = match tops.as_slice() {
            [top] if share > 0.75 + 1e-9 => ("high", said == *top),
            [top] if share > 0.5 + 1e-9 => ("moderate", said == *top),
            // No answer has a majority: the people could not tell the two apart, nor should the model.
            _ => ("split", said == Choice::Tie),
        };
        let entry = groups.entry(group).or_default();
        entry.0 += 1;
        entry.1 += usize::from(consistent);
    }
    let groups = ["high", "moderate", "split"]
        .iter()
        .map(|g| {
            let (items, consistent) = groups.get(g).copied().unwrap_or((0, 0));
            ConsensusGroup {
                consensus: (*g).to_owned(),
                items,
                model_consistency: (items > 0).then(|| consistent as f64 / items as f64),
            }
        })
        .collect();
    let mut raters: Vec<(String, BTreeMap<String, &'static str>)> = by_person
        .iter()
        .map(|(who, theirs)| {
            let overall = theirs.iter().filter_map(|a| a.choices[3].map(|c| (a.item.clone(), label(c)))).collect();
            ((*who).to_owned(), overall)
        })
        .collect();
    raters.push(("model".into(), by_item.keys().map(|k| ((*k).to_owned(), label(model[*k][3]))).collect()));
    HumanConsistency { annotators, groups, overall_agreement: agreement(&raters), unknown_items: unknown }
}

/// The questionnaire form: plain HTML and a little script, nothing fetched; the items are put in place of
/// the marker when it is written.
const FORM: &str = include_str!("questionnaire.html");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::judge::{unswap, Verdict};

    fn results() -> JudgeResults {
        let seq = |s: &str| crate::judge::Sequence {
            source: s.into(),
            lines: vec![format!("[09:00 AM - 09:20 AM]: {s}")],
            rewritten: None,
        };
        let mut players = crate::judge::Players::new();
        players.entry("random-8".into()).or_default().insert("d2a".into(), vec![seq("Alice eats.")]);
        players.entry("random-8".into()).or_default().insert("react".into(), vec![seq("Alice eats again.")]);
        let scores = |v| Scores { naturalness: v, coherence: v, plausibility: v };
        let comparisons = (0..6)
            .map(|k| {
                let choice = [Choice::One, Choice::Two, Choice::Tie][k % 3];
                let (one, two) = match choice {
                    Choice::One => (4, 2),
                    Choice::Two => (1, 5),
                    Choice::Tie => (3, 3),
                };
                Comparison {
                    setting: "random-8".into(),
                    a: "d2a".into(),
                    b: "react".into(),
                    k,
                    seq_a: 0,
                    seq_b: 0,
                    swapped: k % 2 == 1,
                    verdict: Verdict {
                        sequence_one: scores(one),
                        sequence_two: scores(two),
                        reasoning: String::new(),
                        more_human_like: choice,
                    },
                    outcome: unswap(choice, k % 2 == 1),
                }
            })
            .collect();
        JudgeResults {
            k: 6,
            rewrite: false,
            rewriter: None,
            mark_failed: false,
            seed: 0,
            players,
            pairs: vec![],
            comparisons,
            unusable: vec![],
            usage: vec![],
            judges: vec![],
            agreement: None,
        }
    }

    fn csv_of(results: &JudgeResults, who: &str, flip: bool) -> String {
        let mut csv = format!("annotator,item,{}\n", CRITERIA.join(","));
        for c in &results.comparisons {
            let row: Vec<&str> = model_choices(c)
                .iter()
                .map(|x| match (x, flip) {
                    (Choice::One, true) => "two",
                    (Choice::Two, true) => "one",
                    (x, _) => label(*x),
                })
                .collect();
            csv.push_str(&format!("{who},{},{}\n", item_id(c), row.join(",")));
        }
        csv
    }

    #[test]
    fn answers_identical_to_the_models_agree_fully() {
        let r = results();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ann.csv");
        std::fs::write(&path, csv_of(&r, "ann", false)).unwrap();
        let answers = read_answers(&[path]).unwrap();
        assert_eq!(answers.len(), 6);
        let h = consistency(&r, &answers);
        assert_eq!(h.annotators.len(), 1);
        assert_eq!(h.annotators[0].agreement, [Some(1.0); 4]);
        assert_eq!(h.overall_agreement.pairs[0].kappa, Some(1.0));
        let total: usize = h.groups.iter().map(|g| g.items).sum();
        assert_eq!(total, 6);
        assert!(h.groups.iter().all(|g| g.model_consistency.is_none_or(|x| x == 1.0)), "{:?}", h.groups);
    }

    #[test]
    fn a_contrary_annotator_disagrees_except_on_ties() {
        let r = results();
        let dir = tempfile::tempdir().unwrap();
        let (same, contrary) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
        std::fs::write(&same, csv_of(&r, "same", false)).unwrap();
        std::fs::write(&contrary, csv_of(&r, "contrary", true)).unwrap();
        let h = consistency(&r, &read_answers(&[same, contrary]).unwrap());
        let c = h.annotators.iter().find(|a| a.annotator == "contrary").unwrap();
        assert_eq!(c.agreement[3], Some(2.0 / 6.0), "only the two ties agree");
        // Two people on opposite sides of every non-tie pair: those pairs are split 50/50.
        let split = h.groups.iter().find(|g| g.consensus == "split").unwrap();
        assert_eq!(split.items, 4);
        assert_eq!(split.model_consistency, Some(0.0), "the model took a side on each");
    }

    #[test]
    fn malformed_answers_name_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.csv");
        std::fs::write(&path, format!("annotator,item,{}\nann,x|y|z|0,one,two,maybe,tie\n", CRITERIA.join(",")))
            .unwrap();
        let err = read_answers(&[path]).unwrap_err().to_string();
        assert!(err.contains("bad.csv") && err.contains("line 2") && err.contains("maybe"), "{err}");
        let headless = dir.path().join("headless.csv");
        std::fs::write(&headless, "who,what\n").unwrap();
        assert!(read_answers(&[headless]).unwrap_err().to_string().contains("header"));
    }

    #[test]
    fn the_questionnaire_holds_every_chosen_pair_in_the_models_order() {
        let r = results();
        let dir = tempfile::tempdir().unwrap();
        let q = export(&r, dir.path(), 4, 1).unwrap();
        assert_eq!(q.items, 4);
        let html = std::fs::read_to_string(&q.html).unwrap();
        assert!(!html.contains("/*ITEMS*/[]"), "the items are in place");
        assert!(html.contains("Alice eats again."));
        let template = std::fs::read_to_string(&q.template).unwrap();
        assert_eq!(template.lines().count(), 5);
        // The template, filled in as the model answered, reads back with full agreement.
        let filled: String = template
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i == 0 {
                    format!("{l}\n")
                } else {
                    let item = l.split(',').nth(1).unwrap();
                    let c = r.comparisons.iter().find(|c| item_id(c) == item).unwrap();
                    let row: Vec<&str> = model_choices(c).iter().map(|x| label(*x)).collect();
                    format!("me,{item},{}\n", row.join(","))
                }
            })
            .collect();
        let path = dir.path().join("filled.csv");
        std::fs::write(&path, filled).unwrap();
        let h = consistency(&r, &read_answers(&[path]).unwrap());
        assert_eq!((h.annotators[0].items, h.annotators[0].agreement), (4, [Some(1.0); 4]));
    }
}
