//! Linear layers and the LoRA merge: f64 dot products over the rows.

use super::{gelu_tanh, need_act, need_f32, need_rank, need_vec, rows_of, silu, CpuBackend, CpuTensor};
use crate::backend::{Act, DType};
use crate::error::{shape_err, Error, Result};

pub(super) fn linear(
    be: &CpuBackend,
    x: &CpuTensor,
    w: &CpuTensor,
    b: Option<&CpuTensor>,
    act: Act,
    out_dtype: DType,
) -> Result<CpuTensor> {
    const OP: &str = "linear";
    need_act(OP, x)?;
    need_rank(OP, "w", w, 2)?;
    let (m, k) = rows_of(OP, x)?;
    let (n, kw) = (w.shape[0], w.shape[1]);
    if k != kw {
        return shape_err(
            OP,
            format!("x {:?} and w {:?}: inner dims {k} != {kw}", x.shape, w.shape),
        );
    }
    if let Some(b) = b {
        need_f32(OP, b)?;
        need_vec(OP, "bias", b, n)?;
    }
    let mut out = vec![0f32; m * n];
    linear_rows(x.data(), w.data(), b.map(|b| b.data()), act, (m, k, n), &mut out);
    let mut shape = x.shape.clone();
    *shape.last_mut().unwrap() = n;
    be.make_as(OP, &shape, out, out_dtype)
}

pub(super) fn lora_merge(
    be: &CpuBackend,
    w: &CpuTensor,
    bm: &CpuTensor,
    am: &CpuTensor,
    scale: f32,
) -> Result<CpuTensor> {
    const OP: &str = "lora_merge";
    need_rank(OP, "w", w, 2)?;
    need_rank(OP, "B", bm, 2)?;
    need_rank(OP, "A", am, 2)?;
    let (n, k) = (w.shape[0], w.shape[1]);
    let r = bm.shape[1];
    if bm.shape[0] != n || am.shape[0] != r || am.shape[1] != k {
        return shape_err(
            OP,
            format!(
                "W {:?} + B {:?} x A {:?}: expected B [{n}, r] and A [r, {k}]",
                w.shape, bm.shape, am.shape
            ),
        );
    }
    let (wd, bd, ad) = (w.data(), bm.data(), am.data());
    let mut out = vec![0f32; n * k];
    if k > 0 {
        // Rows in parallel, each thread in register tiles (`merge_block`): the released
        // rank-1024 merges are ~50 GFLOP per DiT block, most of the CPU reference's time on a
        // released-size model. Every value still sums its rank terms in f64 from t = 0 up, so
        // the bits depend neither on the threads nor on the tiles (`lora_merge_rows`, the
        // per-row loop, is the oracle of a unit test).
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(n.max(1));
        let rows_per = n.div_ceil(threads.max(1)).max(1);
        std::thread::scope(|sc| {
            for (chunk, rows) in out.chunks_mut(rows_per * k).enumerate() {
                sc.spawn(move || merge_block(wd, bd, ad, scale, (r, k), chunk * rows_per, rows));
            }
        });
    }
    // Stored in w's dtype, like the GPU backend.
    tc3r_dtype::round_to(w.dtype, &mut out).map_err(|e| Error::DType {
        op: "lora_merge",
        dtype: w.dtype,
        detail: e.to_string(),
    })?;
    let mut t = be.make(&w.shape, out);
    t.dtype = w.dtype;
    Ok(t)
}

/// Output columns computed side by side in `linear_rows`.
const LINEAR_COLS: usize = 8;

/// `out` (m x n) = act(x W^T + bias), each value one f64 sum over k in order, started from the
/// value an empty f64 `sum()` gives (so equal, bit for bit, to `iter().map(..).sum()`, the
/// oracle of a unit test). LINEAR_COLS values at a time: their sums are independent chains,
/// where one dot product at a time waits on each add.
fn linear_rows(
    xd: &[f32],
    wd: &[f32],
    bias: Option<&[f32]>,
    act: Act,
    (m, k, n): (usize, usize, usize),
    out: &mut [f32],
) {
    let zero: f64 = std::iter::empty::<f64>().sum();
    for i in 0..m {
        let (xr, orow) = (&xd[i * k..(i + 1) * k], &mut out[i * n..(i + 1) * n]);
        for j0 in (0..n).step_by(LINEAR_COLS) {
            let cols = LINEAR_COLS.min(n - j0);
            let mut acc = [zero; LINEAR_COLS];
            if cols == LINEAR_COLS {
                let wr: [&[f32]; LINEAR_COLS] = std::array::from_fn(|c| &wd[(j0 + c) * k..(j0 + c + 1) * k]);
                for (p, &xv) in xr.iter().enumerate() {
                    let xv = xv as f64;
                    for (a, w) in acc.iter_mut().zip(&wr) {
                        *a += xv * w[p] as f64;
                    }
                }
            } else {
                for (c, a) in acc.iter_mut().enumerate().take(cols) {
                    let wr = &wd[(j0 + c) * k..(j0 + c + 1) * k];
                    *a = xr.iter().zip(wr).map(|(&x, &w)| x as f64 * w as f64).sum();
                }
            }
            for (c, &a) in acc.iter().enumerate().take(cols) {
                let mut v = a;
                if let Some(b) = bias {
                    v += b[j0 + c] as f64;
                }
                orow[j0 + c] = match act {
                    Act::None => v,
                    Act::Gelu => gelu_tanh(v),
                    Act::Silu => silu(v),
                } as f32;
            }
        }
    }
}

/// Rows of `B` (output rows) in one register tile of the merge.
const MERGE_MR: usize = 4;
/// Output columns in one register tile: with the rows, 64 f64 sums that stay in registers
/// (eight AVX-512 or sixteen AVX registers) across the whole rank, where a tile in memory made
/// every multiply-add a load and a store.
const MERGE_NR: usize = 16;
/// Columns of `A` widened to f64 and packed at a time: one panel of rank x MERGE_COLS, read
/// once per four rows.
const MERGE_COLS: usize = 256;

/// `out` = rows `i0..` of `W + scale * B A` (`B` is n x r, `A` is r x k), in f64 per value.
///
/// Every value is one f64 sum of its rank terms from t = 0 up, started from 0.0, then
/// `W + scale * sum` rounded to f32: the order of the per-row loop (`lora_merge_rows`, the oracle
/// of a unit test), whatever the tiling. Compiled for AVX-512, AVX2 and the baseline, chosen at
/// run time: wider registers, the same operations (Rust never fuses a multiply and an add).
#[multiversion::multiversion(targets("x86_64+avx512f+avx2+avx", "x86_64+avx2+avx", "x86_64+avx"))]
fn merge_block(wd: &[f32], bd: &[f32], ad: &[f32], scale: f32, rk: (usize, usize), i0: usize, out: &mut [f32]) {
    let (r, k) = rk;
    if k == 0 {
        return;
    }
    let rows = out.len() / k;
    // Panel of A: strips of MERGE_NR columns, each r x MERGE_NR, zero past column k.
    let mut pa = vec![0f64; r * MERGE_COLS];
    // Block of B: r x MERGE_MR, zero past the last row.
    let mut pb = vec![0f64; r * MERGE_MR];
    for j0 in (0..k).step_by(MERGE_COLS) {
        let cols = MERGE_COLS.min(k - j0);
        let strips = cols.div_ceil(MERGE_NR);
        for s in 0..strips {
            for t in 0..r {
                let dst = &mut pa[(s * r + t) * MERGE_NR..(s * r + t + 1) * MERGE_NR];
                for (jj, d) in dst.iter_mut().enumerate() {
                    let j = j0 + s * MERGE_NR + jj;
                    *d = if j < j0 + cols { ad[t * k + j] as f64 } else { 0.0 };
                }
            }
        }
        for ib in (0..rows).step_by(MERGE_MR) {
            let nr = MERGE_MR.min(rows - ib);
            for t in 0..r {
                let dst = &mut pb[t * MERGE_MR..(t + 1) * MERGE_MR];
                for (ii, d) in dst.iter_mut().enumerate() {
                    *d = if ii < nr {
                        bd[(i0 + ib + ii) * r + t] as f64
                    } else {
                        0.0
                    };
                }
            }
            for s in 0..strips {
                let acc = merge_tile(&pa[s * r * MERGE_NR..(s + 1) * r * MERGE_NR], &pb);
                let c0 = j0 + s * MERGE_NR;
                let nc = MERGE_NR.min(j0 + cols - c0);
                for (ii, acc_row) in acc.iter().enumerate().take(nr) {
                    let i = i0 + ib + ii;
                    let (w_row, o_row) = (
                        &wd[i * k + c0..i * k + c0 + nc],
                        &mut out[(ib + ii) * k + c0..(ib + ii) * k + c0 + nc],
                    );
                    for ((o, &w), &a) in o_row.iter_mut().zip(w_row).zip(acc_row) {
                        *o = (w as f64 + scale as f64 * a) as f32;
                    }
                }
            }
        }
    }
}

/// One MERGE_MR x MERGE_NR tile of `B A`: `strip` is A's r x MERGE_NR columns, `pb` B's
/// r x MERGE_MR rows, both packed t-major. Inlined into each of `merge_block`'s versions.
#[inline(always)]
fn merge_tile(strip: &[f64], pb: &[f64]) -> [[f64; MERGE_NR]; MERGE_MR] {
    let mut c = [[0f64; MERGE_NR]; MERGE_MR];
    for (a, b) in strip.chunks_exact(MERGE_NR).zip(pb.chunks_exact(MERGE_MR)) {
        for (ci, &bv) in c.iter_mut().zip(b) {
            for (cv, &av) in ci.iter_mut().zip(a) {
                *cv += bv * av;
            }
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-row loop the blocked merge replaced: one f64 accumulator row, rank terms in order.
    fn lora_merge_rows(wd: &[f32], bd: &[f32], ad: &[f32], scale: f32, (n, r, k): (usize, usize, usize)) -> Vec<f32> {
        let mut out = vec![0f32; n * k];
        let mut acc = vec![0f64; k];
        for (i, orow) in out.chunks_mut(k).enumerate() {
            acc.iter_mut().for_each(|a| *a = 0.0);
            for t in 0..r {
                let b = bd[i * r + t] as f64;
                for (a, &x) in acc.iter_mut().zip(&ad[t * k..(t + 1) * k]) {
                    *a += b * x as f64;
                }
            }
            for (j, o) in orow.iter_mut().enumerate() {
                *o = (wd[i * k + j] as f64 + scale as f64 * acc[j]) as f32;
            }
        }
        out
    }

    /// The one-dot-product-at-a-time loop that `linear_rows` replaced.
    fn linear_dots(
        xd: &[f32],
        wd: &[f32],
        bias: Option<&[f32]>,
        act: Act,
        (m, k, n): (usize, usize, usize),
    ) -> Vec<f32> {
        let mut out = vec![0f32; m * n];
        for i in 0..m {
            let xr = &xd[i * k..(i + 1) * k];
            for j in 0..n {
                let wr = &wd[j * k..(j + 1) * k];
                let mut acc: f64 = xr.iter().zip(wr).map(|(&a, &b)| a as f64 * b as f64).sum();
                if let Some(b) = bias {
                    acc += b[j] as f64;
                }
                out[i * n + j] = match act {
                    Act::None => acc,
                    Act::Gelu => gelu_tanh(acc),
                    Act::Silu => silu(acc),
                } as f32;
            }
        }
        out
    }

    #[test]
    fn side_by_side_linear_equals_one_dot_at_a_time_bit_for_bit() {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for &(m, k, n) in &[(1, 1, 1), (3, 7, 8), (2, 33, 17), (5, 64, 23), (2, 0, 9), (4, 5, 0)] {
            let (xd, wd, bd) = (values(m * k, 4), values(n * k, 5), values(n, 6));
            // Signed zeros: a row of -0.0 products sums to the empty sum's zero.
            let mut xz = xd.clone();
            xz.iter_mut().take(k).for_each(|v| *v = -0.0);
            for x in [&xd, &xz] {
                for (bias, act) in [
                    (None, Act::None),
                    (Some(&bd[..]), Act::Gelu),
                    (Some(&bd[..]), Act::Silu),
                ] {
                    let want = linear_dots(x, &wd, bias, act, (m, k, n));
                    let mut got = vec![0f32; m * n];
                    linear_rows(x, &wd, bias, act, (m, k, n), &mut got);
                    assert!(bits(&got) == bits(&want), "m {m} k {k} n {n} {act:?}");
                }
            }
        }
    }

    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 3.0
            })
            .collect()
    }

    #[test]
    fn blocked_merge_equals_the_per_row_sums_bit_for_bit() {
        // Sizes around and across the row and column blocks (and a zero rank).
        for &(n, r, k) in &[
            (1, 1, 1),
            (7, 3, 255),
            (9, 5, 257),
            (17, 33, 513),
            (8, 0, 256),
            (3, 64, 1000),
            (5, 17, 16),
            (4, 2, 271),
        ] {
            let (wd, bd, ad) = (values(n * k, 1), values(n * r, 2), values(r * k, 3));
            let want = lora_merge_rows(&wd, &bd, &ad, 0.75, (n, r, k));
            for i0_rows in [n, 1] {
                // Whole and one-row chunks, as the threads split them.
                let mut got = vec![0f32; n * k];
                for (c, rows) in got.chunks_mut(i0_rows * k).enumerate() {
                    merge_block(&wd, &bd, &ad, 0.75, (r, k), c * i0_rows, rows);
                }
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert!(bits(&got) == bits(&want), "n {n} r {r} k {k} chunk {i0_rows}");
            }
        }
    }
}
