//! People as judges, played by the test: a questionnaire's answer template filled in with the model judge's
//! own choices, so that the consistency table it gives can be checked by hand (full agreement).

use serde_json::Value;

/// `template` (the `answers-template.csv` of `d2a judge --export-human`) answered by `annotator` exactly as
/// the judge whose `judge.json` is `results` answered each pair: per criterion the sequence it scored
/// higher (or a tie), and its overall verdict.
pub fn answered_as_the_model(template: &str, results: &Value, annotator: &str) -> String {
    let pick = |one: &Value, two: &Value, c: &str| match one[c].as_u64().cmp(&two[c].as_u64()) {
        std::cmp::Ordering::Greater => "one",
        std::cmp::Ordering::Less => "two",
        std::cmp::Ordering::Equal => "tie",
    };
    let mut filled = String::from(template.lines().next().expect("the template has a header"));
    filled.push('\n');
    for row in template.lines().skip(1) {
        let item = row.split(',').nth(1).expect("a pair's item");
        let parts: Vec<&str> = item.split('|').collect();
        let [setting, a, b, k] = parts[..] else { panic!("an item is setting|a|b|k, not {item:?}") };
        let comparisons = results["comparisons"].as_array().expect("judge.json's comparisons");
        let c = comparisons
            .iter()
            .find(|c| {
                c["setting"] == setting
                    && c["a"] == a
                    && c["b"] == b
                    && c["k"].as_u64().map(|n| n.to_string()) == Some(k.to_owned())
            })
            .unwrap_or_else(|| panic!("no comparison {item} in judge.json"));
        let (one, two) = (&c["verdict"]["sequence_one"], &c["verdict"]["sequence_two"]);
        filled.push_str(&format!(
            "{annotator},{item},{},{},{},{}\n",
            pick(one, two, "naturalness"),
            pick(one, two, "coherence"),
            pick(one, two, "plausibility"),
            c["verdict"]["more_human_like"].as_str().expect("an overall verdict")
        ));
    }
    filled
}
