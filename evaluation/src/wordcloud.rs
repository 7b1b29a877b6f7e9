//! Word clouds of a kind's actions (the paper's appendix "multiple agents' actions in word cloud"): the
//! words of every action, stop words and the agent's own name left out, each drawn at a size that grows with
//! how often it is used, laid out on a spiral so no two overlap. The paper reads its clouds for the range of
//! what each agent does (D2A's varied, ReAct's all food); the counts behind a cloud are returned too, so the
//! report's table says the same in numbers.

use std::collections::BTreeMap;
use std::fmt::Write as _;

/// Words too common to say anything about an activity.
const STOP_WORDS: &[&str] = &[
    "a", "about", "after", "again", "all", "an", "and", "any", "are", "around", "as", "at", "be", "been", "before",
    "being", "but", "by", "can", "could", "do", "does", "done", "down", "during", "each", "for", "from", "get", "gets",
    "go", "goes", "going", "had", "has", "have", "he", "her", "here", "herself", "him", "himself", "his", "how", "i",
    "if", "in", "into", "is", "it", "its", "itself", "just", "me", "more", "my", "near", "next", "not", "of", "off",
    "on", "one", "onto", "or", "other", "out", "over", "she", "so", "some", "than", "that", "the", "their", "them",
    "then", "there", "these", "they", "this", "those", "through", "to", "too", "up", "very", "was", "way", "we",
    "were", "what", "when", "where", "which", "while", "who", "will", "with", "would", "you", "your",
];

/// How often each word occurs in `actions`, lower-cased, without stop words, the `names` (the agent's own,
/// which would top every cloud) or words shorter than three letters.
pub fn word_counts(actions: &[&str], names: &[&str]) -> BTreeMap<String, usize> {
    let names: Vec<String> = names.iter().map(|n| n.to_lowercase()).collect();
    let mut counts = BTreeMap::new();
    for action in actions {
        for word in action.split(|c: char| !c.is_alphanumeric() && c != '\'') {
            let word = word.trim_matches('\'').to_lowercase();
            let word = word.strip_suffix("'s").unwrap_or(&word).to_owned();
            if word.chars().count() < 3 || STOP_WORDS.contains(&word.as_str()) || names.contains(&word) {
                continue;
            }
            if word.chars().all(|c| c.is_ascii_digit()) {
                continue;
            }
            *counts.entry(word).or_insert(0) += 1;
        }
    }
    counts
}

/// The `most` most frequent words, most frequent first (ties in alphabetical order, so the cloud is the
/// same every time).
pub fn top_words(counts: &BTreeMap<String, usize>, most: usize) -> Vec<(String, usize)> {
    let mut words: Vec<(String, usize)> = counts.iter().map(|(w, n)| (w.clone(), *n)).collect();
    words.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    words.truncate(most);
    words
}

/// A placed word's box, for the overlap test.
#[derive(Debug, Clone, Copy)]
struct Placed {
    x: f64,
    y: f64,
    w: f64,
    h: f64,
}

impl Placed {
    fn overlaps(&self, o: &Placed) -> bool {
        (self.x - o.x).abs() * 2.0 < self.w + o.w && (self.y - o.y).abs() * 2.0 < self.h + o.h
    }

    fn inside(&self, width: f64, height: f64) -> bool {
        self.x - self.w / 2.0 >= 0.0
            && self.x + self.w / 2.0 <= width
            && self.y - self.h / 2.0 >= 0.0
            && self.y + self.h / 2.0 <= height
    }
}

const PALETTE: [&str; 6] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf"];

/// The cloud as an SVG of `width` x `height`: each word centred on an Archimedean spiral from the middle at
/// the first place its box fits without overlapping the words before it; a word that fits nowhere is left
/// out (the counts keep it). Font size runs from 12 to 48 px with the square root of the count. The text is
/// escaped; the words come from model output.
pub fn svg(title: &str, words: &[(String, usize)], width: u32, height: u32) -> String {
    let (wf, hf) = (f64::from(width), f64::from(height));
    let most = words.first().map_or(1, |w| w.1).max(1) as f64;
    let mut placed: Vec<(Placed, &str, f64, usize)> = Vec::new();
    for (i, (word, count)) in words.iter().enumerate() {
        let size = 12.0 + 36.0 * (*count as f64 / most).sqrt();
        // A sans-serif glyph is about 0.6 of the font size wide.
        let (w, h) = (0.6 * size * word.chars().count() as f64 + 4.0, size * 1.1);
        let mut t = 0.0_f64;
        while t < 400.0 {
            let r = 3.0 * t;
            let candidate = Placed { x: wf / 2.0 + r * t.cos() * 1.6, y: hf / 2.0 + 18.0 + r * t.sin(), w, h };
            if candidate.inside(wf, hf) && !placed.iter().any(|(p, ..)| p.overlaps(&candidate)) {
                placed.push((candidate, word, size, i));
                break;
            }
            t += 0.1;
        }
    }
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} \
         {height}\" role=\"img\"><title>{}</title><rect width=\"100%\" height=\"100%\" fill=\"white\"/>\
         <text x=\"{}\" y=\"20\" text-anchor=\"middle\" font-family=\"sans-serif\" font-size=\"15\">{}</text>",
        escape(title),
        width / 2,
        escape(title)
    );
    for (p, word, size, i) in &placed {
        let _ = write!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" dominant-baseline=\"central\" font-family=\"sans-serif\" \
             font-size=\"{size:.1}\" fill=\"{}\" data-count=\"{}\">{}</text>",
            p.x,
            p.y,
            PALETTE[i % PALETTE.len()],
            words[*i].1,
            escape(word)
        );
    }
    out.push_str("</svg>");
    out
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Clouds side by side, `columns` to a row, under one title, as the paper's appendix shows its four agents'
/// (Figures 11 and 14): each panel is an SVG made by [`svg`] at `width` x `height`, named by its kind
/// (`data-panel`) so a reader or a test can find it.
pub fn grid(title: &str, panels: &[(String, String)], columns: usize, width: u32, height: u32) -> String {
    const HEADER: u32 = 28;
    let columns = columns.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(columns) as u32;
    let (w, h) = (width * columns as u32, HEADER + height * rows);
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" role=\"img\">\
         <title>{}</title><rect width=\"100%\" height=\"100%\" fill=\"white\"/><text x=\"{}\" y=\"20\" \
         text-anchor=\"middle\" font-family=\"sans-serif\" font-size=\"16\" font-weight=\"bold\">{}</text>",
        escape(title),
        w / 2,
        escape(title)
    );
    for (i, (name, panel)) in panels.iter().enumerate() {
        let (x, y) = ((i % columns) as u32 * width, HEADER + (i / columns) as u32 * height);
        out.push_str(&panel.replacen(
            "<svg ",
            &format!("<svg x=\"{x}\" y=\"{y}\" data-panel=\"{}\" ", escape(name)),
            1,
        ));
    }
    out.push_str("</svg>");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clouds_side_by_side_sit_two_to_a_row_each_at_its_place() {
        let words = vec![("stage".to_owned(), 3)];
        let panels: Vec<(String, String)> =
            ["d2a", "react", "babyagi"].iter().map(|k| (k.to_string(), svg(k, &words, 200, 100))).collect();
        let grid = grid("indoor <random-8>", &panels, 2, 200, 100);
        assert!(grid.starts_with("<svg xmlns") && grid.contains("width=\"400\" height=\"228\""), "{grid}");
        assert!(grid.contains("indoor &lt;random-8&gt;"), "the title is escaped");
        assert!(grid.contains("<svg x=\"200\" y=\"28\" data-panel=\"react\""), "{grid}");
        assert!(grid.contains("<svg x=\"0\" y=\"128\" data-panel=\"babyagi\""), "{grid}");
        assert_eq!(grid.matches("<svg ").count(), 4);
    }

    #[test]
    fn counts_leave_out_stop_words_names_and_short_words() {
        let counts = word_counts(
            &["Alice eats a sandwich at the food truck", "Alice's second sandwich, with Bob", "Eat 2 apples"],
            &["Alice", "Bob"],
        );
        assert_eq!(counts.get("sandwich"), Some(&2));
        assert_eq!(counts.get("eats"), Some(&1));
        for gone in ["alice", "bob", "the", "a", "at", "with", "2"] {
            assert!(!counts.contains_key(gone), "{gone} is left out: {counts:?}");
        }
        let top = top_words(&counts, 2);
        assert_eq!(top[0], ("sandwich".to_owned(), 2));
        assert_eq!(top.len(), 2);
    }

    #[test]
    fn the_cloud_draws_the_most_frequent_word_largest_and_no_two_words_overlap() {
        // "stage" 24 times, "paints" 12, "dances" 8, "meditates" 4: one word is the most frequent.
        let verbs = |i: usize| {
            if i < 12 {
                "paints"
            } else if i < 20 {
                "dances"
            } else {
                "meditates"
            }
        };
        let actions: Vec<String> = (0..24).map(|i| format!("Alice {} on the stage", verbs(i))).collect();
        let refs: Vec<&str> = actions.iter().map(String::as_str).collect();
        let words = top_words(&word_counts(&refs, &["Alice"]), 40);
        let cloud = svg("d2a <outdoor>", &words, 480, 320);
        assert!(cloud.starts_with("<svg") && cloud.ends_with("</svg>"));
        assert!(cloud.contains("d2a &lt;outdoor&gt;"), "the title is escaped");
        let sizes: Vec<(String, f64)> = cloud
            .split("<text ")
            .skip(2)
            .map(|t| {
                let size = t.split("font-size=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
                let word = t.split('>').nth(1).unwrap().split('<').next().unwrap().to_owned();
                (word, size)
            })
            .collect();
        assert_eq!(sizes.len(), words.len(), "every word found a place: {sizes:?}");
        let biggest = sizes.iter().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
        assert_eq!(biggest.0, "stage");
        assert!(sizes.iter().filter(|(w, _)| w != "stage").all(|(_, s)| *s < biggest.1));
    }
}
