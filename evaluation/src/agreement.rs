//! How far several judges agree on the same comparisons: Cohen's kappa for each pair of judges and
//! Krippendorff's alpha over all of them (nominal data, missing answers allowed). A win rate from one model
//! is only as good as that model's judgement; agreement between independent judges (two models, or a model
//! and people) is the evidence that the rate measures the sequences rather than the judge.

use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::hash::Hash;

/// Cohen's kappa of two raters over the items both rated: `(p_o - p_e) / (1 - p_e)`, observed agreement
/// corrected for the agreement their label frequencies give by chance. `None` with no common item. When
/// chance agreement is already 1 (both raters used one and the same label throughout) kappa is 0/0; such
/// raters agree on every item, so this returns 1.
pub fn cohen_kappa<L: Ord + Clone>(pairs: &[(L, L)]) -> Option<f64> {
    if pairs.is_empty() {
        return None;
    }
    let n = pairs.len() as f64;
    let observed = pairs.iter().filter(|(a, b)| a == b).count() as f64 / n;
    let mut first: BTreeMap<&L, f64> = BTreeMap::new();
    let mut second: BTreeMap<&L, f64> = BTreeMap::new();
    for (a, b) in pairs {
        *first.entry(a).or_default() += 1.0;
        *second.entry(b).or_default() += 1.0;
    }
    let chance: f64 = first.iter().map(|(l, ca)| ca / n * second.get(l).copied().unwrap_or(0.0) / n).sum();
    if (1.0 - chance).abs() < 1e-12 {
        return Some(1.0);
    }
    Some((observed - chance) / (1.0 - chance))
}

/// Krippendorff's alpha for nominal labels: `1 - D_o / D_e` from the coincidence matrix of the values each
/// item received. `units` holds, per item, the labels the raters who answered it gave (an item with fewer
/// than two labels is not pairable and is left out, as the method says). `None` when nothing is pairable;
/// 1 when every pairable item has one label throughout (no disagreement is possible to observe).
pub fn krippendorff_alpha<L: Ord + Clone>(units: &[Vec<L>]) -> Option<f64> {
    let mut coincidence: BTreeMap<(L, L), f64> = BTreeMap::new();
    for values in units.iter().filter(|v| v.len() >= 2) {
        let weight = 1.0 / (values.len() as f64 - 1.0);
        for (i, c) in values.iter().enumerate() {
            for (j, k) in values.iter().enumerate() {
                if i != j {
                    *coincidence.entry((c.clone(), k.clone())).or_default() += weight;
                }
            }
        }
    }
    if coincidence.is_empty() {
        return None;
    }
    let mut marginal: BTreeMap<L, f64> = BTreeMap::new();
    for ((c, _), o) in &coincidence {
        *marginal.entry(c.clone()).or_default() += o;
    }
    let n: f64 = marginal.values().sum();
    let observed: f64 = coincidence.iter().filter(|((c, k), _)| c != k).map(|(_, o)| o).sum();
    let mut expected = 0.0;
    for (c, nc) in &marginal {
        for (k, nk) in &marginal {
            if c != k {
                expected += nc * nk;
            }
        }
    }
    expected /= n - 1.0;
    if expected.abs() < 1e-12 {
        return Some(1.0);
    }
    Some(1.0 - observed / expected)
}

/// Kappa of one pair of judges, over the comparisons both made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairAgreement {
    /// The first judge's name.
    pub a: String,
    /// The second judge's name.
    pub b: String,
    /// Comparisons both judges made (an unusable answer of either leaves the comparison out).
    pub common: usize,
    /// Share of those on which they gave the same result.
    pub observed: Option<f64>,
    /// Cohen's kappa over them (None: no common comparison).
    pub kappa: Option<f64>,
}

/// The judges' agreement, as judge.json keeps it and the report shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Agreement {
    /// Cohen's kappa for every pair of judges.
    pub pairs: Vec<PairAgreement>,
    /// Krippendorff's alpha over all judges and comparisons (None: nothing pairable).
    pub alpha: Option<f64>,
}

/// The agreement of `judges` (name, and each judge's label per item) on the items they share.
pub fn agreement<I: Ord + Clone + Hash, L: Ord + Clone>(judges: &[(String, BTreeMap<I, L>)]) -> Agreement {
    let mut pairs = Vec::new();
    for (i, (name_a, a)) in judges.iter().enumerate() {
        for (name_b, b) in &judges[i + 1..] {
            let common: Vec<(L, L)> =
                a.iter().filter_map(|(item, la)| b.get(item).map(|lb| (la.clone(), lb.clone()))).collect();
            let observed = (!common.is_empty())
                .then(|| common.iter().filter(|(x, y)| x == y).count() as f64 / common.len() as f64);
            pairs.push(PairAgreement {
                a: name_a.clone(),
                b: name_b.clone(),
                common: common.len(),
                observed,
                kappa: cohen_kappa(&common),
            });
        }
    }
    let items: BTreeSet<&I> = judges.iter().flat_map(|(_, m)| m.keys()).collect();
    let units: Vec<Vec<L>> =
        items.into_iter().map(|item| judges.iter().filter_map(|(_, m)| m.get(item).cloned()).collect()).collect();
    Agreement { pairs, alpha: krippendorff_alpha(&units) }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LABELS: [&str; 3] = ["a", "tie", "b"];

    fn varied(n: usize) -> Vec<&'static str> {
        (0..n).map(|i| LABELS[(i * 7 + i / 3) % 3]).collect()
    }

    fn mirror(l: &str) -> &'static str {
        match l {
            "a" => "b",
            "b" => "a",
            _ => "tie",
        }
    }

    #[test]
    fn judges_that_always_agree_have_kappa_and_alpha_one() {
        let labels = varied(30);
        let pairs: Vec<_> = labels.iter().map(|l| (*l, *l)).collect();
        assert_eq!(cohen_kappa(&pairs), Some(1.0));
        let units: Vec<Vec<_>> = labels.iter().map(|l| vec![*l, *l, *l]).collect();
        assert_eq!(krippendorff_alpha(&units), Some(1.0));
    }

    #[test]
    fn a_judge_and_its_mirror_image_have_negative_kappa_and_alpha() {
        let labels: Vec<_> = varied(30).into_iter().filter(|l| *l != "tie").collect();
        assert!(labels.contains(&"a") && labels.contains(&"b"));
        let pairs: Vec<_> = labels.iter().map(|l| (*l, mirror(l))).collect();
        let kappa = cohen_kappa(&pairs).unwrap();
        assert!(kappa < 0.0, "kappa {kappa}");
        let units: Vec<Vec<_>> = labels.iter().map(|l| vec![*l, mirror(l)]).collect();
        let alpha = krippendorff_alpha(&units).unwrap();
        assert!(alpha < 0.0, "alpha {alpha}");
    }

    #[test]
    fn kappa_matches_a_hand_worked_table() {
        // 10 items: both say a on 4, both b on 3, first a / second b on 2, first b / second a on 1.
        // p_o = 0.7; first: a 6, b 4; second: a 5, b 5; p_e = 0.6*0.5 + 0.4*0.5 = 0.5; kappa = 0.4.
        let mut pairs = vec![("a", "a"); 4];
        pairs.extend(vec![("b", "b"); 3]);
        pairs.extend(vec![("a", "b"); 2]);
        pairs.push(("b", "a"));
        assert!((cohen_kappa(&pairs).unwrap() - 0.4).abs() < 1e-12);
        assert_eq!(cohen_kappa::<&str>(&[]), None);
    }

    #[test]
    fn alpha_matches_a_hand_worked_table_and_skips_lone_values() {
        // Two raters, 4 items: (a,a) (a,b) (b,b) (b,b), plus an item only one rater answered.
        // Coincidences: o_aa = 2, o_ab = o_ba = 1, o_bb = 4; n_a = 3, n_b = 5, n = 8.
        // D_o = 2; D_e = (3*5 + 5*3) / 7 = 30/7; alpha = 1 - 2 * 7 / 30 = 8/15.
        let units = vec![vec!["a", "a"], vec!["a", "b"], vec!["b", "b"], vec!["b", "b"], vec!["a"]];
        assert!((krippendorff_alpha(&units).unwrap() - 8.0 / 15.0).abs() < 1e-12);
        assert_eq!(krippendorff_alpha(&[vec!["a"]]), None);
    }

    #[test]
    fn agreement_pairs_judges_on_the_items_both_answered() {
        let labels: Vec<_> = varied(12).into_iter().filter(|l| *l != "tie").collect();
        let one: BTreeMap<usize, &str> = labels.iter().copied().enumerate().collect();
        let mut two = one.clone();
        two.remove(&0);
        let three: BTreeMap<usize, &str> = labels.iter().map(|l| mirror(l)).enumerate().collect();
        let a = agreement(&[("one".into(), one), ("two".into(), two), ("three".into(), three)]);
        assert_eq!(a.pairs.len(), 3);
        assert_eq!((a.pairs[0].common, a.pairs[0].kappa), (labels.len() - 1, Some(1.0)));
        assert!(a.pairs[1].kappa.unwrap() < 0.0);
        assert!(a.alpha.unwrap() < 1.0);
    }
}
