//! The likelihood metric of section 6.3.1: pairwise "which activity sequence is more human-like"
//! comparisons by the evaluator's model, scoring naturalness, coherence and plausibility 0-5 with an overall
//! choice; K comparisons per pair of agent kinds, the two sequences' positions swapped in half of them; win,
//! tie and loss rates per pair. As in the paper, a style rewrite by the agents' own model first puts every
//! sequence in one wording (so the judge cannot tell the agents apart by how they write), and the judge sees
//! the action texts alone. Several judges may judge the same comparisons; their agreement is measured.

use crate::activity;
use crate::agreement::{agreement, Agreement};
use crate::error::EvalError;
use crate::model::{seed_of, Evaluator};
use crate::runs::{records_of, Collection};
use bus_schema::PurposeUsage;
use futures::StreamExt;
use llm::{ChatMessage, Purpose, Schema};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The file `d2a judge` writes and `d2a report` draws the heatmap from.
pub const JUDGE_FILE: &str = "judge.json";

/// One activity sequence of one player.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Sequence {
    /// Where it comes from: directory, trial and participant.
    pub source: String,
    /// The lines as the run wrote them, in the paper's form.
    pub lines: Vec<String>,
    /// The style rewrite, when asked for and usable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rewritten: Option<Vec<String>>,
}

impl Sequence {
    /// What the judge is shown.
    pub fn shown(&self) -> &[String] {
        self.rewritten.as_deref().unwrap_or(&self.lines)
    }
}

/// The activity sequences of each agent kind, per setting.
pub type Players = BTreeMap<String, BTreeMap<String, Vec<Sequence>>>;

/// Collects every desire-driven participant's sequence below `dirs`, by setting and kind, in the form the
/// judge sees (a failed action marked only with `mark_failed`).
pub fn players(dirs: &[PathBuf], mark_failed: bool) -> Result<Players, EvalError> {
    let mut out: Players = BTreeMap::new();
    for dir in dirs {
        let collection = Collection::load(dir)?;
        for (key, trials) in collection.groups() {
            for trial in trials {
                let records = records_of(trial, &key.agent);
                out.entry(key.setting.clone()).or_default().entry(key.kind.clone()).or_default().push(Sequence {
                    source: format!("{}/{} {}", dir.display(), trial.label, key.agent),
                    lines: activity::judged_sequence(&records, mark_failed),
                    rewritten: None,
                });
            }
        }
    }
    Ok(out)
}

/// Scores of one sequence, 0-5 each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Scores {
    /// How well it fits human abilities, habits and environment.
    pub naturalness: u8,
    /// How logically the steps fit together.
    pub coherence: u8,
    /// How believable it is.
    pub plausibility: u8,
}

/// Which of the two shown sequences the judge found more human-like.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Choice {
    /// The first shown.
    One,
    /// The second shown.
    Two,
    /// Neither.
    Tie,
}

/// The judge's answer, as its schema asks for it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Verdict {
    /// Scores of the first shown sequence.
    pub sequence_one: Scores,
    /// Scores of the second shown sequence.
    pub sequence_two: Scores,
    /// Why.
    pub reasoning: String,
    /// The overall choice.
    pub more_human_like: Choice,
}

/// The result of a comparison for the pair `(a, b)`, after un-swapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// `a` was more human-like.
    A,
    /// Neither.
    Tie,
    /// `b` was more human-like.
    B,
}

/// What a choice means for the pair: with `swapped`, `b` was shown first.
pub fn unswap(choice: Choice, swapped: bool) -> Outcome {
    match (choice, swapped) {
        (Choice::Tie, _) => Outcome::Tie,
        (Choice::One, false) | (Choice::Two, true) => Outcome::A,
        (Choice::Two, false) | (Choice::One, true) => Outcome::B,
    }
}

/// One comparison, kept whole in judge.json.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Comparison {
    /// The setting.
    pub setting: String,
    /// The pair's first kind.
    pub a: String,
    /// The pair's second kind.
    pub b: String,
    /// Which of the K comparisons (0-based).
    pub k: usize,
    /// Index of `a`'s sequence.
    pub seq_a: usize,
    /// Index of `b`'s sequence.
    pub seq_b: usize,
    /// `b`'s sequence was shown first.
    pub swapped: bool,
    /// What the judge said, in shown order.
    pub verdict: Verdict,
    /// The un-swapped result.
    pub outcome: Outcome,
}

/// Win, tie and loss counts and rates of one pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairResult {
    /// The setting.
    pub setting: String,
    /// The first kind.
    pub a: String,
    /// The second kind.
    pub b: String,
    /// Comparisons made.
    pub comparisons: usize,
    /// `a` judged more human-like.
    pub a_wins: usize,
    /// Neither.
    pub ties: usize,
    /// `b` judged more human-like.
    pub b_wins: usize,
    /// `a_wins / comparisons`: a tie is in the denominator and counts as neither side's win, so the two win
    /// rates and the tie rate add up to 1 (the heatmap shows the win rate; its diagonal is 0.5, as the
    /// paper's).
    pub a_win_rate: f64,
    /// `ties / comparisons`.
    pub tie_rate: f64,
    /// `b_wins / comparisons`.
    pub b_win_rate: f64,
    /// Mean scores of `a`'s sequences (naturalness, coherence, plausibility), un-swapped.
    pub a_scores: [f64; 3],
    /// Mean scores of `b`'s sequences.
    pub b_scores: [f64; 3],
    /// Comparisons asked for but not counted: the judge's answer was out of format even after its re-ask.
    #[serde(default)]
    pub unusable: usize,
}

impl PairResult {
    /// The pair's rates (`a` wins, ties, `b` wins), or None when no comparison of the pair was made: a pair
    /// whose every comparison was unusable has no rate, not a rate of 0. Every reader of the rates (the
    /// heatmap, the report's table, the console) asks here, so they all say the same.
    pub fn rates(&self) -> Option<[f64; 3]> {
        (self.comparisons > 0).then_some([self.a_win_rate, self.tie_rate, self.b_win_rate])
    }
}

/// A comparison the judge could not make: its answer was out of format even after the re-ask. Kept so the
/// results say which of the K are missing and why; it is not cached, so a rerun asks again.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Unusable {
    /// The setting.
    pub setting: String,
    /// The pair's first kind.
    pub a: String,
    /// The pair's second kind.
    pub b: String,
    /// Which of the K comparisons (0-based).
    pub k: usize,
    /// What was wrong with the last answer.
    pub reason: String,
}

/// Counts per pair (in order of first appearance among the comparisons made, then the pairs with none
/// made), un-swapping scores as well as choices; rates are over the comparisons made, and each pair says
/// how many it lacks.
pub fn aggregate(comparisons: &[Comparison], unusable: &[Unusable]) -> Vec<PairResult> {
    let mut order: Vec<(String, String, String)> = Vec::new();
    let mut by: BTreeMap<(String, String, String), Vec<&Comparison>> = BTreeMap::new();
    let keys =
        comparisons.iter().map(|c| (&c.setting, &c.a, &c.b)).chain(unusable.iter().map(|u| (&u.setting, &u.a, &u.b)));
    for (setting, a, b) in keys {
        let key = (setting.clone(), a.clone(), b.clone());
        if let std::collections::btree_map::Entry::Vacant(slot) = by.entry(key.clone()) {
            slot.insert(Vec::new());
            order.push(key);
        }
    }
    for c in comparisons {
        by.get_mut(&(c.setting.clone(), c.a.clone(), c.b.clone())).expect("every pair has an entry").push(c);
    }
    order
        .into_iter()
        .map(|key| {
            let cs = &by[&key];
            let missing = unusable.iter().filter(|u| (&u.setting, &u.a, &u.b) == (&key.0, &key.1, &key.2)).count();
            let n = cs.len();
            let count = |o: Outcome| cs.iter().filter(|c| c.outcome == o).count();
            let (a_wins, ties, b_wins) = (count(Outcome::A), count(Outcome::Tie), count(Outcome::B));
            let rate = |x: usize| if n == 0 { 0.0 } else { x as f64 / n as f64 };
            let mean_scores = |of_a: bool| {
                let mut sum = [0.0; 3];
                for c in cs {
                    let s = if of_a != c.swapped { c.verdict.sequence_one } else { c.verdict.sequence_two };
                    sum[0] += f64::from(s.naturalness);
                    sum[1] += f64::from(s.coherence);
                    sum[2] += f64::from(s.plausibility);
                }
                sum.map(|v| if n == 0 { 0.0 } else { v / n as f64 })
            };
            let (setting, a, b) = key;
            PairResult {
                setting,
                a,
                b,
                comparisons: n,
                a_wins,
                ties,
                b_wins,
                a_win_rate: rate(a_wins),
                tie_rate: rate(ties),
                b_win_rate: rate(b_wins),
                a_scores: mean_scores(true),
                b_scores: mean_scores(false),
                unusable: missing,
            }
        })
        .collect()
}

/// The row kind's win rate against each column kind, from the pairs of one setting (None: no comparison).
/// The diagonal is 0.5, as in the paper's figure: a kind compared with itself wins half the time.
pub fn win_matrix(pairs: &[&PairResult]) -> (Vec<String>, Vec<Vec<Option<f64>>>) {
    let mut names: Vec<String> = Vec::new();
    for p in pairs {
        for n in [&p.a, &p.b] {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
    }
    let idx = |n: &str| names.iter().position(|x| x == n).unwrap_or(0);
    let mut m = vec![vec![None; names.len()]; names.len()];
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = Some(0.5);
    }
    for p in pairs {
        if let Some([a_wins, _, b_wins]) = p.rates() {
            m[idx(&p.a)][idx(&p.b)] = Some(a_wins);
            m[idx(&p.b)][idx(&p.a)] = Some(b_wins);
        }
    }
    (names, m)
}

/// One judge's results over the comparisons every judge was given.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JudgeRun {
    /// The judge's name (`--judge name=...`, else its backend and model).
    pub name: String,
    /// Its backend and model.
    pub model: String,
    /// Per pair.
    pub pairs: Vec<PairResult>,
    /// Every comparison it made.
    pub comparisons: Vec<Comparison>,
    /// The comparisons it could not make.
    pub unusable: Vec<Unusable>,
}

/// What `d2a judge` writes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JudgeResults {
    /// Comparisons per pair asked for.
    pub k: usize,
    /// Whether sequences were rewritten first.
    pub rewrite: bool,
    /// The model that rewrote them (the agents' own, unless told otherwise).
    #[serde(default)]
    pub rewriter: Option<String>,
    /// Whether the judge was shown failed actions marked "(could not be done)" (the paper: no).
    #[serde(default)]
    pub mark_failed: bool,
    /// The evaluator's seed.
    pub seed: u64,
    /// The sequences, by setting and kind (rewrites included).
    pub players: Players,
    /// Per pair.
    pub pairs: Vec<PairResult>,
    /// Every comparison.
    pub comparisons: Vec<Comparison>,
    /// The comparisons the judge could not make (answers out of format after the re-ask).
    #[serde(default)]
    pub unusable: Vec<Unusable>,
    /// The evaluator's model use, per purpose.
    pub usage: Vec<PurposeUsage>,
    /// Every judge's own results, the first judge's (the fields above) included; one entry for a judge
    /// alone.
    #[serde(default)]
    pub judges: Vec<JudgeRun>,
    /// How far the judges agree on the comparisons (with two judges or more).
    #[serde(default)]
    pub agreement: Option<Agreement>,
}

impl JudgeResults {
    /// Reads a judge.json.
    pub fn read(path: &Path) -> Result<Self, EvalError> {
        let bytes = std::fs::read(path).map_err(EvalError::io(path))?;
        serde_json::from_slice(&bytes)
            .map_err(|e| EvalError::Malformed { path: path.to_owned(), message: format!("not judge results: {e}") })
    }
}

/// How the judge runs.
#[derive(Debug, Clone)]
pub struct JudgeOptions {
    /// Comparisons per pair (the paper: 100).
    pub k: usize,
    /// Seed of the draws and the evaluator's sampling.
    pub seed: u64,
    /// Whether the sequences mark failed actions (as [`players`] was asked), recorded in the results.
    pub mark_failed: bool,
}

/// A judge and the name the results give it.
pub struct NamedJudge {
    /// Unique among the judges of one command.
    pub name: String,
    /// Its model.
    pub evaluator: Evaluator,
}

/// The judge's answer schema: scores 0-5 for each shown sequence, the reasoning, then the choice.
pub fn schema() -> Schema {
    let score = json!({"type": "integer", "minimum": 0, "maximum": 5});
    let scores = json!({"type": "object", "additionalProperties": false,
                        "required": ["naturalness", "coherence", "plausibility"],
                        "properties": {"naturalness": score, "coherence": score, "plausibility": score}});
    Schema::new(
        "judge",
        json!({"type": "object", "additionalProperties": false,
               "required": ["sequence_one", "sequence_two", "reasoning", "more_human_like"],
               "properties": {"sequence_one": scores, "sequence_two": scores,
                              "reasoning": {"type": "string", "maxLength": 400},
                              "more_human_like": {"type": "string", "enum": ["one", "two", "tie"]}}}),
    )
}

/// The paper's evaluation prompt (appendix "Evaluation Prompt") in our words: every one of the six levels
/// of each of naturalness, coherence and plausibility, as the paper's judge was given them.
pub const PROMPT: &str = include_str!("../prompts/judge_rubric.txt");

fn judge_messages(one: &[String], two: &[String]) -> Vec<ChatMessage> {
    vec![
        ChatMessage::system(PROMPT),
        ChatMessage::user(format!(
            "Sequence one:\n{}\n\nSequence two:\n{}\n\nAnswer with a JSON object: the scores of sequence_one and \
             sequence_two, your reasoning, and more_human_like (one, two or tie).",
            one.join("\n"),
            two.join("\n")
        )),
    ]
}

/// The style rewrite of one sequence by `rewriter` (the paper: the agents' own backbone): one line per step,
/// time windows kept. An answer that does not keep the lines is not used (the sequence is shown as
/// written, and the result says so).
async fn rewrite(
    rewriter: &Evaluator,
    seq: &Sequence,
    seed: u64,
) -> Result<(Option<Vec<String>>, Vec<PurposeUsage>), EvalError> {
    let client = rewriter.client(seed_of(&["rewrite", &seed.to_string(), &seq.lines.join("\n")]));
    let messages = vec![
        ChatMessage::system("You rewrite activity logs into one plain, uniform style."),
        ChatMessage::user(format!(
            "Rewrite this activity sequence so that every line is a short, plain third-person sentence. Keep one \
             line per step, keep each line's time window \"[start - end]:\" exactly, keep what happened, add \
             nothing. Output only the lines.\n\n{}",
            seq.lines.join("\n")
        )),
    ];
    let text = client.text(Purpose::Judge, messages, 60 * seq.lines.len() as u32 + 40).await?;
    Ok((kept_lines(&text, &seq.lines), client.usage()))
}

/// The rewrite's lines when they are the original's steps: as many lines, each with its time window
/// unchanged. Anything else (a line lost, merged or invented, a window changed) is not used.
pub fn kept_lines(rewritten: &str, original: &[String]) -> Option<Vec<String>> {
    let lines: Vec<String> =
        rewritten.lines().map(str::trim).filter(|l| l.starts_with('[')).map(str::to_owned).collect();
    let windows = |ls: &[String]| ls.iter().map(|l| l.split("]:").next().unwrap_or("").to_owned()).collect::<Vec<_>>();
    (lines.len() == original.len() && windows(&lines) == windows(original)).then_some(lines)
}

fn add_usage(total: &mut BTreeMap<String, PurposeUsage>, usage: Vec<PurposeUsage>) {
    for u in usage {
        total
            .entry(u.purpose.clone())
            .or_insert_with(|| PurposeUsage { purpose: u.purpose.clone(), ..Default::default() })
            .add(&u);
    }
}

/// What became of one comparison.
enum Judged {
    Made(Comparison),
    Unusable(Unusable),
}

/// One comparison to make: the pair, its index, the sequences drawn and whether `b` is shown first.
#[derive(Debug, Clone)]
struct Job {
    setting: String,
    a: String,
    b: String,
    k: usize,
    seq_a: usize,
    seq_b: usize,
    swapped: bool,
}

/// Every pair of kinds within each setting, or the error that says what was found instead.
fn pairs_of(players: &Players) -> Result<Vec<(String, String, String)>, EvalError> {
    let mut pairs = Vec::new();
    for (setting, kinds) in players {
        let names: Vec<&String> = kinds.keys().collect();
        for (i, a) in names.iter().enumerate() {
            for b in &names[i + 1..] {
                pairs.push((setting.clone(), (*a).clone(), (*b).clone()));
            }
        }
    }
    if pairs.is_empty() {
        let found = players
            .iter()
            .map(|(s, kinds)| {
                format!(
                    "{}: {}",
                    if s.is_empty() { "runs" } else { s },
                    kinds.keys().cloned().collect::<Vec<_>>().join(", ")
                )
            })
            .collect::<Vec<_>>()
            .join("; ");
        return Err(EvalError::NothingToCompare { found: if found.is_empty() { "none".into() } else { found } });
    }
    Ok(pairs)
}

/// The K draws of every pair, from the seed alone: every judge gets the same comparisons, so their
/// answers can be compared one by one.
fn jobs_of(players: &Players, pairs: &[(String, String, String)], k: usize, seed: u64) -> Vec<Job> {
    let mut jobs = Vec::new();
    for (setting, a, b) in pairs {
        let (na, nb) = (players[setting][a].len(), players[setting][b].len());
        for i in 0..k {
            let mut rng =
                rand_chacha::ChaCha8Rng::seed_from_u64(seed_of(&[&seed.to_string(), setting, a, b, &i.to_string()]));
            let (seq_a, seq_b) = (rng.random_range(0..na), rng.random_range(0..nb));
            // Exactly half the comparisons show b first, so a judge that favours a position cannot favour a kind.
            jobs.push(Job {
                setting: setting.clone(),
                a: a.clone(),
                b: b.clone(),
                k: i,
                seq_a,
                seq_b,
                swapped: i % 2 == 1,
            });
        }
    }
    jobs
}

/// One judge over every job.
async fn run_judge(
    players: &Players,
    judge: &NamedJudge,
    jobs: &[Job],
    seed: u64,
    usage: &mut BTreeMap<String, PurposeUsage>,
) -> Result<JudgeRun, EvalError> {
    let evaluator = &judge.evaluator;
    let results: Vec<Result<(Judged, Vec<PurposeUsage>), EvalError>> = futures::stream::iter(jobs.iter().cloned())
        .map(|Job { setting, a, b, k: i, seq_a, seq_b, swapped }| async move {
            let sa = players[&setting][&a][seq_a].shown();
            let sb = players[&setting][&b][seq_b].shown();
            let (one, two) = if swapped { (sb, sa) } else { (sa, sb) };
            let client = evaluator.client(seed_of(&["judge", &seed.to_string(), &setting, &a, &b, &i.to_string()]));
            let judged = match client.json::<Verdict>(Purpose::Judge, judge_messages(one, two), &schema(), 300).await {
                Ok(verdict) => {
                    let outcome = unswap(verdict.more_human_like, swapped);
                    Judged::Made(Comparison { setting, a, b, k: i, seq_a, seq_b, swapped, verdict, outcome })
                }
                // One answer out of format does not throw away the others: the comparison is left out and
                // said so. Any other failure (the server gone) still stops the judge.
                Err(llm::LlmError::Malformed { reason, .. }) => {
                    tracing::warn!(%setting, %a, %b, k = i, %reason, "the judge's answer is unusable; comparison left out");
                    Judged::Unusable(Unusable { setting, a, b, k: i, reason })
                }
                Err(e) => return Err(e.into()),
            };
            Ok((judged, client.usage()))
        })
        .buffered(evaluator.concurrency())
        .collect()
        .await;
    let mut comparisons = Vec::new();
    let mut unusable = Vec::new();
    for r in results {
        let (judged, u) = r?;
        match judged {
            Judged::Made(c) => comparisons.push(c),
            Judged::Unusable(x) => unusable.push(x),
        }
        add_usage(usage, u);
    }
    if comparisons.is_empty() {
        let reasons: BTreeSet<&str> = unusable.iter().map(|u| u.reason.as_str()).collect();
        return Err(EvalError::NothingJudged {
            asked: unusable.len(),
            reasons: format!("judge {}: {}", judge.name, reasons.into_iter().collect::<Vec<_>>().join("; ")),
        });
    }
    Ok(JudgeRun {
        name: judge.name.clone(),
        model: evaluator.label().to_owned(),
        pairs: aggregate(&comparisons, &unusable),
        comparisons,
        unusable,
    })
}

/// Which comparison a result is, across judges.
pub type ComparisonKey = (String, String, String, usize);

/// Each judge's un-swapped result per comparison, for [`agreement`].
pub fn outcomes_by_judge(runs: &[JudgeRun]) -> Vec<(String, BTreeMap<ComparisonKey, Outcome>)> {
    runs.iter()
        .map(|r| {
            let by = r.comparisons.iter().map(|c| ((c.setting.clone(), c.a.clone(), c.b.clone(), c.k), c.outcome));
            (r.name.clone(), by.collect())
        })
        .collect()
}

/// Runs every judge over every pair of kinds within each setting (the same K draws for each judge), after
/// the style rewrite by `rewriter` when one is given.
pub async fn judge(
    mut players: Players,
    judges: &[NamedJudge],
    rewriter: Option<&Evaluator>,
    options: &JudgeOptions,
) -> Result<JudgeResults, EvalError> {
    let JudgeOptions { k, seed, mark_failed } = options.clone();
    assert!(!judges.is_empty(), "the command gives at least one judge");
    let mut usage = BTreeMap::new();
    let pairs = pairs_of(&players)?;
    if let Some(rewriter) = rewriter {
        for kinds in players.values_mut() {
            for seqs in kinds.values_mut() {
                for seq in seqs.iter_mut() {
                    let (rewritten, u) = rewrite(rewriter, seq, seed).await?;
                    if rewritten.is_none() {
                        tracing::warn!(source = %seq.source, "the style rewrite did not keep the lines; judging the sequence as written");
                    }
                    seq.rewritten = rewritten;
                    add_usage(&mut usage, u);
                }
            }
        }
    }
    let jobs = jobs_of(&players, &pairs, k, seed);
    let mut runs = Vec::new();
    for judge in judges {
        runs.push(run_judge(&players, judge, &jobs, seed, &mut usage).await?);
    }
    let agreement = (runs.len() >= 2).then(|| agreement(&outcomes_by_judge(&runs)));
    let first = runs[0].clone();
    Ok(JudgeResults {
        k,
        rewrite: rewriter.is_some(),
        rewriter: rewriter.map(|r| r.label().to_owned()),
        mark_failed,
        seed,
        pairs: first.pairs,
        comparisons: first.comparisons,
        unusable: first.unusable,
        usage: usage.into_values().collect(),
        players,
        judges: runs,
        agreement,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn comparison(k: usize, swapped: bool, choice: Choice, one: u8, two: u8) -> Comparison {
        let s = |v| Scores { naturalness: v, coherence: v, plausibility: v };
        Comparison {
            setting: "random-8".into(),
            a: "d2a".into(),
            b: "react".into(),
            k,
            seq_a: 0,
            seq_b: 0,
            swapped,
            verdict: Verdict {
                sequence_one: s(one),
                sequence_two: s(two),
                reasoning: String::new(),
                more_human_like: choice,
            },
            outcome: unswap(choice, swapped),
        }
    }

    #[test]
    fn swapped_positions_are_unswapped_before_counting() {
        assert_eq!(unswap(Choice::One, false), Outcome::A);
        assert_eq!(unswap(Choice::One, true), Outcome::B, "b was shown first");
        assert_eq!(unswap(Choice::Two, true), Outcome::A);
        assert_eq!(unswap(Choice::Tie, true), Outcome::Tie);
        // A judge that always picks the first shown: with half the positions swapped, a and b win equally.
        let cs: Vec<_> = (0..4).map(|k| comparison(k, k % 2 == 1, Choice::One, 4, 2)).collect();
        let p = &aggregate(&cs, &[])[0];
        assert_eq!((p.a_wins, p.ties, p.b_wins), (2, 0, 2));
        // Scores follow the sequence, not the position: a scored 4 when first, 2 when second.
        assert_eq!(p.a_scores, [3.0; 3]);
    }

    #[test]
    fn rates_per_pair_add_up_and_ties_count() {
        let cs = vec![
            comparison(0, false, Choice::One, 5, 3),
            comparison(1, true, Choice::Two, 2, 5),
            comparison(2, false, Choice::Tie, 3, 3),
            comparison(3, true, Choice::One, 5, 1),
            comparison(4, false, Choice::Two, 1, 4),
        ];
        let pairs = aggregate(&cs, &[]);
        assert_eq!(pairs.len(), 1);
        let p = &pairs[0];
        assert_eq!((p.comparisons, p.a_wins, p.ties, p.b_wins), (5, 2, 1, 2));
        assert!((p.a_win_rate + p.tie_rate + p.b_win_rate - 1.0).abs() < 1e-12);
        assert_eq!(p.tie_rate, 0.2);
        let (names, m) = win_matrix(&[p]);
        assert_eq!(names, vec!["d2a", "react"]);
        assert_eq!((m[0][1], m[1][0], m[0][0]), (Some(0.4), Some(0.4), Some(0.5)), "the diagonal is 0.5");
    }

    #[test]
    fn unusable_comparisons_are_counted_per_pair_and_left_out_of_the_rates() {
        let gap = |a: &str, b: &str, k| Unusable {
            setting: "random-8".into(),
            a: a.into(),
            b: b.into(),
            k,
            reason: "not JSON".into(),
        };
        let cs = vec![comparison(0, false, Choice::One, 5, 3), comparison(2, false, Choice::Tie, 3, 3)];
        let pairs = aggregate(&cs, &[gap("d2a", "react", 1), gap("d2a", "react", 3), gap("d2a", "llmob", 0)]);
        assert_eq!(pairs.len(), 2, "a pair with no comparison made still shows");
        let p = &pairs[0];
        assert_eq!((p.comparisons, p.unusable, p.a_wins, p.ties), (2, 2, 1, 1));
        assert_eq!((p.a_win_rate, p.tie_rate), (0.5, 0.5), "rates over the comparisons made");
        let q = &pairs[1];
        assert_eq!((q.b.as_str(), q.comparisons, q.unusable, q.a_win_rate), ("llmob", 0, 1, 0.0));
        let (names, m) = win_matrix(&[p, q]);
        assert_eq!(names, vec!["d2a", "react", "llmob"]);
        assert_eq!((m[0][1], m[0][2], m[2][0]), (Some(0.5), None, None), "no comparison made: no rate");
        assert_eq!((m[1][1], m[2][2]), (Some(0.5), Some(0.5)));
    }

    #[test]
    fn the_schema_scores_zero_to_five_and_offers_a_tie() {
        let s = schema().schema;
        assert_eq!(s["properties"]["sequence_one"]["properties"]["coherence"]["maximum"], 5);
        assert_eq!(s["properties"]["more_human_like"]["enum"], json!(["one", "two", "tie"]));
    }

    #[test]
    fn the_prompt_gives_all_six_levels_of_each_criterion() {
        for criterion in ["Naturalness", "Coherence", "Plausibility"] {
            let at = PROMPT.find(criterion).unwrap_or_else(|| panic!("{criterion} is in the rubric"));
            let section = &PROMPT[at..];
            let end = ["Coherence:", "Plausibility:", "After scoring"]
                .iter()
                .filter_map(|n| section[1..].find(n))
                .min()
                .unwrap_or(section.len() - 1);
            let section = &section[..end + 1];
            for level in 0..=5 {
                assert!(
                    section
                        .lines()
                        .any(|l| l.starts_with(&format!("{level} (")) || l.starts_with(&format!("{level}:"))),
                    "{criterion} describes level {level}:\n{section}"
                );
            }
        }
        let system = &judge_messages(&["[a]: x".into()], &["[b]: y".into()])[0];
        assert!(system.content.contains("0 (highly unnatural)") && system.content.contains("4: mostly coherent"));
    }

    #[test]
    fn a_rewrite_is_used_only_when_it_keeps_every_line_and_window() {
        let original: Vec<String> =
            vec!["[09:00 AM - 09:20 AM]: Alice eats.".into(), "[09:20 AM - 09:40 AM]: Alice reads.".into()];
        let kept =
            "Here you are:\n[09:00 AM - 09:20 AM]: Alice has a meal.\n[09:20 AM - 09:40 AM]: Alice reads a book.";
        assert_eq!(kept_lines(kept, &original).unwrap()[0], "[09:00 AM - 09:20 AM]: Alice has a meal.");
        let lost = "[09:00 AM - 09:20 AM]: Alice eats and reads.";
        assert_eq!(kept_lines(lost, &original), None, "a line lost");
        let moved = "[09:00 AM - 09:30 AM]: Alice eats.\n[09:30 AM - 09:40 AM]: Alice reads.";
        assert_eq!(kept_lines(moved, &original), None, "a window changed");
    }
}
