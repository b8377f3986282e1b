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
    let (xd, wd) = (x.data(), w.data());
    let mut out = vec![0f32; m * n];
    for i in 0..m {
        let xr = &xd[i * k..(i + 1) * k];
        for j in 0..n {
            let wr = &wd[j * k..(j + 1) * k];
            let mut acc: f64 = xr.iter().zip(wr).map(|(&a, &b)| a as f64 * b as f64).sum();
            if let Some(b) = b {
                acc += b.data()[j] as f64;
            }
            out[i * n + j] = match act {
                Act::None => acc,
                Act::Gelu => gelu_tanh(acc),
                Act::Silu => silu(acc),
            } as f32;
        }
    }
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
        // Rows in parallel, each accumulated in f64 along contiguous rows of A (the released
        // rank-1024 merges are ~50 GFLOP per DiT block: too slow for a strided inner loop).
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(n.max(1));
        let rows_per = n.div_ceil(threads.max(1)).max(1);
        std::thread::scope(|sc| {
            for (chunk, rows) in out.chunks_mut(rows_per * k).enumerate() {
                sc.spawn(move || {
                    let mut acc = vec![0f64; k];
                    for (li, orow) in rows.chunks_mut(k).enumerate() {
                        let i = chunk * rows_per + li;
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
                });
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
