//! The retrieval metric: on held-out labeled episodes, embed every (s0, g) and every
//! instruction; within fixed batches, rank transitions for each instruction (and
//! instructions for each transition); top-k accuracy is the share of rows with a positive
//! (same instruction) among the k most similar. Batches follow episode order; the last partial
//! batch is kept as its own smaller batch, and chance is computed for the actual batch sizes
//! and positive counts, so it stays exact.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Accuracies for one batch size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Retrieval {
    /// Batch size.
    pub batch_size: usize,
    /// Batches used.
    pub batches: usize,
    /// Rows scored.
    pub rows: usize,
    /// text -> transition, top 1.
    pub text_to_transition_top1: f64,
    /// text -> transition, top 5.
    pub text_to_transition_top5: f64,
    /// transition -> text, top 1.
    pub transition_to_text_top1: f64,
    /// transition -> text, top 5.
    pub transition_to_text_top5: f64,
    /// Chance level of top 1 (expected accuracy of a random ranking).
    pub chance_top1: f64,
    /// Chance level of top 5.
    pub chance_top5: f64,
    /// text -> transition top 5 per scene of the row.
    pub per_scene_text_to_transition_top5: BTreeMap<String, f64>,
}

/// Probability that a random ranking of `n` items puts at least one of `p` positives in the top `k`.
#[must_use]
pub fn chance(n: usize, p: usize, k: usize) -> f64 {
    if k >= n {
        return 1.0;
    }
    // 1 - C(n - p, k) / C(n, k)
    let mut none = 1.0;
    for i in 0..k {
        if n - p < i + 1 {
            return 1.0;
        }
        none *= (n - p - i) as f64 / (n - i) as f64;
    }
    1.0 - none
}

fn hit(scores: &[f32], positive: &dyn Fn(usize) -> bool, k: usize) -> bool {
    // The best positive is in the top k when fewer than k negatives score at least as high
    // (ties count against the model, so a constant model scores at chance level or below).
    let best = (0..scores.len())
        .filter(|j| positive(*j))
        .map(|j| scores[j])
        .fold(f32::NEG_INFINITY, f32::max);
    let above = (0..scores.len())
        .filter(|j| !positive(*j) && scores[*j] >= best)
        .count();
    above < k
}

/// Retrieval accuracies of `text` against `image` embeddings (already L2-normalized,
/// `n x d`), positives by `classes`, in batches of `batch_size`.
#[must_use]
#[allow(
    clippy::many_single_char_names,
    reason = "the names follow the math (n, d, k, w, x, dx)"
)]
pub fn retrieval(
    text: &[f32],
    image: &[f32],
    d: usize,
    classes: &[u32],
    scenes: &[String],
    batch_size: usize,
) -> Retrieval {
    let n = classes.len();
    let mut r = Retrieval {
        batch_size,
        ..Retrieval::default()
    };
    let (mut t1, mut t5, mut v1, mut v5, mut c1, mut c5) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut per_scene: BTreeMap<String, (f64, f64)> = BTreeMap::new();
    let mut start = 0;
    while start < n {
        let end = (start + batch_size).min(n);
        let m = end - start;
        if m < 2 {
            break;
        }
        r.batches += 1;
        let mut sim = vec![0.0f32; m * m];
        crate::gemm::gemm(
            m,
            d,
            m,
            &text[start * d..end * d],
            false,
            &image[start * d..end * d],
            true,
            &mut sim,
            0.0,
        );
        for i in 0..m {
            let ci = classes[start + i];
            let positive = |j: usize| classes[start + j] == ci;
            let p = (0..m).filter(|j| positive(*j)).count();
            let row = &sim[i * m..(i + 1) * m];
            let col: Vec<f32> = (0..m).map(|j| sim[j * m + i]).collect();
            let h5 = f64::from(u8::from(hit(row, &positive, 5)));
            t1 += f64::from(u8::from(hit(row, &positive, 1)));
            t5 += h5;
            v1 += f64::from(u8::from(hit(&col, &positive, 1)));
            v5 += f64::from(u8::from(hit(&col, &positive, 5)));
            c1 += chance(m, p, 1);
            c5 += chance(m, p, 5);
            let e = per_scene.entry(scenes[start + i].clone()).or_default();
            e.0 += h5;
            e.1 += 1.0;
            r.rows += 1;
        }
        start = end;
    }
    let rows = r.rows.max(1) as f64;
    r.text_to_transition_top1 = t1 / rows;
    r.text_to_transition_top5 = t5 / rows;
    r.transition_to_text_top1 = v1 / rows;
    r.transition_to_text_top5 = v5 / rows;
    r.chance_top1 = c1 / rows;
    r.chance_top5 = c5 / rows;
    r.per_scene_text_to_transition_top5 = per_scene
        .into_iter()
        .map(|(k, (h, n))| (k, h / n))
        .collect();
    r
}
