//! Small MLPs in plain `f32`, beside candle: forward, exact backward and a fused Adam, for the
//! on-policy learners' 64×64 networks, whose cost under candle was its per-op overhead.
//!
//! Why it exists (issue 19 §2, issue 15 §4): a PPO minibatch step is ~7 MFLOP, but candle spent
//! it on a tensor (and an allocation) per op and per gradient, a scalar libm `tanhf`, and an
//! AdamW of ~12 temporaries per parameter. Here every network is a slice of one flat `f32`
//! vector, laid out as [`Mlp::vars`] lists its parameters (w₀, b₀, w₁, b₁, …, `in × out`
//! row-major weights, as candle stores them), so gradients, clipping and Adam are single
//! passes over preallocated buffers. The candle [`Var`]s stay the parameters' home between
//! updates (checkpoints, TRPO/CPO's Fisher-vector products, evaluation): [`FlatParams`] copies
//! them in before an update and back after it.
//!
//! Everything here is checked against candle in the tests: forward values, gradients (also
//! against finite differences), the optimiser step (bit for bit against candle-nn's AdamW), and
//! [`tanh`] against libm.

use std::ops::Range;

use candle_core::{Tensor, Var};
use candle_nn::ParamsAdamW;
use rand_chacha::ChaCha8Rng;

use crate::nets::{randn, Activation, Actor, ActorCritic, Head, Mlp, DEVICE};
use crate::Result;

// ---------------------------------------------------------------------------------------------
// Activations

/// tanh in `f32` that autovectorises (no branches, no libm call): the Cephes `tanhf` scheme
/// (S. L. Moshier, Cephes Math Library, `tanhf.c` and `expf.c`: an odd polynomial below
/// |x| = 0.625, 1 − 2/(e^{2|x|} + 1) above, with Cephes' `expf` range reduction and polynomial),
/// both branches computed and one selected. Max error against libm's `tanh` in `f64` (correctly
/// rounded to `f32`), measured by `tanh_matches_libm` over every 97th `f32` in [−10, 10]: 1 ulp
/// (the test allows 3). NaN in, NaN out; ±1 beyond |x| ≈ 9.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let a = x.abs();
    let z = x * x;
    let small =
        ((((-5.704_988_7e-3 * z + 2.063_909e-2) * z - 5.373_971_6e-2) * z + 1.333_144_2e-1) * z
            - 3.333_328e-1)
            * z
            * x
            + x;
    let e = exp_pos(2.0 * a.min(10.0));
    let large = (1.0 - 2.0 / (e + 1.0)).copysign(x);
    let y = if a < 0.625 { small } else { large };
    if x.is_nan() {
        x
    } else {
        y
    }
}

/// e^y for y in [0, 20] (Cephes `expf`: y = n·ln2 + r, |r| ≤ ln2/2, a degree-7 polynomial for
/// e^r, 2ⁿ built from its bits), branch-free so that it vectorises.
#[inline(always)]
fn exp_pos(y: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // Rounds to the nearest integer by the float adder (1.5·2²³ pushes the fraction out).
    const MAGIC: f32 = 12_582_912.0;
    let t = y * LOG2E + MAGIC;
    let n = t - MAGIC;
    let r = y - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = (((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2)
        * r
        + 1.666_666_5e-1)
        * r
        + 5e-1)
        * r
        * r
        + r
        + 1.0;
    // The integer n sits in the low mantissa bits of t.
    let k = t.to_bits().wrapping_sub(MAGIC.to_bits());
    p * f32::from_bits(k.wrapping_add(127) << 23)
}

fn activate(act: Activation, h: &mut [f32]) {
    match act {
        Activation::Tanh => {
            if simd::fma() {
                simd::tanh_avx2(h)
            } else {
                tanh_slice(h)
            }
        }
        Activation::Relu => h.iter_mut().for_each(|x| *x = x.max(0.0)),
    }
}

#[inline(always)]
fn tanh_slice(h: &mut [f32]) {
    h.iter_mut().for_each(|x| *x = tanh(*x));
}

/// `d ← d ⊙ act′` given the activation's output `h`.
fn activate_backward(act: Activation, h: &[f32], d: &mut [f32]) {
    match act {
        Activation::Tanh => d.iter_mut().zip(h).for_each(|(d, h)| *d *= 1.0 - h * h),
        Activation::Relu => d
            .iter_mut()
            .zip(h)
            .for_each(|(d, h)| *d = if *h > 0.0 { *d } else { 0.0 }),
    }
}

// ---------------------------------------------------------------------------------------------
// Matrix products

/// How [`matmul`] reads `a`: as stored (`m × k`), or transposed (stored `k × m`, read as its
/// transpose — the `inputᵀ · d` of a weight gradient, without copying the input).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum A {
    AsIs,
    Transposed,
}

/// `c (m×n) = a (m×k) · b (k×n)` (or `aᵀ · b`, see [`A`]), or `+=` when `accumulate`; all
/// row-major and contiguous. Register-blocked (`MR × NR` accumulators over the whole k loop)
/// so that the compiler keeps the block in vector registers; columns past the last full
/// block, and products narrower than a block (the 1- or 2-wide heads), go through dot
/// products of transposed copies. On CPUs with AVX2 and FMA the same code runs compiled for
/// them (6 × 16 blocks of fused multiply-adds), else as SSE2 (4 × 8, multiply then add).
pub fn matmul(
    a: &[f32],
    how: A,
    b: &[f32],
    c: &mut [f32],
    (m, k, n): (usize, usize, usize),
    accumulate: bool,
    scratch: &mut Vec<f32>,
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    let (a, b, c) = (&a[..m * k], &b[..k * n], &mut c[..m * n]);
    if !accumulate {
        c.fill(0.0);
    }
    if simd::fma() {
        simd::matmul_avx2(a, how, b, c, (m, k, n), scratch)
    } else {
        matmul_acc::<4, 8, false>(a, how, b, c, (m, k, n), scratch)
    }
}

/// `c += a · b` in blocks of `MR` rows (then 4, then 1 for the rows left) × `NR` columns,
/// fused multiply-adds when `FMA`. Every element sums its k products in order, whatever the
/// block, so the block shape changes no result.
#[inline(always)]
fn matmul_acc<const MR: usize, const NR: usize, const FMA: bool>(
    a: &[f32],
    how: A,
    b: &[f32],
    c: &mut [f32],
    (m, k, n): (usize, usize, usize),
    scratch: &mut Vec<f32>,
) {
    let nb = n / NR * NR;
    if nb > 0 {
        let mut i0 = 0;
        while i0 + MR <= m {
            row_block::<MR, NR, FMA>(a, how, b, c, i0, nb, (m, k, n));
            i0 += MR;
        }
        if MR > 4 && i0 + 4 <= m {
            row_block::<4, NR, FMA>(a, how, b, c, i0, nb, (m, k, n));
            i0 += 4;
        }
        for i in i0..m {
            row_block::<1, NR, FMA>(a, how, b, c, i, nb, (m, k, n));
        }
    }
    if nb < n {
        // The remaining columns: rows of a (as is) against columns of b, both contiguous.
        let w = n - nb;
        let (at, bt) = {
            let need = w * k + if how == A::Transposed { m * k } else { 0 };
            if scratch.len() < need {
                scratch.resize(need, 0.0);
            }
            scratch.split_at_mut(w * k)
        };
        for kk in 0..k {
            for j in 0..w {
                at[j * k + kk] = b[kk * n + nb + j];
            }
        }
        let rows: &[f32] = match how {
            A::AsIs => a,
            A::Transposed => {
                transpose_into(a, k, m, &mut bt[..m * k]);
                &bt[..m * k]
            }
        };
        for i in 0..m {
            let row = &rows[i * k..(i + 1) * k];
            for j in 0..w {
                c[i * n + nb + j] += dot(row, &at[j * k..(j + 1) * k]);
            }
        }
    }
}

/// Rows `i0..i0+R` of `c`, columns `0..nb`, block by block. (Inlined all the way down, so
/// that under [`simd`] the multiply-adds compile to FMA instructions, not calls.)
#[inline(always)]
fn row_block<const R: usize, const NR: usize, const FMA: bool>(
    a: &[f32],
    how: A,
    b: &[f32],
    c: &mut [f32],
    i0: usize,
    nb: usize,
    dims: (usize, usize, usize),
) {
    for j0 in (0..nb).step_by(NR) {
        match how {
            A::AsIs => block::<R, NR, FMA, false>(a, b, c, i0, j0, dims),
            A::Transposed => block::<R, NR, FMA, true>(a, b, c, i0, j0, dims),
        }
    }
}

/// `c[i0..i0+R, j0..j0+NR] += a[i0..i0+R, :] · b[:, j0..j0+NR]` (`a` read transposed when
/// `AT`).
#[inline(always)]
fn block<const R: usize, const NR: usize, const FMA: bool, const AT: bool>(
    a: &[f32],
    b: &[f32],
    c: &mut [f32],
    i0: usize,
    j0: usize,
    (m, k, n): (usize, usize, usize),
) {
    let mut acc = [[0.0f32; NR]; R];
    // Rows of `a` sliced to exactly k once, so that indexing them by kk < k needs no check.
    let rows: [&[f32]; R] =
        std::array::from_fn(|r| if AT { &[][..] } else { &a[(i0 + r) * k..][..k] });
    for kk in 0..k {
        let bv: &[f32; NR] = b[kk * n + j0..][..NR].try_into().expect("NR columns");
        let av: [f32; R] = if AT {
            a[kk * m + i0..][..R].try_into().expect("R rows")
        } else {
            std::array::from_fn(|r| rows[r][kk])
        };
        for r in 0..R {
            for j in 0..NR {
                acc[r][j] = if FMA {
                    av[r].mul_add(bv[j], acc[r][j])
                } else {
                    acc[r][j] + av[r] * bv[j]
                };
            }
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        let out = &mut c[(i0 + r) * n + j0..(i0 + r) * n + j0 + NR];
        for (o, x) in out.iter_mut().zip(acc) {
            *o += x;
        }
    }
}

/// A dot product in eight interleaved partial sums (so that it vectorises).
#[inline(always)]
fn dot(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let tail: f32 = xc
        .remainder()
        .iter()
        .zip(yc.remainder())
        .map(|(a, b)| a * b)
        .sum();
    for (a, b) in xc.zip(yc) {
        for l in 0..8 {
            acc[l] += a[l] * b[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `dst (cols×rows) = srcᵀ` for a row-major `rows × cols` `src`.
fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut Vec<f32>) {
    if dst.len() != rows * cols {
        dst.resize(rows * cols, 0.0);
    }
    transpose_into(src, rows, cols, dst);
}

#[inline(always)]
fn transpose_into(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    for (r, row) in src.chunks_exact(cols).take(rows).enumerate() {
        for (c, x) in row.iter().enumerate() {
            dst[c * rows + r] = *x;
        }
    }
}

/// The AVX2 + FMA builds of the kernels, chosen at run time.
///
/// The one `unsafe` of the crate's library code: calling a `#[target_feature]` function is
/// only sound on a CPU that has the features, which [`fma`] checks first (std's cached
/// `is_x86_feature_detected!`). Without it the kernels compile for the x86-64 baseline (SSE2),
/// which leaves 2–4× of the arithmetic rate unused on every machine this project runs on.
#[allow(unsafe_code)]
mod simd {
    use super::{matmul_acc, tanh_slice, A};

    /// Whether this CPU runs the AVX2 + FMA kernels.
    #[inline]
    pub fn fma() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    pub fn matmul_avx2(
        a: &[f32],
        how: A,
        b: &[f32],
        c: &mut [f32],
        dims: (usize, usize, usize),
        scratch: &mut Vec<f32>,
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            fn run(
                a: &[f32],
                how: A,
                b: &[f32],
                c: &mut [f32],
                dims: (usize, usize, usize),
                scratch: &mut Vec<f32>,
            ) {
                // 6 × 16: twelve accumulators, two columns and a broadcast in sixteen registers.
                matmul_acc::<6, 16, true>(a, how, b, c, dims, scratch)
            }
            assert!(fma());
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { run(a, how, b, c, dims, scratch) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        matmul_acc::<4, 8, false>(a, how, b, c, dims, scratch)
    }

    pub fn tanh_avx2(h: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            fn run(h: &mut [f32]) {
                tanh_slice(h)
            }
            assert!(fma());
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { run(h) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        tanh_slice(h)
    }
}

// ---------------------------------------------------------------------------------------------
// Flat parameters

/// Candle [`Var`]s copied into one flat vector (in the given order), with a gradient buffer of
/// the same layout.
pub struct FlatParams {
    vars: Vec<Var>,
    ranges: Vec<Range<usize>>,
    pub data: Vec<f32>,
    pub grad: Vec<f32>,
}

impl FlatParams {
    pub fn new(vars: Vec<Var>) -> Result<Self> {
        let mut ranges = vec![];
        let mut at = 0;
        for v in &vars {
            ranges.push(at..at + v.elem_count());
            at += v.elem_count();
        }
        let mut p = Self {
            vars,
            ranges,
            data: vec![0.0; at],
            grad: vec![0.0; at],
        };
        p.pull()?;
        Ok(p)
    }

    /// Copies the `Var`s' values in.
    pub fn pull(&mut self) -> Result<()> {
        for (v, r) in self.vars.iter().zip(&self.ranges) {
            let x: Vec<f32> = v.as_tensor().flatten_all()?.to_vec1()?;
            self.data[r.clone()].copy_from_slice(&x);
        }
        Ok(())
    }

    /// Writes the values back into the `Var`s.
    pub fn push(&self) -> Result<()> {
        for (v, r) in self.vars.iter().zip(&self.ranges) {
            v.set(&Tensor::from_slice(
                &self.data[r.clone()],
                v.shape(),
                &DEVICE,
            )?)?;
        }
        Ok(())
    }

    /// The flat ranges of the `Var`s, in order.
    pub fn ranges(&self) -> &[Range<usize>] {
        &self.ranges
    }

    /// Scales the gradient so that its global L2 norm is at most `max_norm`, as
    /// [`crate::on_policy::clip_grad_norm`] does (scale `max_norm / (norm + 1e-6)`); returns the
    /// norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let norm = self
            .grad
            .iter()
            .map(|g| (*g as f64) * (*g as f64))
            .sum::<f64>()
            .sqrt();
        if norm > max_norm {
            let scale = (max_norm / (norm + 1e-6)) as f32;
            self.grad.iter_mut().for_each(|g| *g *= scale);
        }
        norm
    }
}

// ---------------------------------------------------------------------------------------------
// Adam

/// Adam/AdamW updated in place in one pass, with candle-nn's `AdamW` semantics to the bit: the
/// same `f32` operations in the same order (m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g²,
/// θ ← θ(1 − lr·λ) − lr·m̂/(√v̂ + ε) with m̂ = m/(1−β₁ᵗ), v̂ = v/(1−β₂ᵗ), ε outside the root);
/// `fused_adam_matches_candle_adamw_bit_for_bit` holds it there.
#[derive(Debug, Clone)]
pub struct Adam {
    pub params: ParamsAdamW,
    t: i32,
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    pub fn new(len: usize, params: ParamsAdamW) -> Self {
        Self {
            params,
            t: 0,
            m: vec![0.0; len],
            v: vec![0.0; len],
        }
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    /// One step of `theta` along `grad`.
    pub fn step(&mut self, theta: &mut [f32], grad: &[f32]) {
        assert_eq!(theta.len(), self.m.len());
        assert_eq!(grad.len(), self.m.len());
        self.t += 1;
        let p = &self.params;
        let scale_m = (1.0 / (1.0 - p.beta1.powi(self.t))) as f32;
        let scale_v = (1.0 / (1.0 - p.beta2.powi(self.t))) as f32;
        let (b1, c1) = (p.beta1 as f32, (1.0 - p.beta1) as f32);
        let (b2, c2) = (p.beta2 as f32, (1.0 - p.beta2) as f32);
        let decay = (1.0 - p.lr * p.weight_decay) as f32;
        let (lr, eps) = (p.lr as f32, p.eps as f32);
        for (((th, g), m), v) in theta.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            *m = *m * b1 + *g * c1;
            *v = *v * b2 + (*g * *g) * c2;
            let m_hat = *m * scale_m;
            let v_hat = *v * scale_v;
            let adjusted = m_hat / (v_hat.sqrt() + eps);
            *th = *th * decay - adjusted * lr;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// MLPs on flat parameters

/// Where an [`Mlp`] lives in a flat parameter vector, and its sizes.
#[derive(Debug, Clone)]
pub struct Dense {
    sizes: Vec<usize>,
    activation: Activation,
    offset: usize,
}

/// The activations of one forward pass, kept for the backward pass, and its scratch buffers.
#[derive(Debug, Clone, Default)]
pub struct Tape {
    /// Output of each layer (activated, except the last), `rows × width`.
    h: Vec<Vec<f32>>,
    rows: usize,
    d: Vec<f32>,
    d_prev: Vec<f32>,
    t: Vec<f32>,
    s: Vec<f32>,
}

impl Tape {
    /// The network's output of the last forward pass, `rows × out`.
    pub fn out(&self) -> &[f32] {
        self.h.last().map_or(&[], |h| h.as_slice())
    }
}

impl Dense {
    /// The layout of `mlp` with its first parameter at `offset`.
    pub fn of(mlp: &Mlp, offset: usize) -> Self {
        let mut sizes: Vec<usize> = mlp.layers().iter().map(|(w, _)| w.dims()[0]).collect();
        sizes.extend(mlp.layers().last().map(|(w, _)| w.dims()[1]));
        Self {
            sizes,
            activation: mlp.activation(),
            offset,
        }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn input(&self) -> usize {
        self.sizes[0]
    }

    pub fn output(&self) -> usize {
        *self.sizes.last().expect("an MLP has sizes")
    }

    /// Flat ranges of layer `i`'s weight and bias.
    fn layer(&self, i: usize) -> (Range<usize>, Range<usize>) {
        let mut at = self.offset;
        for w in self.sizes.windows(2).take(i) {
            at += w[0] * w[1] + w[1];
        }
        let (n_in, n_out) = (self.sizes[i], self.sizes[i + 1]);
        (
            at..at + n_in * n_out,
            at + n_in * n_out..at + n_in * n_out + n_out,
        )
    }

    /// The outputs for `rows` input rows `x` (`rows × input`), kept in `tape` with every
    /// layer's activations.
    pub fn forward<'t>(&self, p: &[f32], x: &[f32], rows: usize, tape: &'t mut Tape) -> &'t [f32] {
        let layers = self.sizes.len() - 1;
        tape.h.resize_with(layers, Vec::new);
        tape.rows = rows;
        for i in 0..layers {
            let (wr, br) = self.layer(i);
            let (n_in, n_out) = (self.sizes[i], self.sizes[i + 1]);
            let (done, rest) = tape.h.split_at_mut(i);
            let input: &[f32] = if i == 0 { x } else { &done[i - 1] };
            let out = &mut rest[0];
            out.clear();
            for _ in 0..rows {
                out.extend_from_slice(&p[br.clone()]);
            }
            matmul(
                input,
                A::AsIs,
                &p[wr],
                out,
                (rows, n_in, n_out),
                true,
                &mut tape.s,
            );
            if i + 1 < layers {
                activate(self.activation, out);
            }
        }
        tape.out()
    }

    /// Adds to `g` (same layout as `p`) the gradient of a loss whose gradient with respect to
    /// the outputs of the last [`forward`](Self::forward) on `x` is `d_out` (`rows × output`).
    pub fn backward(&self, p: &[f32], x: &[f32], tape: &mut Tape, d_out: &[f32], g: &mut [f32]) {
        let rows = tape.rows;
        let layers = self.sizes.len() - 1;
        let mut d = std::mem::take(&mut tape.d);
        let mut d_prev = std::mem::take(&mut tape.d_prev);
        d.clear();
        d.extend_from_slice(&d_out[..rows * self.output()]);
        for i in (0..layers).rev() {
            let (wr, br) = self.layer(i);
            let (n_in, n_out) = (self.sizes[i], self.sizes[i + 1]);
            let input: &[f32] = if i == 0 { x } else { &tape.h[i - 1] };
            // Bias: column sums of d.
            let gb = &mut g[br];
            for row in d.chunks_exact(n_out) {
                gb.iter_mut().zip(row).for_each(|(g, d)| *g += d);
            }
            // Weight: inputᵀ · d.
            matmul(
                &input[..rows * n_in],
                A::Transposed,
                &d,
                &mut g[wr.clone()],
                (n_in, rows, n_out),
                true,
                &mut tape.s,
            );
            if i > 0 {
                // Into the layer below: d · Wᵀ, through the activation.
                transpose(&p[wr], n_in, n_out, &mut tape.t);
                d_prev.resize(rows * n_in, 0.0);
                matmul(
                    &d,
                    A::AsIs,
                    &tape.t,
                    &mut d_prev,
                    (rows, n_out, n_in),
                    false,
                    &mut tape.s,
                );
                activate_backward(self.activation, &tape.h[i - 1], &mut d_prev);
                std::mem::swap(&mut d, &mut d_prev);
            }
        }
        tape.d = d;
        tape.d_prev = d_prev;
    }

    /// The flat ranges of the weights (not the biases): what a weight-norm penalty covers.
    pub fn weights(&self) -> impl Iterator<Item = Range<usize>> + '_ {
        (0..self.sizes.len() - 1).map(|i| self.layer(i).0)
    }
}

// ---------------------------------------------------------------------------------------------
// The actor's distribution heads

/// The actor in a flat vector: its MLP, then (Gaussian) the log-std.
#[derive(Debug, Clone)]
pub struct FlatActor {
    pub net: Dense,
    /// The log-std's flat range (Gaussian head); `None` for the categorical head.
    pub log_std: Option<Range<usize>>,
    pub act_dim: usize,
}

/// ln √(2π).
const LOG_SQRT_2PI: f32 = 0.918_938_5;

impl FlatActor {
    /// The layout of [`Actor::vars`] from offset 0.
    pub fn of(actor: &Actor) -> Self {
        let net = Dense::of(&actor.net, 0);
        let log_std = match &actor.head {
            Head::Gaussian { .. } => Some(net.len()..net.len() + net.output()),
            Head::Categorical { .. } => None,
        };
        Self {
            net,
            log_std,
            act_dim: actor.act_dim,
        }
    }

    /// Width of the raw distribution parameters (means or logits).
    pub fn width(&self) -> usize {
        self.net.output()
    }

    /// log π(a|s) of each row into `logp`, from the raw outputs `out` of the last forward pass.
    /// `actions` is `rows × act_dim` (Gaussian) or `rows` indices stored as `f32`. The same
    /// `f32` formulas as [`crate::nets::Dist::log_prob`].
    pub fn log_prob(&self, p: &[f32], out: &[f32], actions: &[f32], logp: &mut Vec<f32>) {
        let w = self.width();
        logp.clear();
        match &self.log_std {
            Some(ls) => {
                let ls = &p[ls.clone()];
                for (row, a) in out.chunks_exact(w).zip(actions.chunks_exact(w)) {
                    let mut lp = 0.0f32;
                    for ((mu, a), l) in row.iter().zip(a).zip(ls) {
                        let z = (a - mu) / l.exp();
                        lp += z * z * -0.5 - LOG_SQRT_2PI - l;
                    }
                    logp.push(lp);
                }
            }
            None => {
                for (row, a) in out.chunks_exact(w).zip(actions) {
                    logp.push(row[*a as usize] - log_sum_exp(row));
                }
            }
        }
    }

    /// The gradient of Σ_rows `d_logp[r]` · log π(a_r|s_r) with respect to the raw outputs
    /// (into `d_out`, overwritten) and the log-std (added to `g`).
    pub fn log_prob_backward(
        &self,
        p: &[f32],
        out: &[f32],
        actions: &[f32],
        d_logp: &[f32],
        d_out: &mut Vec<f32>,
        g: &mut [f32],
    ) {
        let w = self.width();
        d_out.clear();
        d_out.resize(out.len(), 0.0);
        match &self.log_std {
            Some(lsr) => {
                let ls = &p[lsr.clone()];
                let inv: Vec<f32> = ls.iter().map(|l| 1.0 / l.exp()).collect();
                for (r, (row, a)) in out.chunks_exact(w).zip(actions.chunks_exact(w)).enumerate() {
                    for j in 0..w {
                        let z = (a[j] - row[j]) * inv[j];
                        // ∂/∂μ = z/σ; ∂/∂log σ = z² − 1.
                        d_out[r * w + j] = d_logp[r] * z * inv[j];
                        g[lsr.start + j] += d_logp[r] * (z * z - 1.0);
                    }
                }
            }
            None => {
                for (r, (row, a)) in out.chunks_exact(w).zip(actions).enumerate() {
                    let lse = log_sum_exp(row);
                    for j in 0..w {
                        let pj = (row[j] - lse).exp();
                        let hit = if j == *a as usize { 1.0 } else { 0.0 };
                        d_out[r * w + j] = d_logp[r] * (hit - pj);
                    }
                }
            }
        }
    }

    /// Mean entropy over the rows of `out`, and (when `coef` ≠ 0) adds `coef` × its gradient to
    /// `d_out` and `g`.
    pub fn entropy(
        &self,
        p: &[f32],
        out: &[f32],
        coef: f32,
        d_out: &mut [f32],
        g: &mut [f32],
    ) -> f64 {
        let w = self.width();
        let rows = out.len() / w.max(1);
        match &self.log_std {
            Some(lsr) => {
                if coef != 0.0 {
                    g[lsr.clone()].iter_mut().for_each(|g| *g += coef);
                }
                p[lsr.clone()]
                    .iter()
                    .map(|l| (l + 0.5 + LOG_SQRT_2PI) as f64)
                    .sum()
            }
            None => {
                let mut total = 0.0f64;
                for (r, row) in out.chunks_exact(w).enumerate() {
                    let lse = log_sum_exp(row);
                    let h: f32 = -row.iter().map(|x| (x - lse).exp() * (x - lse)).sum::<f32>();
                    total += h as f64;
                    if coef != 0.0 {
                        // ∂H/∂o_j = −p_j (log p_j + H).
                        let c = coef / rows as f32;
                        for j in 0..w {
                            let l = row[j] - lse;
                            d_out[r * w + j] += -c * l.exp() * (l + h);
                        }
                    }
                }
                total / rows.max(1) as f64
            }
        }
    }

    /// Mean KL(old ‖ π) over the rows, π given by `out` and `p`, old by its raw parameters
    /// `old` and log-std `old_log_std`: the formulas of [`crate::nets::Dist::kl_from`].
    pub fn kl_from(&self, p: &[f32], out: &[f32], old: &[f32], old_log_std: Option<&[f32]>) -> f64 {
        let w = self.width();
        let rows = out.len() / w.max(1);
        let mut total = 0.0f64;
        match (&self.log_std, old_log_std) {
            (Some(lsr), Some(ols)) => {
                let ls = &p[lsr.clone()];
                for (row, old) in out.chunks_exact(w).zip(old.chunks_exact(w)) {
                    let mut kl = 0.0f32;
                    for j in 0..w {
                        let var_n = (2.0 * ls[j]).exp();
                        let var_o = (2.0 * ols[j]).exp();
                        let d = old[j] - row[j];
                        kl += (d * d + var_o) / (2.0 * var_n) + (ls[j] - ols[j]) - 0.5;
                    }
                    total += kl as f64;
                }
            }
            _ => {
                for (row, old) in out.chunks_exact(w).zip(old.chunks_exact(w)) {
                    let (ln, lo) = (log_sum_exp(row), log_sum_exp(old));
                    let kl: f32 = (0..w)
                        .map(|j| {
                            let l_o = old[j] - lo;
                            l_o.exp() * (l_o - (row[j] - ln))
                        })
                        .sum();
                    total += kl as f64;
                }
            }
        }
        total / rows.max(1) as f64
    }
}

fn log_sum_exp(row: &[f32]) -> f32 {
    let max = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    max + row.iter().map(|x| (x - max).exp()).sum::<f32>().ln()
}

/// Samples (or takes the mode of) one action per row of raw distribution parameters `out`
/// (`rows × width`): Gaussian with log-std `log_std`, or categorical over logits when it is
/// `None`. Writes the actions and returns their log-probabilities. The one sampler of the
/// crate: [`Actor::sample`] (candle) and [`Policy::sample`] (flat) both draw through it, so
/// they consume `rng` identically.
pub fn sample_rows(
    out: &[f32],
    width: usize,
    log_std: Option<&[f32]>,
    deterministic: bool,
    rng: &mut ChaCha8Rng,
    actions: &mut Vec<f32>,
) -> Vec<f32> {
    use rand::Rng;
    const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_7;
    actions.clear();
    let mut logp = Vec::with_capacity(out.len() / width.max(1));
    match log_std {
        Some(ls) => {
            for row in out.chunks_exact(width) {
                let mut lp = 0.0f64;
                for (mu, l) in row.iter().zip(ls) {
                    let z = if deterministic { 0.0 } else { randn(rng) };
                    actions.push((*mu as f64 + z * (*l as f64).exp()) as f32);
                    lp += -0.5 * z * z - *l as f64 - LOG_SQRT_2PI;
                }
                logp.push(lp as f32);
            }
        }
        None => {
            let mut exps = vec![0.0f64; width];
            for row in out.chunks_exact(width) {
                let max = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                for (e, x) in exps.iter_mut().zip(row) {
                    *e = ((x - max) as f64).exp();
                }
                let total: f64 = exps.iter().sum();
                let k = if deterministic {
                    (0..row.len())
                        .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                        .unwrap_or(0)
                } else {
                    let mut u = rng.random::<f64>() * total;
                    let mut k = row.len() - 1;
                    for (i, e) in exps.iter().enumerate() {
                        if u < *e {
                            k = i;
                            break;
                        }
                        u -= e;
                    }
                    k
                };
                actions.push(k as f32);
                logp.push((exps[k] / total).ln() as f32);
            }
        }
    }
    logp
}

// ---------------------------------------------------------------------------------------------
// Inference for the collector

/// A plain-`f32` copy of an [`ActorCritic`] for acting and estimating values during a rollout:
/// the weights are copied once (they do not change while an epoch is collected), then every
/// step is a few matrix products into preallocated buffers.
pub struct Policy {
    actor: FlatActor,
    actor_p: Vec<f32>,
    critics: Vec<Dense>,
    critic_p: Vec<f32>,
    tape: Tape,
}

impl Policy {
    pub fn of(ac: &ActorCritic) -> Result<Self> {
        let actor_p = FlatParams::new(ac.actor.vars())?.data;
        let critic_p = FlatParams::new(ac.critic_vars())?.data;
        let mut critics = vec![];
        let mut at = 0;
        for net in std::iter::once(&ac.value).chain(&ac.cost_values) {
            let d = Dense::of(net, at);
            at += d.len();
            critics.push(d);
        }
        Ok(Self {
            actor: FlatActor::of(&ac.actor),
            actor_p,
            critics,
            critic_p,
            tape: Tape::default(),
        })
    }

    /// [`Actor::sample`] on normalised observation rows `obs` (`rows × obs_dim`): the same
    /// draws from `rng`, actions and log-probs equal to float tolerance. Returns the log-probs
    /// and the raw distribution parameters.
    pub fn sample(
        &mut self,
        obs: &[f32],
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> (Vec<f32>, Vec<f32>) {
        let rows = obs.len() / self.actor.net.input().max(1);
        let out = self
            .actor
            .net
            .forward(&self.actor_p, obs, rows, &mut self.tape);
        let log_std = self.actor.log_std.clone().map(|r| &self.actor_p[r]);
        let logp = sample_rows(
            out,
            self.actor.width(),
            log_std,
            deterministic,
            rng,
            actions,
        );
        (logp, out.to_vec())
    }

    /// Values of `obs` rows: the reward critic's (`rows`) and the cost critics'
    /// (`rows × num_costs`).
    pub fn values(&mut self, obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let rows = obs.len() / self.critics[0].input().max(1);
        let nc = self.critics.len() - 1;
        let v = self.critics[0]
            .forward(&self.critic_p, obs, rows, &mut self.tape)
            .to_vec();
        let mut cv = vec![0.0; rows * nc];
        for (c, net) in self.critics[1..].iter().enumerate() {
            let vals = net.forward(&self.critic_p, obs, rows, &mut self.tape);
            for (i, val) in vals.iter().enumerate() {
                cv[i * nc + c] = *val;
            }
        }
        (v, cv)
    }
}

// ---------------------------------------------------------------------------------------------
// Training

/// Reusable row buffers of a minibatch step.
#[derive(Debug, Clone, Default)]
pub struct Rows {
    pub x: Vec<f32>,
    pub out: Vec<f32>,
    pub d_out: Vec<f32>,
    pub a: Vec<f32>,
    pub b: Vec<f32>,
    pub c: Vec<f32>,
    pub logp: Vec<f32>,
}

impl Rows {
    /// `dst ← src[idx]`, rows of `width`.
    pub fn gather(dst: &mut Vec<f32>, src: &[f32], width: usize, idx: &[u32]) {
        dst.clear();
        for &i in idx {
            let i = i as usize;
            dst.extend_from_slice(&src[i * width..(i + 1) * width]);
        }
    }
}

/// An [`ActorCritic`]'s actor and critics in two flat vectors (each with its gradient), their
/// layouts, and the tape and buffers of their passes: what an on-policy update trains on.
/// [`pull_actor`](Self::pull_actor) / [`pull_critics`](Self::pull_critics) before an update,
/// [`push_actor`](Self::push_actor) / [`push_critics`](Self::push_critics) after it.
pub struct FlatNets {
    pub actor: FlatActor,
    /// The reward critic, then one per cost channel, in [`ActorCritic::critic_vars`] order.
    pub critics: Vec<Dense>,
    pub actor_p: FlatParams,
    pub critic_p: FlatParams,
    pub tape: Tape,
    pub rows: Rows,
}

impl FlatNets {
    pub fn of(ac: &ActorCritic) -> Result<Self> {
        let mut critics = vec![];
        let mut at = 0;
        for net in std::iter::once(&ac.value).chain(&ac.cost_values) {
            let d = Dense::of(net, at);
            at += d.len();
            critics.push(d);
        }
        Ok(Self {
            actor: FlatActor::of(&ac.actor),
            critics,
            actor_p: FlatParams::new(ac.actor.vars())?,
            critic_p: FlatParams::new(ac.critic_vars())?,
            tape: Tape::default(),
            rows: Rows::default(),
        })
    }

    pub fn pull_actor(&mut self) -> Result<()> {
        self.actor_p.pull()
    }
    pub fn pull_critics(&mut self) -> Result<()> {
        self.critic_p.pull()
    }
    pub fn push_actor(&self) -> Result<()> {
        self.actor_p.push()
    }
    pub fn push_critics(&self) -> Result<()> {
        self.critic_p.push()
    }

    /// The actor's raw outputs on `obs` rows (`rows × obs_dim`), into `self.rows.out`.
    pub fn actor_forward(&mut self, obs: &[f32]) {
        let rows = obs.len() / self.actor.net.input().max(1);
        let out = self
            .actor
            .net
            .forward(&self.actor_p.data, obs, rows, &mut self.tape);
        self.rows.out.clear();
        self.rows.out.extend_from_slice(out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{matrix, ActionKind, Params};
    use candle_nn::{AdamW, Optimizer};
    use rand::{Rng, SeedableRng};

    fn ulps(a: f32, b: f32) -> u32 {
        let key = |x: f32| {
            let i = x.to_bits() as i32;
            if i < 0 {
                i32::MIN.wrapping_sub(i)
            } else {
                i
            }
        };
        key(a).wrapping_sub(key(b)).unsigned_abs()
    }

    #[test]
    fn tanh_matches_libm() {
        let mut worst = (0u32, 0.0f32);
        let mut x = -10.0f32;
        while x <= 10.0 {
            let want = (x as f64).tanh() as f32;
            let got = tanh(x);
            let u = ulps(got, want);
            if u > worst.0 {
                worst = (u, x);
            }
            // Every 97th float: ~2·10⁷ points, dense where tanh is curved.
            x = f32::from_bits(if x < 0.0 {
                if x.to_bits() <= 0x8000_0000 + 97 {
                    0
                } else {
                    x.to_bits() - 97
                }
            } else {
                x.to_bits() + 97
            });
        }
        eprintln!("tanh: worst {} ulp at {}", worst.0, worst.1);
        assert!(worst.0 <= 3, "{} ulp at {}", worst.0, worst.1);
        for x in [
            0.0f32,
            -0.0,
            1e-30,
            -1e-30,
            1e-8,
            9.5,
            -9.5,
            50.0,
            -1e30,
            f32::INFINITY,
        ] {
            assert!(ulps(tanh(x), (x as f64).tanh() as f32) <= 1, "{x}");
        }
        assert!(tanh(f32::NAN).is_nan());
    }

    fn random(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..n).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect()
    }

    #[test]
    fn matmul_matches_the_naive_product_for_every_shape_class() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut s = vec![];
        for (m, k, n) in [
            (1, 1, 1),
            (4, 3, 8),
            (7, 5, 17),
            (64, 64, 64),
            (3, 64, 2),
            (65, 9, 1),
        ] {
            let (a, b) = (random(m * k, &mut rng), random(k * n, &mut rng));
            let mut c = random(m * n, &mut rng);
            let c0 = c.clone();
            matmul(&a, A::AsIs, &b, &mut c, (m, k, n), true, &mut s);
            // The baseline (SSE2) build of the kernels, whatever this CPU has.
            let mut c3 = c0.clone();
            matmul_acc::<4, 8, false>(&a, A::AsIs, &b, &mut c3, (m, k, n), &mut s);
            for (x, y) in c.iter().zip(&c3) {
                assert!((x - y).abs() < 1e-4, "baseline {m}×{k}×{n}");
            }
            // aᵀ·b from a stored transposed.
            let mut at = vec![0.0; m * k];
            transpose_into(&a, m, k, &mut at);
            let mut c2 = c0.clone();
            matmul(&at, A::Transposed, &b, &mut c2, (m, k, n), true, &mut s);
            for (x, y) in c.iter().zip(&c2) {
                assert!((x - y).abs() < 1e-4, "transposed {m}×{k}×{n}");
            }
            for i in 0..m {
                for j in 0..n {
                    let want = c0[i * n + j] as f64
                        + (0..k)
                            .map(|t| a[i * k + t] as f64 * b[t * n + j] as f64)
                            .sum::<f64>();
                    assert!((c[i * n + j] as f64 - want).abs() < 1e-4, "{m}×{k}×{n}");
                }
            }
        }
    }

    #[test]
    fn fused_adam_matches_candle_adamw_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for wd in [0.0, 0.01] {
            let params = ParamsAdamW {
                lr: 3e-4,
                weight_decay: wd,
                ..Default::default()
            };
            let init = random(37, &mut rng);
            let var = Var::from_tensor(&Tensor::from_slice(&init, 37, &DEVICE).unwrap()).unwrap();
            let mut candle = AdamW::new(vec![var.clone()], params.clone()).unwrap();
            let mut ours = Adam::new(37, params);
            let mut theta = init.clone();
            for step in 0..50 {
                let g: Vec<f32> = random(37, &mut rng).iter().map(|x| x * 3.0).collect();
                // d(Σ gᵢθᵢ)/dθ = g: a candle gradient of exactly g.
                let gt = Tensor::from_slice(&g, 37, &DEVICE).unwrap();
                let loss = var.as_tensor().mul(&gt).unwrap().sum_all().unwrap();
                candle.step(&loss.backward().unwrap()).unwrap();
                ours.step(&mut theta, &g);
                if step == 20 {
                    candle.set_learning_rate(1e-3);
                    ours.set_learning_rate(1e-3);
                }
                let want: Vec<f32> = var.as_tensor().to_vec1().unwrap();
                assert_eq!(theta, want, "weight decay {wd}, step {step}");
            }
        }
    }

    /// A small actor-critic and a batch, for the gradient checks.
    fn setup(kind: ActionKind) -> (ActorCritic, Vec<f32>, Vec<f32>, usize) {
        let ac = ActorCritic::new(5, kind, 2, &[16, 12], -0.3, 3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let rows = 11;
        let obs = random(rows * 5, &mut rng);
        let actions = match kind {
            ActionKind::Continuous { dim } => random(rows * dim, &mut rng),
            ActionKind::Discrete { n } => {
                (0..rows).map(|_| rng.random_range(0..n) as f32).collect()
            }
        };
        (ac, obs, actions, rows)
    }

    #[test]
    fn forward_and_sampling_match_candle() {
        for kind in [
            ActionKind::Continuous { dim: 3 },
            ActionKind::Discrete { n: 4 },
        ] {
            let (ac, obs, _, rows) = setup(kind);
            let x = matrix(&obs, 5).unwrap();
            let mut fast = Policy::of(&ac).unwrap();
            let (mut a1, mut a2) = (vec![], vec![]);
            let (lp1, d1) = ac
                .actor
                .sample(&x, false, &mut ChaCha8Rng::seed_from_u64(4), &mut a1)
                .unwrap();
            let (lp2, d2) = fast.sample(&obs, false, &mut ChaCha8Rng::seed_from_u64(4), &mut a2);
            let close = |x: &[f32], y: &[f32]| {
                assert_eq!(x.len(), y.len());
                for (a, b) in x.iter().zip(y) {
                    assert!((a - b).abs() <= 1e-5 * (1.0 + a.abs()), "{a} vs {b}");
                }
            };
            close(&d1, &d2);
            close(&a1, &a2);
            close(&lp1, &lp2);
            let v: Vec<f32> = ac
                .value
                .forward(&x)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let (v2, cv) = fast.values(&obs);
            close(&v, &v2);
            let c1: Vec<f32> = ac.cost_values[1]
                .forward(&x)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            close(&c1, &(0..rows).map(|i| cv[i * 2 + 1]).collect::<Vec<_>>());
        }
    }

    /// The loss L = Σ_r [c_r · log π(a_r|s_r)] + 0.3·H̄ + Σ_rows,c V_c(s)·u: every path of the
    /// actor's and critics' backward passes.
    fn fast_loss_and_grad(
        actor: &FlatActor,
        critics: &[Dense],
        (ap, cp): (&[f32], &[f32]),
        obs: &[f32],
        actions: &[f32],
        rows: usize,
        (ag, cg): (&mut [f32], &mut [f32]),
    ) -> f64 {
        let mut tape = Tape::default();
        let coefs: Vec<f32> = (0..rows).map(|r| 0.2 + 0.1 * r as f32).collect();
        let out = actor.net.forward(ap, obs, rows, &mut tape).to_vec();
        let mut logp = vec![];
        actor.log_prob(ap, &out, actions, &mut logp);
        let mut loss: f64 = logp.iter().zip(&coefs).map(|(l, c)| (l * c) as f64).sum();
        let mut d_out = vec![];
        actor.log_prob_backward(ap, &out, actions, &coefs, &mut d_out, ag);
        loss += 0.3 * actor.entropy(ap, &out, 0.3, &mut d_out, ag);
        actor.net.backward(ap, obs, &mut tape, &d_out, ag);
        for (c, net) in critics.iter().enumerate() {
            let v = net.forward(cp, obs, rows, &mut tape).to_vec();
            let u: Vec<f32> = (0..rows)
                .map(|r| (r as f32 - 4.0) * (c as f32 + 1.0))
                .collect();
            loss += v.iter().zip(&u).map(|(a, b)| (a * b) as f64).sum::<f64>();
            net.backward(cp, obs, &mut tape, &u, cg);
        }
        loss
    }

    #[test]
    fn gradients_match_candle_autograd_and_finite_differences() {
        for kind in [
            ActionKind::Continuous { dim: 2 },
            ActionKind::Discrete { n: 3 },
        ] {
            let (ac, obs, actions, rows) = setup(kind);
            let actor = FlatActor::of(&ac.actor);
            let mut critics = vec![];
            let mut at = 0;
            for net in std::iter::once(&ac.value).chain(&ac.cost_values) {
                critics.push(Dense::of(net, at));
                at += critics.last().unwrap().len();
            }
            let mut ap = FlatParams::new(ac.actor.vars()).unwrap();
            let mut cp = FlatParams::new(ac.critic_vars()).unwrap();
            let (a0, c0) = (ap.data.clone(), cp.data.clone());
            fast_loss_and_grad(
                &actor,
                &critics,
                (&a0, &c0),
                &obs,
                &actions,
                rows,
                (&mut ap.grad, &mut cp.grad),
            );
            // Candle's autograd on the same loss.
            let x = matrix(&obs, 5).unwrap();
            let dist = ac.actor.dist(&x).unwrap();
            let act_t = if ac.actor.is_discrete() {
                Tensor::new(
                    actions.iter().map(|&a| a as u32).collect::<Vec<_>>(),
                    &DEVICE,
                )
                .unwrap()
            } else {
                matrix(&actions, ac.actor.act_dim).unwrap()
            };
            let coefs: Vec<f32> = (0..rows).map(|r| 0.2 + 0.1 * r as f32).collect();
            let ct = Tensor::new(coefs, &DEVICE).unwrap();
            let mut loss = dist
                .log_prob(&act_t)
                .unwrap()
                .mul(&ct)
                .unwrap()
                .sum_all()
                .unwrap();
            let ent = dist
                .entropy()
                .unwrap()
                .mean_all()
                .unwrap()
                .affine(0.3, 0.0)
                .unwrap();
            loss = loss.add(&ent).unwrap();
            for (c, net) in std::iter::once(&ac.value)
                .chain(&ac.cost_values)
                .enumerate()
            {
                let u: Vec<f32> = (0..rows)
                    .map(|r| (r as f32 - 4.0) * (c as f32 + 1.0))
                    .collect();
                let ut = Tensor::new(u, &DEVICE).unwrap();
                let v = net.forward(&x).unwrap().squeeze(1).unwrap();
                loss = loss.add(&v.mul(&ut).unwrap().sum_all().unwrap()).unwrap();
            }
            let grads = loss.backward().unwrap();
            let flat_grad = |vars: Vec<Var>| -> Vec<f32> {
                vars.iter()
                    .flat_map(|v| {
                        grads
                            .get(v.as_tensor())
                            .unwrap()
                            .flatten_all()
                            .unwrap()
                            .to_vec1::<f32>()
                            .unwrap()
                    })
                    .collect()
            };
            for (ours, theirs) in [
                (&ap.grad, flat_grad(ac.actor.vars())),
                (&cp.grad, flat_grad(ac.critic_vars())),
            ] {
                for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                        "{kind:?} [{i}] {a} vs {b}"
                    );
                }
            }
            // Central finite differences in f64 on a sample of coordinates (the f32 forward
            // limits them to ~1e-3 relative).
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            for _ in 0..40 {
                let on_actor = rng.random::<bool>();
                let len = if on_actor { a0.len() } else { c0.len() };
                let i = rng.random_range(0..len);
                let h = 1e-2f32;
                let eval = |delta: f32| {
                    let (mut a, mut c) = (a0.clone(), c0.clone());
                    if on_actor {
                        a[i] += delta;
                    } else {
                        c[i] += delta;
                    }
                    let (mut ga, mut gc) = (vec![0.0; a.len()], vec![0.0; c.len()]);
                    fast_loss_and_grad(
                        &actor,
                        &critics,
                        (&a, &c),
                        &obs,
                        &actions,
                        rows,
                        (&mut ga, &mut gc),
                    )
                };
                let fd = (eval(h) - eval(-h)) / (2.0 * h as f64);
                let g = if on_actor { ap.grad[i] } else { cp.grad[i] } as f64;
                assert!(
                    (fd - g).abs() <= 2e-2 * (1.0 + g.abs()),
                    "{kind:?} actor {on_actor} [{i}]: fd {fd} vs {g}"
                );
            }
            let _ = Params::new();
        }
    }
}
