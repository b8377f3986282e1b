//! `gemm.wgsl`: linear layers (weights f32/f16/bf16, bias + activation epilogue) and the LoRA
//! merge `w + scale * B A` as a GEMM with a residual input (its f16/bf16 pairs widened and
//! its result stored in `w`'s dtype by [`super::cast`]). The GPU kernel family runs
//! `gemm_tiled.wgsl` (workgroup-memory tiles); the CPU family runs `gemm_subgroup.wgsl` on
//! devices with one fixed subgroup size of at least 8, else `gemm_entry.wgsl`.

use super::{cast, check_u32, dtype_code, is_f16, shape_err, tile_workgroup, u, uniform, want_act, want_f32, want_out};
use crate::backend::widen;
use crate::gpu::codes::ActCode;
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor, KernelFamily, Precision};
use crate::{Act, DType, Result, Stored};
use tc3r_shaders::{tiles, GEMM, GEMM_SUBGROUP, GEMM_TILED};

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];
/// Outputs per invocation of the CPU family (the register tile, `TM` x `TN`).
const TM: usize = tiles::tile::TM as usize;
const TN: usize = tiles::tile::TN as usize;
/// Output tile of one workgroup of `gemm_tiled.wgsl` (`GT_BM` x `GT_BN`, square).
const GT_TILE: usize = tiles::gemm_tiled::GT_BM as usize;
/// Output tile of its large-tile entry point `gemm_tiled128` (`GL_BM` x `GL_BN`, square).
const GL_TILE: usize = tiles::gemm_tiled::GL_BM as usize;
const _: () = assert!(tiles::gemm_tiled::GT_BM == tiles::gemm_tiled::GT_BN);
const _: () = assert!(tiles::gemm_tiled::GL_BM == tiles::gemm_tiled::GL_BN);
/// The large tiles are taken when they make at least this many workgroups: about two per
/// compute unit of a large GPU (an H100 has 132), so that fewer, larger tiles do not leave
/// units idle (the DiT's GEMMs at 448 x 448 make 1764 and more).
const LARGE_TILE_GROUPS: usize = 256;

uniform!(
    /// `Params` of `shaders/gemm.wgsl`.
    GemmParams {
        m: u32,
        n: u32,
        k: u32,
        _p0: u32,
        alpha: f32,
        _p1: u32,
        _p2: u32,
        _p3: u32,
    }
);

impl GemmParams {
    /// Matrix-product FLOPs of one dispatch ([`crate::gpu::Work`]): 2 per multiply-add.
    pub(crate) fn flops(&self) -> u64 {
        2 * self.m as u64 * self.n as u64 * self.k as u64
    }
}

/// Op struct of the GEMM shader.
pub(crate) struct Gemm<'a> {
    pub a: &'a GpuTensor,
    pub b: &'a GpuTensor,
    pub b_trans: bool,
    pub bias: Option<&'a GpuTensor>,
    pub c: Option<&'a GpuTensor>,
    pub alpha: f32,
    pub act: Act,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    /// Keep f32 operands whatever the device's [`Precision`] (the LoRA merge: merged weights
    /// are rounded once, from f32, to their stored dtype).
    pub f32_operands: bool,
    /// The output's dtype: f32, or f16 (activation storage; `n` even).
    pub out_dtype: DType,
}

impl Gemm<'_> {
    /// Record into a new [m, n] tensor of `out_shape`. When `a`, `c` or the output exceed a
    /// binding window, the rows of M run in pieces (see `gpu::split`).
    pub(crate) fn record(&self, be: &GpuBackend, op: &'static str, out_shape: &[usize]) -> Result<GpuTensor> {
        want_out(op, self.out_dtype, out_shape)?;
        let out = be.alloc(op, out_shape, self.out_dtype)?;
        let mut row_bytes = vec![
            (self.k * self.a.dtype.size()) as u64,
            (self.n * self.out_dtype.size()) as u64,
        ];
        if let Some(c) = self.c {
            row_bytes.push((self.n * c.dtype.size()) as u64);
        }
        match split::row_chunks(be, op, &self.a.shape, self.m, &row_bytes)? {
            None => {
                let c = self.c.map(Win::whole);
                self.launch(be, op, self.m, Win::whole(self.a), c, Win::whole(&out))?;
            }
            Some(pieces) => {
                for (s, e) in pieces {
                    let a = Win::rows(self.a, s, e, row_bytes[0]);
                    let o = Win::rows(&out, s, e, row_bytes[1]);
                    let c = self.c.map(|c| Win::rows(c, s, e, row_bytes[2]));
                    self.launch(be, op, e - s, a, c, o)?;
                }
            }
        }
        Ok(out)
    }

    /// One dispatch over `m` rows bound as the windows `a`, `c`, `out`.
    fn launch(&self, be: &GpuBackend, op: &'static str, m: usize, a: Win, c: Option<Win>, out: Win) -> Result<()> {
        let params = GemmParams {
            m: u(m),
            n: u(self.n),
            k: u(self.k),
            alpha: self.alpha,
            ..bytemuck::Zeroable::zeroed()
        };
        let bindings = [
            Some(a),
            Some(Win::whole(self.b)),
            self.bias.map(Win::whole),
            c,
            Some(out),
        ];
        let epilogue = [
            ("W_DTYPE", dtype_code(self.b.dtype)),
            ("C_DTYPE", dtype_code(self.c.map_or(DType::F32, |c| c.dtype))),
            ("B_TRANS", self.b_trans as u32 as f64),
            ("HAS_BIAS", self.bias.is_some() as u32 as f64),
            ("HAS_C", self.c.is_some() as u32 as f64),
            ("ACT", ActCode::from(self.act).value()),
            ("A_F16", is_f16(self.a.dtype)),
            ("OUT_F16", is_f16(self.out_dtype)),
        ];
        if be.kernel_family() == KernelFamily::Gpu {
            // 16 x 16 invocations of 4 x 4 outputs through workgroup-memory tiles.
            let shader = if be.precision() == Precision::F16 && !self.f32_operands {
                GEMM_TILED.f16()
            } else {
                GEMM_TILED
            };
            // 128 x 128 tiles (8 x 8 per invocation) where there are enough of them to fill a
            // GPU, else 64 x 64 (4 x 4); both give the same bits.
            let large = m.div_ceil(GL_TILE) * self.n.div_ceil(GL_TILE) >= LARGE_TILE_GROUPS;
            let (entry, tile) = if large {
                ("gemm_tiled128", GL_TILE)
            } else {
                ("gemm_tiled", GT_TILE)
            };
            let kernel = be.kernel(shader, entry, BINDS, &epilogue)?;
            let groups = [self.n.div_ceil(tile) as u32, m.div_ceil(tile) as u32, 1];
            return be.dispatch_flops(op, &kernel, &bindings, &params, groups, params.flops());
        }
        // WG_X x WG_Y invocations of 8 x 8 outputs; see tile_workgroup.
        let (wg_x, _, subgroup) = tile_workgroup(be, m);
        // Vector loads along K: 4 f32 or 8 packed halves per load, rows aligned to whole loads.
        let vec4 = self.b_trans && self.k.is_multiple_of(if self.b.dtype == DType::F32 { 4 } else { 8 });
        // With subgroups, the vector path's tiles are 16 x 4 (TALL in gemm.wgsl: half the
        // per-lane B loads per FMA, the same bits); WG_Y counts 16-row tiles then.
        let tall = subgroup && vec4;
        let (tm, tn) = if tall { (2 * TM, TN / 2) } else { (TM, TN) };
        let wg_y = tile_workgroup(be, m.div_ceil(tm / TM)).1;
        let mut consts = vec![
            ("WG_X", wg_x as f64),
            ("WG_Y", wg_y as f64),
            ("VEC4", vec4 as u32 as f64),
            ("TALL", tall as u32 as f64),
        ];
        consts.extend(epilogue);
        let shader = if subgroup { GEMM_SUBGROUP } else { GEMM };
        let kernel = be.kernel(shader, "gemm", BINDS, &consts)?;
        let groups = [self.n.div_ceil(wg_x * tn) as u32, m.div_ceil(wg_y * tm) as u32, 1];
        be.dispatch_flops(op, &kernel, &bindings, &params, groups, params.flops())
    }
}

/// `y = act(x w^T + b)`.
pub(crate) fn linear(
    be: &GpuBackend,
    x: &GpuTensor,
    w: &GpuTensor,
    b: Option<&GpuTensor>,
    act: Act,
    out: DType,
) -> Result<GpuTensor> {
    const OP: &str = "linear";
    want_act(OP, "x", x)?;
    check_u32(OP, w)?;
    let [n, kw] = w.shape[..] else {
        return shape_err(OP, format!("weight {:?} must be [N, K]", w.shape));
    };
    let Some(&k) = x.shape.last() else {
        return shape_err(OP, format!("x {:?} needs at least one axis", x.shape));
    };
    if k != kw {
        return shape_err(
            OP,
            format!("x {:?} has K = {k} but weight {:?} has K = {kw}", x.shape, w.shape),
        );
    }
    if let Some(b) = b {
        want_f32(OP, "bias", b)?;
        if b.shape != [n] {
            return shape_err(OP, format!("bias {:?} must be [{n}] for weight {:?}", b.shape, w.shape));
        }
    }
    let m = match x.shape.iter().product::<usize>().checked_div(k) {
        Some(m) => m,
        None => x.shape[..x.shape.len() - 1].iter().product(),
    };
    let mut out_shape = x.shape.clone();
    *out_shape.last_mut().unwrap_or(&mut 0) = n;
    Gemm {
        a: x,
        b: w,
        b_trans: true,
        bias: b,
        c: None,
        alpha: 1.0,
        act,
        m,
        n,
        k,
        f32_operands: false,
        out_dtype: out,
    }
    .record(be, OP, &out_shape)
}

/// `w + scale * bm am`, for pairs stored in f32, f16 or bf16 (the released ones are bf16).
///
/// Run as the GEMM's fastest form, a linear layer's: `B` [N, r] widened to f32 on the device
/// is its A operand, `A` [r, K] transposed to [K, r] in its own dtype its B operand
/// (`B_TRANS`, vector loads along r, halves widened exactly in the shader), `w` its residual
/// input. Nothing is widened on the host; the temporaries (`B` in f32, `A^T` and, for
/// f16/bf16 weights, the f32 result before it is rounded once to `w`'s dtype) live only for
/// the merge.
pub(crate) fn lora_merge(
    be: &GpuBackend,
    w: &GpuTensor,
    bm: &GpuTensor,
    am: &GpuTensor,
    scale: f32,
) -> Result<GpuTensor> {
    const OP: &str = "lora_merge";
    check_u32(OP, w)?;
    let (&[n, k], &[nb, r], &[ra, ka]) = (&w.shape[..], &bm.shape[..], &am.shape[..]) else {
        return shape_err(
            OP,
            format!(
                "w {:?}, B {:?}, A {:?} must be [N, K], [N, r], [r, K]",
                w.shape, bm.shape, am.shape
            ),
        );
    };
    if nb != n || ra != r || ka != k {
        return shape_err(
            OP,
            format!(
                "w {:?}, B {:?}, A {:?} must be [N, K], [N, r], [r, K]",
                w.shape, bm.shape, am.shape
            ),
        );
    }
    let b32 = if bm.dtype == DType::F32 {
        bm.clone()
    } else {
        cast::unpack_f32(be, OP, bm, false)?
    };
    // A^T in A's own dtype: a half operand is read as packed words and widened in the GEMM
    // (exactly, so the bits are those of an f32 A^T), at half the bytes per FMA.
    let at = if am.dtype == DType::F32 {
        cast::unpack_f32(be, OP, am, true)?
    } else {
        cast::transpose_half(be, OP, am)?
    };
    let merged = Gemm {
        a: &b32,
        b: &at,
        b_trans: true,
        bias: None,
        c: Some(w),
        alpha: scale,
        act: Act::None,
        m: n,
        n: k,
        k: r,
        f32_operands: true,
        out_dtype: DType::F32,
    }
    .record(be, OP, &[n, k])?;
    drop((b32, at));
    if w.dtype == DType::F32 {
        return Ok(merged);
    }
    // Merged in f32, stored in the base weight's dtype (rounded to nearest even).
    cast::to_half(be, OP, &merged, w.dtype)
}

/// [`lora_merge`] on the host, for a device that is the host's own CPU
/// ([`crate::gpu::MergePlace::Host`]): the same formula, `w + scale * B A` with every operand
/// widened exactly to f32 and products summed in f32, through `matrixmultiply`'s threaded
/// SGEMM (runtime-detected AVX2/FMA or AVX-512 kernels), then rounded once to `w`'s dtype
/// (nearest even). Only the summation order differs from the shader's. Returns the merged
/// weight's stored bytes.
pub(crate) fn lora_merge_on_host(w: Stored<'_>, bm: Stored<'_>, am: Stored<'_>, scale: f32) -> Result<Vec<u8>> {
    const OP: &str = "lora_merge";
    let bad = || {
        shape_err(
            OP,
            format!(
                "w {:?}, B {:?}, A {:?} must be [N, K], [N, r], [r, K]",
                w.shape, bm.shape, am.shape
            ),
        )
    };
    let (&[n, k], &[nb, r], &[ra, ka]) = (w.shape, bm.shape, am.shape) else {
        return bad();
    };
    if nb != n || ra != r || ka != k {
        return bad();
    }
    for (name, t) in [("w", &w), ("B", &bm), ("A", &am)] {
        let want = t.shape.iter().try_fold(t.dtype.size(), |acc, &d| acc.checked_mul(d));
        if want != Some(t.bytes.len()) {
            return shape_err(
                OP,
                format!(
                    "{name} {:?} {:?} holds {} bytes, not {}",
                    t.shape,
                    t.dtype,
                    t.bytes.len(),
                    want.map_or("an addressable count".to_string(), |b| b.to_string())
                ),
            );
        }
    }
    let b = widen(OP, bm.dtype, bm.bytes)?;
    let a = widen(OP, am.dtype, am.bytes)?;
    let mut c = widen(OP, w.dtype, w.bytes)?;
    if n > 0 && k > 0 {
        let (rs_b, rs_a, rs_c) = (r as isize, k as isize, k as isize);
        // SAFETY: b is [n, r], a is [r, k] and c is [n, k], all row-major and exactly that
        // long (checked above), so every (row stride, 1) access sgemm makes is in bounds; c
        // does not alias a or b.
        unsafe {
            matrixmultiply::sgemm(
                n,
                r,
                k,
                scale,
                b.as_ptr(),
                rs_b,
                1,
                a.as_ptr(),
                rs_a,
                1,
                1.0,
                c.as_mut_ptr(),
                rs_c,
                1,
            );
        }
    }
    tc3r_dtype::from_f32(w.dtype, &c).map_err(|e| crate::Error::DType {
        op: OP,
        dtype: w.dtype,
        detail: e.to_string(),
    })
}
