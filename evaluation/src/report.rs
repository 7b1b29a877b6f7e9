//! `d2a report DIR`: the figures and tables of a run or an experiment, as one self-contained
//! `report.html` (inline SVG, a few lines of script that measure the figures, nothing fetched) and a
//! `report.md` with the same numbers.

use crate::activity;
use crate::categories::{self, CATEGORIES};
use crate::error::EvalError;
use crate::figures::{self, Line, Panel};
use crate::judge::{win_matrix, JudgeResults, JUDGE_FILE};
use crate::metrics::{GroupCurves, Point, LOWER_IS_BETTER};
use crate::model::Evaluator;
use crate::paper::{self, Made, PaperItem};
use crate::runs::{records_of, Collection, GroupKey};
use crate::usage;
use bus_schema::PurposeUsage;
use futures::StreamExt;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Where the report was written.
#[derive(Debug, Clone)]
pub struct ReportFiles {
    /// The page.
    pub html: PathBuf,
    /// The same numbers in Markdown.
    pub md: PathBuf,
    /// Figures drawn.
    pub figures: usize,
}

/// How the report draws what it draws.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReportOptions {
    /// Draw every desire as its value; by default the paper's case-study orientation (hunger, thirst and
    /// sleepiness as 10 minus the value, so that higher is better in every panel).
    pub raw_desires: bool,
}

/// HTML-escapes text.
pub fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

struct Page {
    html: String,
    md: String,
    figures: usize,
    /// The paper's items the experiments below say they make.
    items: Vec<PaperItem>,
    /// Item id -> the report's figures (or tables) that are it.
    made: BTreeMap<String, Vec<String>>,
}

impl Page {
    fn heading(&mut self, level: usize, text: &str) {
        let _ = writeln!(self.html, "<h{level}>{}</h{level}>", escape(text));
        let _ = writeln!(self.md, "\n{} {text}\n", "#".repeat(level));
    }
    fn para(&mut self, text: &str) {
        let _ = writeln!(self.html, "<p>{}</p>", escape(text));
        let _ = writeln!(self.md, "{text}\n");
    }
    /// The paper's items that are the report's figure `made` of `setting` (and of line `line`, for
    /// figures of one kind).
    fn tags(&self, made: Made, setting: &str, line: Option<&str>) -> Vec<PaperItem> {
        self.items.iter().filter(|i| i.is(made, setting, line)).cloned().collect()
    }

    /// Notes that `name` is each of `tags`; returns how the caption names them ("" for none).
    fn mark(&mut self, name: &str, tags: &[PaperItem]) -> String {
        for t in tags {
            self.made.entry(t.id.clone()).or_default().push(name.to_owned());
        }
        tags.iter().map(|t| format!("{} of the paper: {}. ", t.number, t.caption)).collect()
    }

    fn figure(&mut self, name: &str, caption: &str, svg: &str, tags: &[PaperItem]) {
        self.figures += 1;
        let paper = self.mark(name, tags);
        let ids: Vec<&str> = tags.iter().map(|t| t.id.as_str()).collect();
        let (attr, strong) = if ids.is_empty() {
            (String::new(), String::new())
        } else {
            (format!(" data-paper=\"{}\"", escape(&ids.join(" "))), format!("<strong>{}</strong>", escape(&paper)))
        };
        let _ = writeln!(
            self.html,
            "<figure class=\"figure\" data-figure=\"{}\"{attr}>{svg}<figcaption>{strong}{}</figcaption></figure>",
            escape(name),
            escape(caption)
        );
        // Named, setting included: the table that follows in report.md says nothing of its setting itself.
        let _ = writeln!(self.md, "_Figure {name}: {paper}{caption} (in report.html)_\n");
    }
    fn table(&mut self, header: &[String], rows: &[Vec<String>]) {
        self.html.push_str("<table><thead><tr>");
        for h in header {
            let _ = write!(self.html, "<th>{}</th>", escape(h));
        }
        self.html.push_str("</tr></thead><tbody>");
        for r in rows {
            self.html.push_str("<tr>");
            for c in r {
                let _ = write!(self.html, "<td>{}</td>", escape(c));
            }
            self.html.push_str("</tr>");
        }
        self.html.push_str("</tbody></table>\n");
        let _ = writeln!(self.md, "| {} |", header.join(" | "));
        let _ = writeln!(self.md, "|{}", " --- |".repeat(header.len()));
        for r in rows {
            let _ =
                writeln!(self.md, "| {} |", r.iter().map(|c| c.replace('|', "\\|")).collect::<Vec<_>>().join(" | "));
        }
        self.md.push('\n');
    }
}

/// A pair's three rates for the table, "-" each when no comparison of the pair was made.
fn rates(pair: &crate::judge::PairResult) -> [String; 3] {
    pair.rates().map_or_else(|| ["-".to_owned(), "-".to_owned(), "-".to_owned()], |r| r.map(|v| format!("{v:.2}")))
}

fn fmt_point(p: Option<&Point>) -> String {
    p.map_or("-".to_owned(), |p| {
        if p.trials > 1 {
            format!("{:.2} ± {:.2}", p.mean, p.std)
        } else {
            format!("{:.2}", p.mean)
        }
    })
}

/// The categories the evaluator gave, per action, and the actions it could not categorise.
struct Assigned {
    /// Action -> its categories.
    categories: BTreeMap<String, Vec<String>>,
    /// Actions whose answer was out of format even after the re-ask (left out of the shares; not cached, so
    /// a rerun asks again).
    unusable: Vec<String>,
    /// The evaluator's model use.
    usage: Vec<PurposeUsage>,
}

/// Assigns categories to every distinct action of the groups. One answer out of format leaves that action
/// out rather than throwing away every other; any other failure (the server gone) stops the report.
async fn assign_categories(evaluator: &Evaluator, actions: Vec<String>) -> Result<Assigned, EvalError> {
    let results: Vec<_> = futures::stream::iter(actions)
        .map(|a| async move {
            let result = categories::categorise(evaluator, &a).await;
            (a, result)
        })
        .buffered(evaluator.concurrency())
        .collect()
        .await;
    let mut out = Assigned { categories: BTreeMap::new(), unusable: Vec::new(), usage: Vec::new() };
    let mut total: BTreeMap<String, PurposeUsage> = BTreeMap::new();
    for (action, result) in results {
        match result {
            Ok((cats, usage)) => {
                out.categories.insert(action, cats);
                for u in usage {
                    total
                        .entry(u.purpose.clone())
                        .or_insert_with(|| PurposeUsage { purpose: u.purpose.clone(), ..Default::default() })
                        .add(&u);
                }
            }
            Err(EvalError::Llm(llm::LlmError::Malformed { reason, .. })) => {
                tracing::warn!(%action, %reason, "the evaluator's categories are unusable; action left out");
                out.unusable.push(action);
            }
            Err(e) => return Err(e),
        }
    }
    out.usage = total.into_values().collect();
    Ok(out)
}

/// Writes `DIR/report.html` and `DIR/report.md`. With an evaluator, every action gets its categories from
/// it; without, the category section says it was skipped. The paper's items the experiments below name
/// (see [`paper`]) are listed first and carry the paper's numbers where they are drawn.
pub async fn report(
    dir: &Path,
    evaluator: Option<&Evaluator>,
    options: &ReportOptions,
) -> Result<ReportFiles, EvalError> {
    let collection = Collection::load(dir)?;
    let groups = collection.groups();
    let many = collection.many_agents();
    let items = paper::items(dir)?;
    let mut page = Page { html: String::new(), md: String::new(), figures: 0, items, made: BTreeMap::new() };
    let title = format!("D2A report: {}", dir.display());
    let _ = writeln!(page.md, "# {title}");
    let trials: usize = collection.trials.values().map(Vec::len).sum();
    page.para(&format!(
        "{trials} trace(s) below {}; {} curve group(s). Dissatisfaction is the sum over desire dimensions of each \
         value's shortfall from its expected value; step 0 is delta^0, the initial values' dissatisfaction. \
         Bands and ± give the standard deviation across trials.",
        dir.display(),
        groups.len()
    ));
    // The list of the paper's items goes here once the page knows which it drew.
    let index_at = (page.html.len(), page.md.len());
    let settings: Vec<String> = collection.trials.keys().cloned().collect();
    let curves: BTreeMap<&GroupKey, GroupCurves> = groups
        .iter()
        .map(|(k, ts)| (k, GroupCurves::of(&ts.iter().map(|t| records_of(t, &k.agent)).collect::<Vec<_>>())))
        .collect();

    // Dissatisfaction.
    for setting in &settings {
        let in_setting: Vec<(&GroupKey, &GroupCurves)> =
            curves.iter().filter(|(k, _)| &k.setting == setting).map(|(k, c)| (*k, c)).collect();
        if in_setting.is_empty() {
            continue;
        }
        let name = if setting.is_empty() { String::new() } else { format!(" ({setting})") };
        page.heading(2, &format!("Dissatisfaction{name}"));
        let lines: Vec<Line> =
            in_setting.iter().map(|(k, c)| Line { label: k.label(many), points: &c.total }).collect();
        let svg = figures::curves(&format!("Dissatisfaction per step{name}"), "dissatisfaction", &lines)?;
        let tags = page.tags(Made::Dissatisfaction, setting, None);
        page.figure(
            &format!("dissatisfaction{name}"),
            "Total dissatisfaction per step from delta^0, mean and spread across trials, one line per agent kind.",
            &svg,
            &tags,
        );
        // The paper's items of only some lines (an ablation's panel): a figure each.
        let subsets: Vec<PaperItem> = page
            .items
            .iter()
            .filter(|i| i.figure == Made::Dissatisfaction && &i.setting == setting && !i.lines.is_empty())
            .cloned()
            .collect();
        for item in subsets {
            let lines: Vec<Line> = in_setting
                .iter()
                .filter(|(k, _)| item.lines.contains(&k.kind))
                .map(|(k, c)| Line { label: k.label(many), points: &c.total })
                .collect();
            if lines.is_empty() {
                continue;
            }
            let title = format!("Dissatisfaction per step{name}: {}", item.lines.join(", "));
            let svg = figures::curves(&title, "dissatisfaction", &lines)?;
            page.figure(
                &format!("dissatisfaction {}{name}", item.id),
                &format!("Total dissatisfaction per step of {} only.", item.lines.join(", ")),
                &svg,
                std::slice::from_ref(&item),
            );
        }
        let steps: Vec<u32> = {
            let mut s: Vec<u32> = in_setting.iter().flat_map(|(_, c)| c.total.iter().map(|p| p.step)).collect();
            s.sort_unstable();
            s.dedup();
            s
        };
        let header: Vec<String> =
            std::iter::once("kind".to_owned()).chain(steps.iter().map(|s| format!("step {s}"))).collect();
        let rows: Vec<Vec<String>> = in_setting
            .iter()
            .map(|(k, c)| {
                std::iter::once(k.label(many))
                    .chain(steps.iter().map(|s| fmt_point(c.total.iter().find(|p| p.step == *s))))
                    .collect()
            })
            .collect();
        page.table(&header, &rows);
        let dims: Vec<String> = {
            let mut d: Vec<String> = in_setting.iter().flat_map(|(_, c)| c.by_dimension.keys().cloned()).collect();
            d.sort();
            d.dedup();
            d
        };
        let panels: Vec<Panel> = dims
            .iter()
            .map(|d| Panel {
                title: d.clone(),
                lines: in_setting
                    .iter()
                    .filter_map(|(k, c)| c.by_dimension.get(d).map(|pts| Line { label: k.label(many), points: pts }))
                    .collect(),
                reference: None,
            })
            .collect();
        let svg = figures::panels(&format!("Dissatisfaction per dimension{name}"), &panels, None)?;
        let tags = page.tags(Made::Dimensions, setting, None);
        page.figure(
            &format!("dimensions{name}"),
            "Dissatisfaction per desire dimension per step, one line per agent kind (bars: one standard \
             deviation across trials; the kinds set a little apart, so none hides another); every panel on the \
             same scale.",
            &svg,
            &tags,
        );
        let header = vec!["kind".to_owned(), "dimension".to_owned(), "delta^0".to_owned(), "last step".to_owned()];
        let rows: Vec<Vec<String>> = in_setting
            .iter()
            .flat_map(|(k, c)| {
                c.by_dimension
                    .iter()
                    .map(move |(d, pts)| vec![k.label(many), d.clone(), fmt_point(pts.first()), fmt_point(pts.last())])
            })
            .collect();
        page.table(&header, &rows);
        for (k, c) in &in_setting {
            // The paper's orientation: a desire where lower is better drawn as 10 minus its value.
            let drawn: Vec<(String, Vec<Point>, Option<f64>)> = c
                .desires
                .iter()
                .map(|(d, pts)| {
                    let expected = c.expected.get(d).copied();
                    if options.raw_desires || !LOWER_IS_BETTER.contains(&d.as_str()) {
                        (d.clone(), pts.clone(), expected)
                    } else {
                        let flipped = pts.iter().map(|p| Point { mean: 10.0 - p.mean, ..p.clone() }).collect();
                        (format!("{d} (10 - value)"), flipped, expected.map(|e| 10.0 - e))
                    }
                })
                .collect();
            let panels: Vec<Panel> = drawn
                .iter()
                .map(|(title, pts, reference)| Panel {
                    title: title.clone(),
                    lines: vec![Line { label: format!("{} value", k.label(many)), points: pts }],
                    reference: *reference,
                })
                .collect();
            let label = k.label(many);
            let svg =
                figures::panels(&format!("Desire values of {} as {}{name}", k.agent, k.kind), &panels, Some(10.5))?;
            let orientation = if options.raw_desires {
                "every desire as its value (--raw-desires), so for hunger, thirst and sleepiness lower is better"
            } else {
                "hunger, thirst and sleepiness drawn as 10 minus the value, as the paper does, so that higher is \
                 better in every panel (--raw-desires draws the values)"
            };
            let tags = page.tags(Made::Desires, setting, Some(&k.kind));
            page.figure(
                &format!("desires {label}{name}"),
                &format!(
                    "Each desire's value per step ({label}; bars: one standard deviation across trials), dashed: \
                     its expected value; every panel on the same scale; {orientation}."
                ),
                &svg,
                &tags,
            );
        }
    }

    // Activity sequences.
    page.heading(2, "Activity sequences");
    for (k, ts) in &groups {
        for t in ts {
            let setting = if k.setting.is_empty() { String::new() } else { format!("{} ", k.setting) };
            page.heading(3, &format!("{setting}{} as {}, {}", k.agent, k.kind, t.label));
            let lines = activity::sequence(&records_of(t, &k.agent));
            let _ = writeln!(page.html, "<pre class=\"activity\">{}</pre>", escape(&lines.join("\n")));
            let _ = writeln!(page.md, "```\n{}\n```\n", lines.join("\n"));
        }
    }

    // Word clouds (the paper's appendix, Figures 11 and 14): each kind's words, to see the range of what it
    // does, the kinds of one setting side by side as the paper draws them.
    page.heading(2, "Word clouds");
    page.para("The words of each kind's actions over all its trials (stop words and the agent's own name left out), each drawn larger the more often it is used; the kinds of a setting side by side.");
    let mut by_setting: std::collections::BTreeMap<&str, Vec<KindWords>> = std::collections::BTreeMap::new();
    for (k, ts) in &groups {
        let actions: Vec<&str> =
            ts.iter().flat_map(|t| records_of(t, &k.agent)).filter(|r| !r.absent).map(|r| r.action.as_str()).collect();
        let words = crate::wordcloud::top_words(&crate::wordcloud::word_counts(&actions, &[&k.agent]), 60);
        if !words.is_empty() {
            by_setting.entry(k.setting.as_str()).or_default().push((k, words));
        }
    }
    for (setting, clouds) in &by_setting {
        let named = if setting.is_empty() { String::new() } else { format!(" ({setting})") };
        let panels: Vec<(String, String)> = clouds
            .iter()
            .map(|(k, words)| {
                let label = k.label(many);
                (label.clone(), crate::wordcloud::svg(&label, words, 520, 340))
            })
            .collect();
        let svg = crate::wordcloud::grid(&format!("word clouds{named}"), &panels, 2, 520, 340);
        let mut tags: Vec<PaperItem> = Vec::new();
        for (k, _) in clouds {
            for t in page.tags(Made::Wordclouds, setting, Some(&k.kind)) {
                if !tags.iter().any(|x| x.id == t.id) {
                    tags.push(t);
                }
            }
        }
        let labels: Vec<String> = panels.iter().map(|(l, _)| l.clone()).collect();
        page.figure(
            &format!("wordclouds{named}"),
            &format!("The words of each kind's actions{named}: {}.", labels.join(", ")),
            &svg,
            &tags,
        );
        // The ten most used words of each kind, side by side too.
        let mut header = vec!["rank".to_owned()];
        header.extend(labels.iter().cloned());
        let rows: Vec<Vec<String>> = (0..10)
            .map(|i| {
                let mut row = vec![(i + 1).to_string()];
                row.extend(clouds.iter().map(|(_, w)| w.get(i).map_or(String::new(), |(w, n)| format!("{w} ({n})"))));
                row
            })
            .filter(|row| row.iter().skip(1).any(|c| !c.is_empty()))
            .collect();
        page.table(&header, &rows);
    }

    // Action categories.
    page.heading(2, "Action categories");
    let mut eval_usage = Vec::new();
    match evaluator {
        None => page.para("Skipped (--no-categories): no model was asked."),
        Some(ev) => {
            let mut actions: Vec<String> = groups
                .iter()
                .flat_map(|(k, ts)| {
                    ts.iter().flat_map(move |t| {
                        records_of(t, &k.agent).into_iter().filter(|r| !r.absent).map(|r| r.action.clone())
                    })
                })
                .collect();
            actions.sort();
            actions.dedup();
            let Assigned { categories: assigned, unusable, usage } = assign_categories(ev, actions).await?;
            eval_usage = usage;
            page.para(
                "Each action was put in one or more of the paper's six categories by the evaluator's model, choosing \
                 only among the six (a constrained answer); bars give the share of a kind's actions in each.",
            );
            if !unusable.is_empty() {
                page.para(&format!(
                    "{} of {} distinct actions are left out: the evaluator's answer was out of format even after its \
                     re-ask (a rerun of d2a report asks again): {}.",
                    unusable.len(),
                    unusable.len() + assigned.len(),
                    unusable.iter().map(|a| format!("\"{a}\"")).collect::<Vec<_>>().join("; ")
                ));
            }
            for setting in &settings {
                let mut series = Vec::new();
                let mut rows = Vec::new();
                for (k, ts) in groups.iter().filter(|(k, _)| &k.setting == setting) {
                    let cats: Vec<&Vec<String>> = ts
                        .iter()
                        .flat_map(|t| records_of(t, &k.agent).into_iter().filter(|r| !r.absent))
                        .filter_map(|r| assigned.get(&r.action))
                        .collect();
                    let n = cats.len().max(1) as f64;
                    let counts = categories::count(cats.iter().copied());
                    series.push((
                        k.label(many),
                        CATEGORIES.iter().map(|c| counts[*c] as f64 * 100.0 / n).collect::<Vec<_>>(),
                    ));
                    rows.push(
                        std::iter::once(k.label(many))
                            .chain(std::iter::once(cats.len().to_string()))
                            .chain(CATEGORIES.iter().map(|c| counts[*c].to_string()))
                            .collect(),
                    );
                }
                if series.is_empty() {
                    continue;
                }
                let name = if setting.is_empty() { String::new() } else { format!(" ({setting})") };
                let svg = figures::bars(&format!("Action categories{name}"), &CATEGORIES, &series)?;
                let tags = page.tags(Made::Categories, setting, None);
                page.figure(
                    &format!("categories{name}"),
                    "Share of actions per category, per agent kind (an action may be in several).",
                    &svg,
                    &tags,
                );
                let header: Vec<String> = ["kind", "actions"]
                    .iter()
                    .map(|s| s.to_string())
                    .chain(CATEGORIES.iter().map(|c| c.to_string()))
                    .collect();
                page.table(&header, &rows);
            }
        }
    }

    // Language-model use.
    page.heading(2, "Language-model use");
    page.para("Calls, tokens (or characters, where a backend reports none) and time per purpose, summed over every participant of the trials.");
    let header: Vec<String> = ["setting", "kind", "purpose", "calls", "prompt tokens", "completion tokens", "seconds"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut rows = Vec::new();
    let row = |setting: &str, kind: &str, u: &PurposeUsage| {
        vec![
            setting.to_owned(),
            kind.to_owned(),
            u.purpose.clone(),
            u.calls.to_string(),
            u.prompt_tokens.to_string(),
            u.completion_tokens.to_string(),
            format!("{:.1}", u.millis as f64 / 1000.0),
        ]
    };
    for (k, ts) in &groups {
        let by = usage::by_purpose(ts.iter().flat_map(|t| t.records.iter()));
        for u in by.values() {
            rows.push(row(&k.setting, &k.label(many), u));
        }
        rows.push(row(&k.setting, &k.label(many), &usage::total(&by)));
    }
    for u in &eval_usage {
        rows.push(row("", "evaluator (categories)", u));
    }
    page.table(&header, &rows);

    // The judge, where it ran: on this directory, and on each experiment directly below it (`d2a
    // reproduce`), whose settings are named with the experiment's name as the curves' are.
    for (prefix, judge_dir) in judge_dirs(dir)? {
        let judge_path = judge_dir.join(JUDGE_FILE);
        let results = JudgeResults::read(&judge_path)?;
        let of = if prefix.is_empty() { String::new() } else { format!(": {}", prefix.trim_end_matches('/')) };
        page.heading(2, &format!("Likelihood (pairwise judge){of}"));
        page.para(&format!(
            "{} comparisons per pair, positions swapped in half of them{}. Cells: the row kind's win rate against the column kind (ties make a pair's two rates sum below 100%).",
            results.k,
            rewrite_note(&results)
        ));
        let judge_usage = results.usage.iter().fold(PurposeUsage::default(), |mut t, u| {
            t.add(u);
            t
        });
        page.para(&format!(
            "The judge's model use: {} calls, {} prompt and {} completion tokens, {:.1} s.",
            judge_usage.calls,
            judge_usage.prompt_tokens,
            judge_usage.completion_tokens,
            judge_usage.millis as f64 / 1000.0
        ));
        let settings: std::collections::BTreeSet<&String> = results.pairs.iter().map(|p| &p.setting).collect();
        for setting in settings {
            let pairs: Vec<_> = results.pairs.iter().filter(|p| &p.setting == setting).collect();
            let (names, m) = win_matrix(&pairs);
            let full = format!("{prefix}{setting}");
            let name = if full.is_empty() { String::new() } else { format!(" ({full})") };
            let svg = figures::heatmap(&format!("Win rate{name}"), &names, &m)?;
            let tags = page.tags(Made::Heatmap, &full, None);
            page.figure(
                &format!("heatmap{name}"),
                "Win rate of the row kind against the column kind; the diagonal is set to 0.5, as the paper does.",
                &svg,
                &tags,
            );
            let header: Vec<String> = [
                "a",
                "b",
                "comparisons",
                "a wins",
                "ties",
                "b wins",
                "a win rate",
                "tie rate",
                "b win rate",
                "unusable",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            let rows: Vec<Vec<String>> = pairs
                .iter()
                .map(|p| {
                    let [a_wins, ties, b_wins] = rates(p);
                    vec![
                        p.a.clone(),
                        p.b.clone(),
                        p.comparisons.to_string(),
                        p.a_wins.to_string(),
                        p.ties.to_string(),
                        p.b_wins.to_string(),
                        a_wins,
                        ties,
                        b_wins,
                        p.unusable.to_string(),
                    ]
                })
                .collect();
            page.table(&header, &rows);
        }
        if let Some(agreement) = &results.agreement {
            page.heading(3, "How far the judges agree");
            let names: Vec<String> = results.judges.iter().map(|j| format!("{} ({})", j.name, j.model)).collect();
            page.para(&format!(
                "Judges: {}. Cohen's kappa for each pair over the comparisons both made; Krippendorff's alpha over all: {}.",
                names.join(", "),
                agreement.alpha.map_or("- (nothing pairable)".to_owned(), |a| format!("{a:.2}"))
            ));
            let header: Vec<String> = ["judge", "judge", "common comparisons", "same result", "kappa"]
                .iter()
                .map(|s| s.to_string())
                .collect();
            let rows: Vec<Vec<String>> = agreement
                .pairs
                .iter()
                .map(|p| {
                    vec![
                        p.a.clone(),
                        p.b.clone(),
                        p.common.to_string(),
                        p.observed.map_or("-".to_owned(), |o| format!("{:.0}%", o * 100.0)),
                        p.kappa.map_or("-".to_owned(), |k| format!("{k:.2}")),
                    ]
                })
                .collect();
            page.table(&header, &rows);
        }
        consistency_section(&mut page, &judge_dir, &prefix)?;
    }

    paper_index(&mut page, index_at);

    let html = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head>\
         <body><h1>{}</h1>\n{}\n<pre id=\"figure-sizes\" hidden></pre>\n<script>{SCRIPT}</script></body></html>\n",
        escape(&title),
        escape(&title),
        page.html
    );
    let html_path = dir.join("report.html");
    let md_path = dir.join("report.md");
    std::fs::write(&html_path, html).map_err(EvalError::io(&html_path))?;
    std::fs::write(&md_path, &page.md).map_err(EvalError::io(&md_path))?;
    Ok(ReportFiles { html: html_path, md: md_path, figures: page.figures })
}

/// Puts the list of the paper's items the experiments name at `at` (HTML and Markdown offsets): each with
/// the report's figures that are it, or why there are none; nothing when no experiment names any.
fn paper_index(page: &mut Page, at: (usize, usize)) {
    if page.items.is_empty() {
        return;
    }
    let mut index =
        Page { html: String::new(), md: String::new(), figures: 0, items: Vec::new(), made: BTreeMap::new() };
    index.heading(2, "The paper's figures and tables");
    index.para(
        "Each item of the paper the experiments below make, under the paper's number; its figures below carry the \
         same number in their captions.",
    );
    let header: Vec<String> = ["paper", "caption", "in this report"].iter().map(|s| s.to_string()).collect();
    let mut rows: Vec<Vec<String>> = page
        .items
        .iter()
        .map(|item| {
            let shown = match page.made.get(&item.id) {
                Some(names) => names.iter().map(|n| format!("figure {n}")).collect::<Vec<_>>().join("; "),
                None => not_made(item),
            };
            vec![item.number.clone(), item.caption.clone(), shown]
        })
        .collect();
    for (number, where_) in paper::ELSEWHERE {
        rows.push(vec![number.to_owned(), String::new(), format!("not a figure of runs: {where_}")]);
    }
    rows.sort_by_key(|r| paper::order(&r[0]));
    index.table(&header, &rows);
    page.html.insert_str(at.0, &index.html);
    page.md.insert_str(at.1, &index.md);
}

/// A kind's group and its most used words, for the setting's word clouds.
type KindWords<'a> = (&'a GroupKey, Vec<(String, usize)>);

/// Why a report holds no figure for `item`.
fn not_made(item: &PaperItem) -> String {
    match item.figure {
        Made::Heatmap => {
            format!("not made: no judge.json for {} (d2a judge on its experiment directory)", item.setting)
        }
        Made::Consistency => {
            format!("not made: no human.json for {} (d2a judge --export-human, then --import-human)", item.setting)
        }
        Made::Categories => "not made: the categories were skipped (--no-categories)".to_owned(),
        _ if item.lines.is_empty() => format!("not made: no trials of {}", item.setting),
        _ => format!("not made: no trials of {} in {}", item.lines.join(", "), item.setting),
    }
}

/// The directories whose judge.json the report draws, each with the prefix its settings take: `dir` itself
/// (no prefix), then each experiment directly below it (`outdoor/`).
fn judge_dirs(dir: &Path) -> Result<Vec<(String, PathBuf)>, EvalError> {
    paper::holding(dir, JUDGE_FILE)
}

/// The paper's consistency table (people against the judge), from the human.json `d2a judge
/// --import-human` wrote beside judge.json, when it did.
fn consistency_section(page: &mut Page, judge_dir: &Path, prefix: &str) -> Result<(), EvalError> {
    let path = judge_dir.join("human.json");
    if !path.is_file() {
        return Ok(());
    }
    let bytes = std::fs::read(&path).map_err(EvalError::io(&path))?;
    let human: crate::human_judges::HumanConsistency = serde_json::from_slice(&bytes)
        .map_err(|e| EvalError::Malformed { path: path.clone(), message: format!("not people's agreement: {e}") })?;
    page.heading(3, "People and the judge");
    let setting = prefix.trim_end_matches('/');
    let tags: Vec<PaperItem> =
        page.items.iter().filter(|i| i.figure == Made::Consistency && i.setting == setting).cloned().collect();
    let name = format!("consistency{}", if setting.is_empty() { String::new() } else { format!(" ({setting})") });
    let paper = page.mark(&name, &tags);
    // Marked in the page as a figure is, so that the paper's Table 1 can be found by its id.
    let ids: Vec<&str> = tags.iter().map(|t| t.id.as_str()).collect();
    let _ = writeln!(
        page.html,
        "<div class=\"table\" data-table=\"{}\" data-paper=\"{}\">",
        escape(&name),
        escape(&ids.join(" "))
    );
    let pct = |x: Option<f64>| x.map_or("-".to_owned(), |v| format!("{:.0}%", v * 100.0));
    page.para(&format!(
        "{paper}How often each person's answer was the judge's, per criterion and overall, from {}.",
        path.display()
    ));
    let header: Vec<String> = ["person", "pairs", "naturalness", "coherence", "plausibility", "overall"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let rows: Vec<Vec<String>> = human
        .annotators
        .iter()
        .map(|a| {
            vec![
                a.annotator.clone(),
                a.items.to_string(),
                pct(a.agreement[0]),
                pct(a.agreement[1]),
                pct(a.agreement[2]),
                pct(a.agreement[3]),
            ]
        })
        .collect();
    page.table(&header, &rows);
    let header: Vec<String> =
        ["people's consensus", "pairs", "the judge consistent"].iter().map(|s| s.to_string()).collect();
    let rows: Vec<Vec<String>> =
        human.groups.iter().map(|g| vec![g.consensus.clone(), g.items.to_string(), pct(g.model_consistency)]).collect();
    page.table(&header, &rows);
    page.html.push_str("</div>\n");
    Ok(())
}

/// How many sequences the judge saw rewritten (a rewrite that lost lines is not used).
fn rewrite_note(results: &JudgeResults) -> String {
    if !results.rewrite {
        return String::new();
    }
    let seqs: Vec<_> = results.players.values().flat_map(|k| k.values().flatten()).collect();
    let rewritten = seqs.iter().filter(|s| s.rewritten.is_some()).count();
    format!(
        ", {rewritten} of {} sequences rewritten into one style first (the others, whose rewrite lost lines or time windows, as written)",
        seqs.len()
    )
}

const STYLE: &str = "body{font-family:sans-serif;max-width:900px;margin:2em auto;padding:0 1em;color:#222}\
figure{margin:1.5em 0}figure svg{display:block;max-width:100%;height:auto}figcaption{font-size:.9em;color:#555}\
table{border-collapse:collapse;margin:1em 0;font-size:.85em}td,th{border:1px solid #ccc;padding:.2em .5em;text-align:left}\
pre.activity{background:#f6f6f6;padding:.6em;white-space:pre-wrap}";

/// Measures every figure once laid out and writes the sizes into the page (read by the browser test, and
/// harmless otherwise: the block is hidden).
const SCRIPT: &str = "window.addEventListener('load',function(){var out=[];\
document.querySelectorAll('figure.figure').forEach(function(f){var s=f.querySelector('svg');\
var r=s?s.getBoundingClientRect():{width:0,height:0};f.dataset.width=Math.round(r.width);f.dataset.height=Math.round(r.height);\
out.push(f.dataset.figure+'='+Math.round(r.width)+'x'+Math.round(r.height));});\
var p=document.getElementById('figure-sizes');p.textContent=out.join('\\n');p.dataset.count=out.length;p.dataset.done='yes';});";
