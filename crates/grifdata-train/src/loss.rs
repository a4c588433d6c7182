//! Symmetric multi-positive `InfoNCE` between text and transition embeddings.
//!
//! Both embeddings are L2-normalized; `logits[i][j] = s * <t_i, v_j>` with `s = exp(theta)`,
//! the learnable logit scale (1 / temperature). Pairs sharing an instruction are positives:
//! row `i`'s target is uniform over the `j` with `class[j] == class[i]` (soft-label cross
//! entropy, as the official code masks by instruction id). The loss is the mean of the
//! text-to-transition and transition-to-text cross entropies, each averaged over the batch.

/// L2-normalizes rows of `e` (`n x d`) in place, returning the norms.
pub fn normalize_rows(e: &mut [f32], d: usize) -> Vec<f32> {
    e.chunks_mut(d)
        .map(|row| {
            let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
            for v in row.iter_mut() {
                *v /= norm;
            }
            norm
        })
        .collect()
}

/// Backward of [`normalize_rows`]: turns `du` (gradient w.r.t. the unit rows `u`) into the
/// gradient w.r.t. the raw rows, in place.
pub fn normalize_backward(du: &mut [f32], u: &[f32], norms: &[f32], d: usize) {
    for ((g, u), n) in du.chunks_mut(d).zip(u.chunks(d)).zip(norms) {
        let dot: f32 = g.iter().zip(u).map(|(a, b)| a * b).sum();
        for (gi, ui) in g.iter_mut().zip(u) {
            *gi = (*gi - ui * dot) / n;
        }
    }
}

/// Loss value and gradients.
#[derive(Debug, Clone)]
pub struct LossOutput {
    /// The loss.
    pub loss: f32,
    /// d loss / d text embedding (raw, before normalization).
    pub d_text: Vec<f32>,
    /// d loss / d transition embedding (raw).
    pub d_image: Vec<f32>,
    /// d loss / d theta (log logit scale).
    pub d_theta: f32,
}

fn row_softmax_ce(logits: &[f32], n: usize, classes: &[u32], transpose: bool) -> (f32, Vec<f32>) {
    // Row i of the (possibly transposed) logits; grad in the same orientation as `logits`.
    let mut grad = vec![0.0; n * n];
    let mut loss = 0.0f64;
    let at = |i: usize, j: usize| {
        if transpose {
            logits[j * n + i]
        } else {
            logits[i * n + j]
        }
    };
    for i in 0..n {
        let max = (0..n).map(|j| at(i, j)).fold(f32::NEG_INFINITY, f32::max);
        let total: f64 = (0..n).map(|j| f64::from((at(i, j) - max).exp())).sum();
        let log_total = total.ln() as f32 + max;
        let positives = classes.iter().filter(|c| **c == classes[i]).count() as f32;
        for j in 0..n {
            let p = (at(i, j) - log_total).exp();
            let y = if classes[j] == classes[i] {
                1.0 / positives
            } else {
                0.0
            };
            if y > 0.0 {
                loss -= f64::from(y * (at(i, j) - log_total));
            }
            let g = (p - y) / n as f32;
            if transpose {
                grad[j * n + i] += g;
            } else {
                grad[i * n + j] += g;
            }
        }
    }
    ((loss / n as f64) as f32, grad)
}

/// The loss on raw embeddings `text` and `image` (`n x d` each) with positive classes.
#[must_use]
pub fn info_nce(
    text: &[f32],
    image: &[f32],
    n: usize,
    d: usize,
    classes: &[u32],
    theta: f32,
) -> LossOutput {
    let mut t = text.to_vec();
    let mut v = image.to_vec();
    let tn = normalize_rows(&mut t, d);
    let vn = normalize_rows(&mut v, d);
    let scale = theta.exp();
    let mut sim = vec![0.0; n * n];
    crate::gemm::gemm(n, d, n, &t, false, &v, true, &mut sim, 0.0);
    let logits: Vec<f32> = sim.iter().map(|s| s * scale).collect();
    let (l1, g1) = row_softmax_ce(&logits, n, classes, false);
    let (l2, g2) = row_softmax_ce(&logits, n, classes, true);
    let dlogits: Vec<f32> = g1.iter().zip(&g2).map(|(a, b)| 0.5 * (a + b)).collect();
    let d_theta = dlogits.iter().zip(&sim).map(|(g, s)| g * s).sum::<f32>() * scale;
    let dsim: Vec<f32> = dlogits.iter().map(|g| g * scale).collect();
    let mut dt = vec![0.0; n * d];
    let mut dv = vec![0.0; n * d];
    crate::gemm::gemm(n, n, d, &dsim, false, &v, false, &mut dt, 0.0);
    crate::gemm::gemm(n, n, d, &dsim, true, &t, false, &mut dv, 0.0);
    normalize_backward(&mut dt, &t, &tn, d);
    normalize_backward(&mut dv, &v, &vn, d);
    LossOutput {
        loss: 0.5 * (l1 + l2),
        d_text: dt,
        d_image: dv,
        d_theta,
    }
}
