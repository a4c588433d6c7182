//! Matrix products on row-major `f32` slices, through `matrixmultiply` (packed SIMD kernels),
//! plus row-parallel variants for the large products of the text tower.
#![allow(
    unsafe_code,
    reason = "matrixmultiply's sgemm takes raw pointers; lengths are checked before each call"
)]

use rayon::prelude::*;

/// `C = op(A) · op(B) + beta · C` with `op(A)` of `m x k` and `op(B)` of `k x n`, all row-major.
/// `ta`: A is stored `k x m` (use its transpose). `tb`: B is stored `n x k`.
///
/// # Panics
/// When a slice is shorter than its shape.
#[allow(
    clippy::too_many_arguments,
    clippy::many_single_char_names,
    reason = "the BLAS signature"
)]
pub fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    c: &mut [f32],
    beta: f32,
) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "gemm shapes"
    );
    if m == 0 || n == 0 {
        return;
    }
    let (rsa, csa) = if ta { (1, m as isize) } else { (k as isize, 1) };
    let (rsb, csb) = if tb { (1, k as isize) } else { (n as isize, 1) };
    // SAFETY: every index the kernel touches, (i, p) of A, (p, j) of B and (i, j) of C for
    // i < m, p < k, j < n, is inside its slice: the lengths were checked above for exactly
    // these strides, and C is borrowed mutably, so it aliases neither A nor B.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Rows per parallel block of the row-split products.
const ROW_BLOCK: usize = 1024;

/// `Y[rows x n] = X[rows x k] · W[k x n] + bias` into a new vector, split over rows across
/// threads. `Y` starts as the bias rows (one write pass instead of zeroing, then copying).
#[must_use]
#[allow(
    clippy::many_single_char_names,
    reason = "the names follow the math (n, d, k, w, x, dx)"
)]
pub fn linear(x: &[f32], w: &[f32], bias: &[f32], rows: usize, k: usize, n: usize) -> Vec<f32> {
    let mut y = Vec::with_capacity(rows * n);
    for _ in 0..rows {
        y.extend_from_slice(&bias[..n]);
    }
    y.par_chunks_mut(ROW_BLOCK * n)
        .zip(x[..rows * k].par_chunks(ROW_BLOCK * k))
        .for_each(|(y, x)| {
            let r = y.len() / n;
            gemm(r, k, n, x, false, w, false, y, 1.0);
        });
    y
}

/// Backward of [`linear`]: adds `X^T dY` to `dw` and the column sums of `dY` to `db`,
/// and writes `dX = dY W^T` when asked. The weight gradient is summed over fixed row blocks
/// in a fixed order, so the result does not depend on thread timing.
#[allow(
    clippy::too_many_arguments,
    clippy::many_single_char_names,
    reason = "shapes and the three outputs; the names follow the math (n, d, k, w, x, dx)"
)]
pub fn linear_backward(
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    rows: usize,
    k: usize,
    n: usize,
    dw: &mut [f32],
    db: &mut [f32],
    dx: Option<&mut [f32]>,
) {
    let blocks = rows.div_ceil(ROW_BLOCK * 4).max(1);
    let per = rows.div_ceil(blocks);
    let partial: Vec<(Vec<f32>, Vec<f32>)> = (0..blocks)
        .into_par_iter()
        .map(|b| {
            let (r0, r1) = (b * per, ((b + 1) * per).min(rows));
            let mut gw = vec![0.0; k * n];
            let mut gb = vec![0.0; n];
            if r1 > r0 {
                gemm(
                    k,
                    r1 - r0,
                    n,
                    &x[r0 * k..r1 * k],
                    true,
                    &dy[r0 * n..r1 * n],
                    false,
                    &mut gw,
                    0.0,
                );
                for row in dy[r0 * n..r1 * n].chunks(n) {
                    for (g, v) in gb.iter_mut().zip(row) {
                        *g += v;
                    }
                }
            }
            (gw, gb)
        })
        .collect();
    for (gw, gb) in partial {
        for (a, b) in dw.iter_mut().zip(gw) {
            *a += b;
        }
        for (a, b) in db.iter_mut().zip(gb) {
            *a += b;
        }
    }
    if let Some(dx) = dx {
        dx[..rows * k]
            .par_chunks_mut(ROW_BLOCK * k)
            .zip(dy[..rows * n].par_chunks(ROW_BLOCK * n))
            .for_each(|(dx, dy)| {
                let r = dx.len() / k;
                gemm(r, n, k, dy, false, w, true, dx, 0.0);
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    fn naive(m: usize, k: usize, n: usize, a: &[f32], ta: bool, b: &[f32], tb: bool) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for p in 0..k {
                    let av = if ta { a[p * m + i] } else { a[i * k + p] };
                    let bv = if tb { b[j * k + p] } else { b[p * n + j] };
                    c[i * n + j] += av * bv;
                }
            }
        }
        c
    }

    #[test]
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    fn all_transpose_cases_match_the_definition() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        for ta in [false, true] {
            for tb in [false, true] {
                let mut c = vec![0.0; m * n];
                gemm(m, k, n, &a, ta, &b, tb, &mut c, 0.0);
                let want = naive(m, k, n, &a, ta, &b, tb);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - y).abs() < 1e-5);
                }
            }
        }
    }
}
