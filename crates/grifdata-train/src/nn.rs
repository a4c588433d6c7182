//! The layers of grif-small with explicit forward and backward passes on `f32` slices.
//! Every backward here is checked against finite differences in `tests/it/gradients.rs`.

use rayon::prelude::*;

use crate::gemm::gemm;

/// Output side of a 3x3 convolution with stride 2 and padding 1.
#[must_use]
pub fn conv_out(size: usize) -> usize {
    size.div_ceil(2)
}

/// Output columns `ox` whose input column `2 ox + kx - 1` lies inside a row of `w`:
/// `first..end`, for kernel column `kx`.
fn valid_columns(kx: usize, w: usize, wo: usize) -> (usize, usize) {
    let first = usize::from(kx == 0);
    // 2 ox + kx - 1 <= w - 1  <=>  ox <= (w - kx) / 2
    let end = if w >= kx {
        ((w - kx) / 2 + 1).min(wo)
    } else {
        0
    };
    (first, end.max(first))
}

/// Kernel offset `k` of a stride-2, pad-1 tap: the input phase (even / odd index) it reads
/// and the shift of the output index within that phase (`2o + k - 1 = 2(o + shift) + phase`).
const TAPS: [(usize, isize); 3] = [(1, -1), (0, 0), (1, 0)];

/// `col[(c*9 + ky*3 + kx), (oy*wo + ox)] = x[c, 2oy+ky-1, 2ox+kx-1]` (zero outside).
pub fn im2col(x: &[f32], c: usize, h: usize, w: usize, col: &mut [f32]) {
    im2col_ld(x, c, h, w, col, conv_out(h) * conv_out(w));
}

/// [`im2col`] with rows `ld` values apart, so that several samples' matrices can sit side
/// by side in one `c*9 x (samples * hw)` matrix (row `r` of this sample at `col[r * ld..]`).
///
/// Even sizes (every layer of grif-small) go through the four stride-2 phases of the input,
/// so that each output row is one contiguous copy; odd sizes take the general path.
pub fn im2col_ld(x: &[f32], c: usize, h: usize, w: usize, col: &mut [f32], ld: usize) {
    if h.is_multiple_of(2) && w.is_multiple_of(2) && h > 0 && w > 0 {
        im2col_even(x, c, h, w, col, ld);
    } else {
        im2col_any(x, c, h, w, col, ld);
    }
}

/// Splits `x[c, h, w]` (even sides) into `phases[c, py, px, h/2, w/2]`.
fn split_phases(x: &[f32], c: usize, h: usize, w: usize, phases: &mut [f32]) {
    let (ho, wo) = (h / 2, w / 2);
    for ci in 0..c {
        for iy in 0..h {
            let row = &x[(ci * h + iy) * w..(ci * h + iy + 1) * w];
            let base = ((ci * 2 + iy % 2) * 2) * ho * wo + (iy / 2) * wo;
            let (even, odd) = phases[base..].split_at_mut(ho * wo);
            for ((e, o), pair) in even[..wo]
                .iter_mut()
                .zip(&mut odd[..wo])
                .zip(row.chunks_exact(2))
            {
                *e = pair[0];
                *o = pair[1];
            }
        }
    }
}

fn im2col_even(x: &[f32], c: usize, h: usize, w: usize, col: &mut [f32], ld: usize) {
    let (ho, wo) = (h / 2, w / 2);
    let hw = ho * wo;
    let mut phases = vec![0.0; c * 4 * hw];
    split_phases(x, c, h, w, &mut phases);
    for ci in 0..c {
        for (ky, &(py, dy)) in TAPS.iter().enumerate() {
            for (kx, &(px, dx)) in TAPS.iter().enumerate() {
                let plane = &phases[((ci * 2 + py) * 2 + px) * hw..][..hw];
                let row = &mut col[(ci * 9 + ky * 3 + kx) * ld..][..hw];
                for (oy, out) in row.chunks_exact_mut(wo).enumerate() {
                    let Some(iy) = oy.checked_add_signed(dy) else {
                        out.fill(0.0);
                        continue;
                    };
                    let src = &plane[iy * wo..(iy + 1) * wo];
                    if dx == 0 {
                        out.copy_from_slice(src);
                    } else {
                        out[0] = 0.0;
                        out[1..].copy_from_slice(&src[..wo - 1]);
                    }
                }
            }
        }
    }
}

fn im2col_any(x: &[f32], c: usize, h: usize, w: usize, col: &mut [f32], ld: usize) {
    let (ho, wo) = (conv_out(h), conv_out(w));
    let hw = ho * wo;
    for ci in 0..c {
        let plane = &x[ci * h * w..(ci + 1) * h * w];
        for ky in 0..3 {
            for kx in 0..3 {
                let (first, end) = valid_columns(kx, w, wo);
                let row = &mut col[(ci * 9 + ky * 3 + kx) * ld..][..hw];
                for (oy, out) in row.chunks_exact_mut(wo).enumerate() {
                    let iy = 2 * oy + ky;
                    if iy == 0 || iy > h {
                        out.fill(0.0);
                        continue;
                    }
                    let src = &plane[(iy - 1) * w..iy * w];
                    out[..first].fill(0.0);
                    out[end..].fill(0.0);
                    if end > first {
                        let src = &src[2 * first + kx - 1..];
                        for (o, v) in out[first..end].iter_mut().zip(src.iter().step_by(2)) {
                            *o = *v;
                        }
                    }
                }
            }
        }
    }
}

/// Adjoint of [`im2col`]: accumulates `col` back into `dx` (which is overwritten).
pub fn col2im(col: &[f32], c: usize, h: usize, w: usize, dx: &mut [f32]) {
    col2im_ld(col, c, h, w, conv_out(h) * conv_out(w), dx);
}

/// Adjoint of [`im2col_ld`] (rows of `col` `ld` values apart).
pub fn col2im_ld(col: &[f32], c: usize, h: usize, w: usize, ld: usize, dx: &mut [f32]) {
    if h.is_multiple_of(2) && w.is_multiple_of(2) && h > 0 && w > 0 {
        col2im_even(col, c, h, w, ld, dx);
    } else {
        col2im_any(col, c, h, w, ld, dx);
    }
}

fn col2im_even(col: &[f32], c: usize, h: usize, w: usize, ld: usize, dx: &mut [f32]) {
    let (ho, wo) = (h / 2, w / 2);
    let hw = ho * wo;
    let mut phases = vec![0.0; c * 4 * hw];
    for ci in 0..c {
        for (ky, &(py, dy)) in TAPS.iter().enumerate() {
            for (kx, &(px, dx)) in TAPS.iter().enumerate() {
                let plane = &mut phases[((ci * 2 + py) * 2 + px) * hw..][..hw];
                let row = &col[(ci * 9 + ky * 3 + kx) * ld..][..hw];
                for (oy, src) in row.chunks_exact(wo).enumerate() {
                    let Some(iy) = oy.checked_add_signed(dy) else {
                        continue;
                    };
                    let dst = &mut plane[iy * wo..(iy + 1) * wo];
                    let (dst, src) = if dx == 0 {
                        (dst, src)
                    } else {
                        (&mut dst[..wo - 1], &src[1..])
                    };
                    for (d, v) in dst.iter_mut().zip(src) {
                        *d += *v;
                    }
                }
            }
        }
    }
    for ci in 0..c {
        for iy in 0..h {
            let row = &mut dx[(ci * h + iy) * w..(ci * h + iy + 1) * w];
            let base = ((ci * 2 + iy % 2) * 2) * hw + (iy / 2) * wo;
            let (even, odd) = (&phases[base..base + wo], &phases[base + hw..base + hw + wo]);
            for ((pair, e), o) in row.chunks_exact_mut(2).zip(even).zip(odd) {
                pair[0] = *e;
                pair[1] = *o;
            }
        }
    }
}

fn col2im_any(col: &[f32], c: usize, h: usize, w: usize, ld: usize, dx: &mut [f32]) {
    let (ho, wo) = (conv_out(h), conv_out(w));
    let hw = ho * wo;
    dx[..c * h * w].fill(0.0);
    for ci in 0..c {
        let plane = &mut dx[ci * h * w..(ci + 1) * h * w];
        for ky in 0..3 {
            for kx in 0..3 {
                let (first, end) = valid_columns(kx, w, wo);
                if end <= first {
                    continue;
                }
                let row = &col[(ci * 9 + ky * 3 + kx) * ld..][..hw];
                for (oy, src) in row.chunks_exact(wo).enumerate() {
                    let iy = 2 * oy + ky;
                    if iy == 0 || iy > h {
                        continue;
                    }
                    let dst = &mut plane[(iy - 1) * w..iy * w];
                    let dst = &mut dst[2 * first + kx - 1..];
                    for (d, v) in dst.iter_mut().step_by(2).zip(&src[first..end]) {
                        *d += *v;
                    }
                }
            }
        }
    }
}

/// 3x3 stride-2 convolution of one sample: `y[cout, hw] = W[cout, cin*9] · col + b`.
#[allow(clippy::too_many_arguments, reason = "shapes")]
pub fn conv_forward(
    col: &[f32],
    weight: &[f32],
    bias: &[f32],
    cin: usize,
    cout: usize,
    hw: usize,
    y: &mut [f32],
) {
    for (co, row) in y[..cout * hw].chunks_mut(hw).enumerate() {
        row.fill(bias[co]);
    }
    gemm(cout, cin * 9, hw, weight, false, col, false, y, 1.0);
}

/// Normalization statistics of one sample's group norm.
#[derive(Debug, Clone, Default)]
pub struct GroupNormCache {
    /// Normalized input `(x - mean) * rstd`, `c x hw`.
    pub xhat: Vec<f32>,
    /// `1 / sqrt(var + eps)` per group.
    pub rstd: Vec<f32>,
}

/// Epsilon of the normalizations (PyTorch's default).
pub const NORM_EPS: f32 = 1e-5;

/// Group norm of one sample `x[c, hw]` into `y`, returning what the backward pass needs.
pub fn group_norm_forward(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    c: usize,
    hw: usize,
    groups: usize,
    y: &mut [f32],
) -> GroupNormCache {
    let cpg = c / groups;
    let n = (cpg * hw) as f32;
    let mut cache = GroupNormCache {
        xhat: vec![0.0; c * hw],
        rstd: vec![0.0; groups],
    };
    for g in 0..groups {
        let span = g * cpg * hw..(g + 1) * cpg * hw;
        let xs = &x[span.clone()];
        let mean = xs.iter().map(|v| f64::from(*v)).sum::<f64>() as f32 / n;
        let var = xs.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let rstd = 1.0 / (var + NORM_EPS).sqrt();
        cache.rstd[g] = rstd;
        for ci in g * cpg..(g + 1) * cpg {
            for i in ci * hw..(ci + 1) * hw {
                let xh = (x[i] - mean) * rstd;
                cache.xhat[i] = xh;
                y[i] = xh * gamma[ci] + beta[ci];
            }
        }
    }
    cache
}

/// Backward of [`group_norm_forward`]: `dx` from `dy`, adding to `dgamma` and `dbeta`.
#[allow(
    clippy::too_many_arguments,
    clippy::needless_range_loop,
    reason = "shapes and outputs; one index walks several arrays"
)]
pub fn group_norm_backward(
    dy: &[f32],
    cache: &GroupNormCache,
    gamma: &[f32],
    c: usize,
    hw: usize,
    groups: usize,
    dx: &mut [f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    let cpg = c / groups;
    let n = (cpg * hw) as f32;
    for g in 0..groups {
        let (mut sum, mut dot) = (0.0f32, 0.0f32);
        for ci in g * cpg..(g + 1) * cpg {
            let (mut sg, mut sb) = (0.0f32, 0.0f32);
            for i in ci * hw..(ci + 1) * hw {
                let d = dy[i] * gamma[ci];
                sum += d;
                dot += d * cache.xhat[i];
                sg += dy[i] * cache.xhat[i];
                sb += dy[i];
            }
            dgamma[ci] += sg;
            dbeta[ci] += sb;
        }
        let rstd = cache.rstd[g];
        for ci in g * cpg..(g + 1) * cpg {
            for i in ci * hw..(ci + 1) * hw {
                let d = dy[i] * gamma[ci];
                dx[i] = rstd * (d - sum / n - cache.xhat[i] * dot / n);
            }
        }
    }
}

/// Layer norm over rows of `d` values; returns `(xhat, rstd)` for the backward pass.
pub fn layer_norm_forward(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    d: usize,
    y: &mut [f32],
) -> (Vec<f32>, Vec<f32>) {
    let rows = x.len() / d;
    let mut xhat = vec![0.0; x.len()];
    let mut rstds = vec![0.0; rows];
    for r in 0..rows {
        let xs = &x[r * d..(r + 1) * d];
        let mean = xs.iter().sum::<f32>() / d as f32;
        let var = xs.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
        let rstd = 1.0 / (var + NORM_EPS).sqrt();
        rstds[r] = rstd;
        for i in 0..d {
            let xh = (xs[i] - mean) * rstd;
            xhat[r * d + i] = xh;
            y[r * d + i] = xh * gamma[i] + beta[i];
        }
    }
    (xhat, rstds)
}

/// Backward of [`layer_norm_forward`]; `dx` is added to (residual streams accumulate).
#[allow(
    clippy::needless_range_loop,
    clippy::too_many_arguments,
    reason = "one index walks several arrays; shapes and outputs"
)]
pub fn layer_norm_backward(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    gamma: &[f32],
    d: usize,
    dx: &mut [f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    for (r, rs) in rstd.iter().enumerate() {
        let (mut sum, mut dot) = (0.0f32, 0.0f32);
        for i in 0..d {
            let j = r * d + i;
            let g = dy[j] * gamma[i];
            sum += g;
            dot += g * xhat[j];
            dgamma[i] += dy[j] * xhat[j];
            dbeta[i] += dy[j];
        }
        for i in 0..d {
            let j = r * d + i;
            let g = dy[j] * gamma[i];
            dx[j] += rs * (g - sum / d as f32 - xhat[j] * dot / d as f32);
        }
    }
}

const GELU_C: f32 = 0.797_884_6; // sqrt(2 / pi)

/// `e^x` without a libm call, so that loops over it vectorize: Cody-Waite reduction by
/// ln 2 and a degree-6 Taylor polynomial on |r| <= ln2 / 2 (relative error about 2e-7).
#[inline]
fn fast_exp(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.3, 88.3);
    let k = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // 2^k through the exponent bits; k is in [-126, 127] after the clamp.
    f32::from_bits(((k as i32 + 127) as u32) << 23) * p
}

/// `tanh` through one exponential (libm's `tanhf` costs about 3x more; the profile showed
/// it).
#[inline]
fn fast_tanh(x: f32) -> f32 {
    1.0 - 2.0 / (fast_exp(2.0 * x) + 1.0)
}

/// GELU, tanh approximation.
#[must_use]
pub fn gelu(u: f32) -> f32 {
    0.5 * u * (1.0 + fast_tanh(GELU_C * (u + 0.044_715 * u * u * u)))
}

/// Derivative of [`gelu`].
#[must_use]
pub fn gelu_grad(u: f32) -> f32 {
    let t = fast_tanh(GELU_C * (u + 0.044_715 * u * u * u));
    0.5 * (1.0 + t) + 0.5 * u * (1.0 - t * t) * GELU_C * (1.0 + 3.0 * 0.044_715 * u * u)
}

/// `a · b` over eight running sums: a single running sum is one dependent add after another
/// (floating-point addition is not reassociated), which kept the attention's dot products
/// from vectorizing; eight lanes are one AVX register.
#[inline]
#[must_use]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; 8];
    let (ac, bc) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ac.zip(bc) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// The feed-forward nonlinearity of a transformer stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// GELU, tanh approximation (grif-small; Hugging Face `gelu_new`, `gelu_pytorch_tanh`).
    #[default]
    GeluTanh,
    /// `u * sigmoid(1.702 u)` (OpenAI CLIP's `quick_gelu`).
    QuickGelu,
    /// Exact GELU, `u * Phi(u)` (Hugging Face `gelu`).
    Gelu,
}

impl Activation {
    /// The activation from a Hugging Face `hidden_act` name.
    #[must_use]
    pub fn from_hf(name: &str) -> Option<Self> {
        match name {
            "quick_gelu" => Some(Activation::QuickGelu),
            "gelu" => Some(Activation::Gelu),
            "gelu_new" | "gelu_pytorch_tanh" | "gelu_fast" => Some(Activation::GeluTanh),
            _ => None,
        }
    }

    /// The activation of every value of `u`, in parallel blocks; the match is outside the
    /// loops so that each one vectorizes (inside, it made GELU 7 ns a value).
    #[must_use]
    pub fn apply_all(self, u: &[f32]) -> Vec<f32> {
        fn run(u: &[f32], f: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
            let mut out = vec![0.0; u.len()];
            out.par_chunks_mut(1 << 16)
                .zip(u.par_chunks(1 << 16))
                .for_each(|(o, u)| {
                    for (o, u) in o.iter_mut().zip(u) {
                        *o = f(*u);
                    }
                });
            out
        }
        match self {
            Activation::GeluTanh => run(u, gelu),
            Activation::QuickGelu => run(u, |v| Activation::QuickGelu.apply(v)),
            Activation::Gelu => run(u, |v| Activation::Gelu.apply(v)),
        }
    }

    /// Multiplies every `g` by the derivative at its `u`, in parallel blocks.
    pub fn scale_by_grad(self, g: &mut [f32], u: &[f32]) {
        fn run(g: &mut [f32], u: &[f32], f: impl Fn(f32) -> f32 + Sync) {
            g.par_chunks_mut(1 << 16)
                .zip(u.par_chunks(1 << 16))
                .for_each(|(g, u)| {
                    for (g, u) in g.iter_mut().zip(u) {
                        *g *= f(*u);
                    }
                });
        }
        match self {
            Activation::GeluTanh => run(g, u, gelu_grad),
            Activation::QuickGelu => run(g, u, |v| Activation::QuickGelu.grad(v)),
            Activation::Gelu => run(g, u, |v| Activation::Gelu.grad(v)),
        }
    }

    /// The value at `u`.
    #[inline]
    #[must_use]
    pub fn apply(self, u: f32) -> f32 {
        match self {
            Activation::GeluTanh => gelu(u),
            Activation::QuickGelu => u / (1.0 + fast_exp(-1.702 * u)),
            Activation::Gelu => 0.5 * u * (1.0 + erf(u * std::f32::consts::FRAC_1_SQRT_2)),
        }
    }

    /// The derivative at `u`.
    #[inline]
    #[must_use]
    pub fn grad(self, u: f32) -> f32 {
        match self {
            Activation::GeluTanh => gelu_grad(u),
            Activation::QuickGelu => {
                let s = 1.0 / (1.0 + fast_exp(-1.702 * u));
                s + 1.702 * u * s * (1.0 - s)
            }
            Activation::Gelu => {
                let cdf = 0.5 * (1.0 + erf(u * std::f32::consts::FRAC_1_SQRT_2));
                let pdf = 0.398_942_3 * fast_exp(-0.5 * u * u);
                cdf + u * pdf
            }
        }
    }
}

/// The error function, Abramowitz and Stegun 7.1.26 (absolute error below 1.5e-7).
#[must_use]
pub fn erf(x: f32) -> f32 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0
        - t * (0.254_829_6
            + t * (-0.284_496_74 + t * (1.421_413_8 + t * (-1.453_152 + t * 1.061_405_4))))
            * fast_exp(-x * x);
    y.copysign(x)
}

/// Multi-head self-attention of one sample. `qkv` is `l x 3d` (queries, keys, values), keys at
/// and after `valid` are masked out, and with `causal` also the keys after each query (CLIP's
/// text tower); writes `out` (`l x d`) and the attention weights `probs` (`heads x l x l`).
/// [`attention_backward`] needs no mask: masked weights are zero.
#[allow(
    clippy::too_many_arguments,
    clippy::many_single_char_names,
    reason = "shapes; the names follow the math (n, d, k, w, x, dx)"
)]
pub fn attention_forward(
    qkv: &[f32],
    l: usize,
    d: usize,
    heads: usize,
    valid: usize,
    causal: bool,
    out: &mut [f32],
    probs: &mut [f32],
) {
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    for h in 0..heads {
        for i in 0..l {
            let q = &qkv[i * 3 * d + h * dh..i * 3 * d + (h + 1) * dh];
            let p = &mut probs[(h * l + i) * l..(h * l + i + 1) * l];
            let mut max = f32::NEG_INFINITY;
            let valid = if causal { valid.min(i + 1) } else { valid };
            for j in 0..l {
                if j < valid {
                    let k = &qkv[j * 3 * d + d + h * dh..j * 3 * d + d + (h + 1) * dh];
                    let s = dot(q, k) * scale;
                    p[j] = s;
                    max = max.max(s);
                } else {
                    p[j] = f32::NEG_INFINITY;
                }
            }
            let mut total = 0.0;
            for v in p.iter_mut() {
                *v = if v.is_finite() {
                    fast_exp(*v - max)
                } else {
                    0.0
                };
                total += *v;
            }
            for v in p.iter_mut() {
                *v /= total;
            }
            let o = &mut out[i * d + h * dh..i * d + (h + 1) * dh];
            o.fill(0.0);
            for (j, pj) in p.iter().enumerate().take(valid) {
                let v = &qkv[j * 3 * d + 2 * d + h * dh..j * 3 * d + 2 * d + (h + 1) * dh];
                for (a, b) in o.iter_mut().zip(v) {
                    *a += pj * b;
                }
            }
        }
    }
}

/// Backward of [`attention_forward`]: `dqkv` (`l x 3d`, overwritten) from `dout`.
#[allow(clippy::too_many_arguments, reason = "shapes")]
pub fn attention_backward(
    qkv: &[f32],
    probs: &[f32],
    dout: &[f32],
    l: usize,
    d: usize,
    heads: usize,
    valid: usize,
    dqkv: &mut [f32],
) {
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    dqkv[..l * 3 * d].fill(0.0);
    let mut dp = vec![0.0f32; l];
    let mut dq = vec![0.0f32; dh];
    for h in 0..heads {
        for i in 0..l {
            let p = &probs[(h * l + i) * l..(h * l + i + 1) * l];
            let d_out_h = &dout[i * d + h * dh..i * d + (h + 1) * dh];
            // dP_j = dO · V_j ; dV_j += P_j dO
            let mut pdp = 0.0;
            for j in 0..valid {
                let v0 = j * 3 * d + 2 * d + h * dh;
                let v = &qkv[v0..v0 + dh];
                dp[j] = dot(d_out_h, v);
                pdp += dp[j] * p[j];
                for (t, g) in dqkv[v0..v0 + dh].iter_mut().zip(d_out_h) {
                    *t += p[j] * g;
                }
            }
            // dS_j = P_j (dP_j - sum_k P_k dP_k); dQ += dS_j K_j scale; dK_j += dS_j Q scale.
            // dQ gathers in its own buffer: two updates of dqkv in one loop could alias, so
            // the compiler kept them scalar.
            let q0 = i * 3 * d + h * dh;
            let q = &qkv[q0..q0 + dh];
            dq.fill(0.0);
            for j in 0..valid {
                let ds = p[j] * (dp[j] - pdp) * scale;
                if ds == 0.0 {
                    continue;
                }
                let k0 = j * 3 * d + d + h * dh;
                for (a, k) in dq.iter_mut().zip(&qkv[k0..k0 + dh]) {
                    *a += ds * k;
                }
                for (a, q) in dqkv[k0..k0 + dh].iter_mut().zip(q) {
                    *a += ds * q;
                }
            }
            for (a, g) in dqkv[q0..q0 + dh].iter_mut().zip(&dq) {
                *a += g;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_and_tanh_match_libm() {
        for i in -2000..=2000 {
            let x = i as f32 * 0.043;
            let (a, b) = (fast_exp(x), x.exp());
            assert!((a - b).abs() <= 5e-7 * b, "exp({x}): {a} vs {b}");
            let (a, b) = (fast_tanh(x), x.tanh());
            assert!((a - b).abs() <= 1e-6, "tanh({x}): {a} vs {b}");
        }
        assert!((fast_tanh(50.0) - 1.0).abs() < f32::EPSILON);
        // erf against values from a table (Abramowitz and Stegun, Table 7.1).
        for (x, v) in [
            (0.0, 0.0),
            (0.5, 0.520_499_9),
            (1.0, 0.842_700_8),
            (2.0, 0.995_322_3),
        ] {
            assert!((erf(x) - v).abs() < 3e-7, "erf({x}) = {}", erf(x));
            assert!((erf(-x) + v).abs() < 3e-7);
        }
    }

    #[test]
    fn dot_matches_the_plain_sum() {
        for n in [0, 1, 7, 8, 9, 31, 32, 33, 100] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.7).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.3).cos()).collect();
            let want: f64 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| f64::from(*x) * f64::from(*y))
                .sum();
            assert!((f64::from(dot(&a, &b)) - want).abs() < 1e-5, "n = {n}");
        }
    }

    #[test]
    fn activation_gradients_match_finite_differences() {
        for act in [
            Activation::GeluTanh,
            Activation::QuickGelu,
            Activation::Gelu,
        ] {
            for i in -40..=40 {
                let u = f64::from(i) * 0.1 + 0.013;
                let h = 1e-3;
                let fd = (f64::from(act.apply((u + h) as f32))
                    - f64::from(act.apply((u - h) as f32)))
                    / (2.0 * h);
                let g = f64::from(act.grad(u as f32));
                assert!((fd - g).abs() < 2e-3, "{act:?} at {u}: {g} vs {fd}");
            }
        }
        // quick_gelu(1) = 1 / (1 + e^-1.702)
        let q = Activation::QuickGelu.apply(1.0);
        assert!((q - 0.845_795_8).abs() < 1e-6, "{q}");
        assert!((fast_tanh(-50.0) + 1.0).abs() < f32::EPSILON);
    }

    /// The definition, one value at a time.
    fn naive_im2col(x: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
        let (ho, wo) = (conv_out(h), conv_out(w));
        let mut col = vec![0.0; c * 9 * ho * wo];
        for ci in 0..c {
            for ky in 0..3 {
                for kx in 0..3 {
                    for oy in 0..ho {
                        for ox in 0..wo {
                            let (iy, ix) = ((2 * oy + ky) as isize - 1, (2 * ox + kx) as isize - 1);
                            if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                col[(ci * 9 + ky * 3 + kx) * ho * wo + oy * wo + ox] =
                                    x[ci * h * w + iy as usize * w + ix as usize];
                            }
                        }
                    }
                }
            }
        }
        col
    }

    #[test]
    fn im2col_matches_the_definition_and_col2im_is_its_adjoint() {
        for (c, h, w) in [
            (2, 8, 8),
            (3, 7, 5),
            (1, 1, 1),
            (2, 2, 3),
            (1, 64, 64),
            (3, 6, 4),
            (2, 2, 2),
        ] {
            let x: Vec<f32> = (0..c * h * w).map(|i| (i as f32 * 0.37).sin()).collect();
            let (ho, wo) = (conv_out(h), conv_out(w));
            let mut col = vec![f32::NAN; c * 9 * ho * wo];
            im2col(&x, c, h, w, &mut col);
            assert_eq!(col, naive_im2col(&x, c, h, w), "{c}x{h}x{w}");
            // The same matrix as the second of two samples side by side.
            let hw = ho * wo;
            let mut wide = vec![0.0; c * 9 * 2 * hw];
            im2col_ld(&x, c, h, w, &mut wide[hw..], 2 * hw);
            for r in 0..c * 9 {
                assert_eq!(wide[r * 2 * hw + hw..][..hw], col[r * hw..][..hw]);
                assert!(wide[r * 2 * hw..][..hw].iter().all(|v| *v == 0.0));
            }
            let mut back = vec![f32::NAN; x.len()];
            col2im_ld(&wide[hw..], c, h, w, 2 * hw, &mut back);
            let mut direct = vec![f32::NAN; x.len()];
            col2im(&col, c, h, w, &mut direct);
            assert_eq!(back, direct);
            // <im2col(x), g> == <x, col2im(g)>
            let g: Vec<f32> = (0..col.len()).map(|i| (i as f32 * 0.11).cos()).collect();
            let mut dx = vec![f32::NAN; x.len()];
            col2im(&g, c, h, w, &mut dx);
            let lhs: f64 = col.iter().zip(&g).map(|(a, b)| f64::from(a * b)).sum();
            let rhs: f64 = x.iter().zip(&dx).map(|(a, b)| f64::from(a * b)).sum();
            assert!(
                (lhs - rhs).abs() < 1e-3 * lhs.abs().max(1.0),
                "{lhs} vs {rhs}"
            );
        }
    }
}
