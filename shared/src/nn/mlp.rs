//! A multilayer perceptron over one flat `f32` parameter vector.
//!
//! The flat vector is what travels through shared memory and what TRPO's conjugate gradient works
//! on. Layout, per layer `l` (fan-in `i`, fan-out `o`): the weights `W_l` as a row-major `i × o`
//! matrix, then the bias `b_l` (`o`). Hidden layers use the chosen activation, the output is linear.
//! Batches are split into chunks processed in parallel with rayon; each chunk keeps its cached
//! activations so backward and Jacobian-vector products reuse the forward pass.

use super::dense;
use super::gemm::gemm;
use super::rows::{Dense, Rows};
use crate::rng::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Hidden-layer nonlinearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// tanh, for policies and value functions (as in the paper's TRPO).
    Tanh,
    /// ReLU, for representation networks (as in the paper's φ).
    Relu,
}

impl Activation {
    fn apply(self, x: &mut [f32]) {
        match self {
            Activation::Tanh => x.iter_mut().for_each(|v| *v = fast_tanh(*v)),
            Activation::Relu => x.iter_mut().for_each(|v| *v = v.max(0.0)),
        }
    }

    /// Multiplies `d` by the derivative, given the activation's output `y`.
    fn backprop(self, y: &[f32], d: &mut [f32]) {
        match self {
            Activation::Tanh => d.iter_mut().zip(y).for_each(|(d, y)| *d *= 1.0 - y * y),
            Activation::Relu => d.iter_mut().zip(y).for_each(|(d, y)| {
                if *y <= 0.0 {
                    *d = 0.0
                }
            }),
        }
    }

    /// The name used in checkpoint metadata.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
        }
    }
}

/// tanh by a 13/6 odd rational approximation (the coefficients of Eigen's float `ptanh`): a few
/// ulp from libm's `tanh` and several times faster, because it vectorises where the libm call does not.
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let p = ((((((-2.760_768_5e-16 * x2 + 2.000_188e-13) * x2 - 8.604_672e-11) * x2 + 5.122_297e-8) * x2
        + 1.485_722_4e-5)
        * x2
        + 6.372_619_3e-4)
        * x2
        + 4.893_524_6e-3)
        * x;
    let q = ((1.198_258_4e-6 * x2 + 1.185_347e-4) * x2 + 2.268_434_6e-3) * x2 + 4.893_525e-3;
    p / q
}

/// The shape of an MLP: `sizes = [input, hidden…, output]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mlp {
    /// Layer widths, input first, output last.
    pub sizes: Vec<usize>,
    /// Hidden-layer activation.
    pub activation: Activation,
}

/// Most samples per parallel chunk: large enough for GEMM efficiency, small enough to use both cores.
pub const CHUNK: usize = 2500;
/// Fewest samples per chunk: below this, splitting costs more than the second core gains.
const MIN_CHUNK: usize = 64;

/// Rows per chunk for a batch of `rows`: at most [`CHUNK`], but small batches (a value-fit
/// minibatch of 256) are still split across the threads.
fn chunk_rows(rows: usize) -> usize {
    rows.div_ceil(rayon::current_num_threads().max(1)).clamp(MIN_CHUNK, CHUNK)
}

/// Cached activations of one chunk of a batch.
#[derive(Default, Clone)]
struct Chunk {
    rows: usize,
    /// `acts[0]` is the input, `acts[l]` the output of layer `l` (after its activation if hidden).
    acts: Vec<Vec<f32>>,
    /// A layer's weights packed for [`dense::layer`].
    packed: Vec<f32>,
    grad: Vec<f32>,
    d: Vec<f32>,
    d_next: Vec<f32>,
}

/// Batches of at most this many rows skip GEMM in [`Mlp::infer`].
const SMALL_ROWS: usize = 1;

/// Floats per activation buffer of [`Mlp::infer`] (256 KiB: L2-resident).
const INFER_BLOCK_FLOATS: usize = 1 << 16;

/// `z = x · w + b` for `n` rows (`x`: `n × i`, `w`: `i × o`, row-major): on [`dense::layer`] where
/// the CPU runs it, else Z pre-filled with the bias and `Z += X·W` by GEMM (bitwise the same).
#[allow(clippy::too_many_arguments)]
fn affine(
    n: usize,
    i: usize,
    o: usize,
    x: &[f32],
    w: &[f32],
    b: &[f32],
    z: &mut [f32],
    packed: &mut Vec<f32>,
) {
    if dense::available() {
        dense::layer(n, i, o, x, w, b, z, packed);
    } else {
        for row in z.chunks_mut(o) {
            row.copy_from_slice(b);
        }
        gemm(n, i, o, x, false, w, false, z, 1.0);
    }
}

/// The two ping-pong activation buffers of [`Mlp::infer`].
#[derive(Default, Clone)]
pub struct InferScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    /// A layer's weights packed for [`dense::layer`].
    packed: Vec<f32>,
}

/// Reusable buffers for batched passes; sized once, reused without allocation afterwards.
#[derive(Default, Clone)]
pub struct MlpWork {
    chunks: Vec<Chunk>,
    rows: usize,
    chunk_rows: usize,
}

impl Mlp {
    /// A network of the given widths and hidden activation.
    pub fn new(sizes: &[usize], activation: Activation) -> Self {
        assert!(sizes.len() >= 2 && sizes.iter().all(|&s| s > 0), "MLP needs ≥ 2 non-zero widths");
        Self { sizes: sizes.to_vec(), activation }
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// Every width, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    fn layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Offset of layer `l`'s weights in the flat vector; its bias follows the weights.
    fn offset(&self, l: usize) -> usize {
        (0..l).map(|j| (self.sizes[j] + 1) * self.sizes[j + 1]).sum()
    }

    /// Length of the flat parameter vector.
    pub fn num_params(&self) -> usize {
        self.offset(self.layers())
    }

    /// Glorot-uniform weights, zero biases; the output layer is scaled by `out_scale` (a small
    /// value starts a policy near a zero mean, as is common for TRPO).
    pub fn init(&self, rng: &mut Rng, out_scale: f32) -> Vec<f32> {
        let mut p = vec![0.0; self.num_params()];
        for l in 0..self.layers() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let lim = (6.0 / (i + o) as f32).sqrt() * if l + 1 == self.layers() { out_scale } else { 1.0 };
            let off = self.offset(l);
            for w in &mut p[off..off + i * o] {
                *w = rng.range(-lim, lim);
            }
        }
        p
    }

    /// Orthogonal weights, zero biases (Saxe et al. 2014, as stable-baselines3 initialises):
    /// each layer's `i × o` matrix has orthonormal columns (i ≥ o) or rows, times √2 on hidden
    /// layers and `out_gain` on the output layer.
    pub fn init_orthogonal(&self, rng: &mut Rng, out_gain: f32) -> Vec<f32> {
        let mut p = vec![0.0; self.num_params()];
        for l in 0..self.layers() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let gain = if l + 1 == self.layers() { out_gain } else { std::f32::consts::SQRT_2 };
            // min(i, o) orthonormal vectors of length max(i, o), by modified Gram–Schmidt in f64.
            let (k, n) = (i.min(o), i.max(o));
            let mut v: Vec<Vec<f64>> = Vec::with_capacity(k);
            while v.len() < k {
                let mut x: Vec<f64> = (0..n).map(|_| rng.normal() as f64).collect();
                for u in &v {
                    let d: f64 = x.iter().zip(u).map(|(a, b)| a * b).sum();
                    x.iter_mut().zip(u).for_each(|(a, b)| *a -= d * b);
                }
                let norm = x.iter().map(|a| a * a).sum::<f64>().sqrt();
                if norm > 1e-6 {
                    v.push(x.into_iter().map(|a| a / norm).collect());
                }
            }
            let off = self.offset(l);
            for a in 0..i {
                for b in 0..o {
                    let w = if i >= o { v[b][a] } else { v[a][b] };
                    p[off + a * o + b] = gain * w as f32;
                }
            }
        }
        p
    }

    fn prepare(&self, work: &mut MlpWork, rows: usize) {
        let size = chunk_rows(rows);
        work.chunk_rows = size;
        let n_chunks = rows.div_ceil(size).max(1);
        work.chunks.resize_with(n_chunks, Chunk::default);
        work.rows = rows;
        let np = self.num_params();
        for (c, chunk) in work.chunks.iter_mut().enumerate() {
            chunk.rows = rows.saturating_sub(c * size).min(size);
            chunk.acts.resize_with(self.sizes.len(), Vec::new);
            for (l, a) in chunk.acts.iter_mut().enumerate() {
                a.resize(chunk.rows * self.sizes[l], 0.0);
            }
            let widest = *self.sizes.iter().max().unwrap();
            chunk.d.resize(chunk.rows * widest, 0.0);
            chunk.d_next.resize(chunk.rows * widest, 0.0);
            chunk.grad.resize(np, 0.0);
        }
    }

    /// Forward pass of `rows` inputs (row-major `rows × input_dim`) into `out` (`rows × output_dim`),
    /// caching activations in `work` for [`Mlp::backward`] and [`Mlp::jvp`].
    pub fn forward(&self, params: &[f32], x: &[f32], rows: usize, work: &mut MlpWork, out: &mut [f32]) {
        assert_eq!(x.len(), rows * self.input_dim(), "input length");
        self.forward_rows(params, &Dense::new(x, self.input_dim()), work, out);
    }

    /// [`Mlp::forward`] on inputs read from any [`Rows`] source (e.g. in place in shared memory).
    pub fn forward_rows(&self, params: &[f32], x: &dyn Rows, work: &mut MlpWork, out: &mut [f32]) {
        let rows = x.len();
        assert_eq!(params.len(), self.num_params(), "parameter vector length");
        assert_eq!(x.width(), self.input_dim(), "input width");
        assert_eq!(out.len(), rows * self.output_dim(), "output length");
        self.prepare(work, rows);
        let dout = self.output_dim();
        let size = work.chunk_rows;
        work.chunks.par_iter_mut().enumerate().zip(out.par_chunks_mut(size * dout)).for_each(
            |((c, chunk), oc)| {
                x.copy_rows(c * size, &mut chunk.acts[0]);
                for l in 0..self.layers() {
                    let (i, o) = (self.sizes[l], self.sizes[l + 1]);
                    let off = self.offset(l);
                    let (w, b) = (&params[off..off + i * o], &params[off + i * o..off + (i + 1) * o]);
                    let (prev, next) = chunk.acts.split_at_mut(l + 1);
                    let (a, z) = (&prev[l], &mut next[0]);
                    affine(chunk.rows, i, o, a, w, b, z, &mut chunk.packed);
                    if l + 1 < self.layers() {
                        self.activation.apply(z);
                    }
                }
                oc.copy_from_slice(chunk.acts.last().unwrap());
            },
        );
    }

    /// Forward pass on the calling thread only, without caching activations: for serving small
    /// requests with low latency while the rayon pool is busy with a refit. `scratch` is resized
    /// once and reused. Inputs `rows × input_dim`, outputs `rows × output_dim`.
    pub fn infer(&self, params: &[f32], x: &[f32], out: &mut [f32], scratch: &mut InferScratch) {
        let rows = x.len() / self.input_dim();
        assert_eq!(x.len(), rows * self.input_dim(), "input length");
        assert_eq!(out.len(), rows * self.output_dim(), "output length");
        assert_eq!(params.len(), self.num_params(), "parameter vector length");
        let widest = *self.sizes.iter().max().unwrap();
        // Row blocks keep the two activation buffers in cache whatever the batch size.
        let block = (INFER_BLOCK_FLOATS / widest).max(1);
        scratch.a.resize(block * widest, 0.0);
        scratch.b.resize(block * widest, 0.0);
        let (din, dout) = (self.input_dim(), self.output_dim());
        for (xb, ob) in x.chunks(block * din).zip(out.chunks_mut(block * dout)) {
            let n = xb.len() / din;
            scratch.a[..xb.len()].copy_from_slice(xb);
            for l in 0..self.layers() {
                let (i, o) = (self.sizes[l], self.sizes[l + 1]);
                let off = self.offset(l);
                let (w, b) = (&params[off..off + i * o], &params[off + i * o..off + (i + 1) * o]);
                let z = &mut scratch.b[..n * o];
                if n <= SMALL_ROWS {
                    // A kernel call packs W: for a few rows, z = b + a_r W row by row is faster.
                    for (zr, ar) in z.chunks_exact_mut(o).zip(scratch.a[..n * i].chunks_exact(i)) {
                        zr.copy_from_slice(b);
                        for (&x, wr) in ar.iter().zip(w.chunks_exact(o)) {
                            zr.iter_mut().zip(wr).for_each(|(z, w)| *z += x * w);
                        }
                    }
                } else {
                    affine(n, i, o, &scratch.a[..n * i], w, b, z, &mut scratch.packed);
                }
                if l + 1 < self.layers() {
                    self.activation.apply(z);
                }
                std::mem::swap(&mut scratch.a, &mut scratch.b);
            }
            ob.copy_from_slice(&scratch.a[..n * dout]);
        }
    }

    /// Vector-Jacobian product on the cached forward pass: writes `Σ_rows (∂out/∂θ)ᵀ grad_out` into
    /// `grad_params` and, if given, `(∂out/∂x)ᵀ grad_out` per row into `grad_input`.
    pub fn backward(
        &self,
        params: &[f32],
        work: &mut MlpWork,
        grad_out: &[f32],
        grad_params: &mut [f32],
        grad_input: Option<&mut [f32]>,
    ) {
        let (din, dout) = (self.input_dim(), self.output_dim());
        assert_eq!(grad_out.len(), work.rows * dout, "grad_out length");
        assert_eq!(grad_params.len(), self.num_params(), "grad_params length");
        let want_input = grad_input.is_some();
        let mut dummy = Vec::new();
        let gi: &mut [f32] = match grad_input {
            Some(g) => {
                assert_eq!(g.len(), work.rows * din, "grad_input length");
                g
            }
            None => &mut dummy,
        };
        let gi_chunks: Vec<&mut [f32]> =
            if want_input { gi.chunks_mut(work.chunk_rows * din).collect() } else { Vec::new() };
        let mut gi_iter = gi_chunks.into_iter();
        // One job per chunk: its cache, its slice of grad_out, its slice of grad_input (if wanted).
        type Job<'a> = (&'a mut Chunk, &'a [f32], Option<&'a mut [f32]>);
        let mut jobs: Vec<Job> = Vec::new();
        for (chunk, go) in work.chunks.iter_mut().zip(grad_out.chunks(work.chunk_rows * dout)) {
            jobs.push((chunk, go, gi_iter.next()));
        }
        jobs.into_par_iter().for_each(|(chunk, go, gic)| {
            chunk.grad.iter_mut().for_each(|g| *g = 0.0);
            let n = chunk.rows;
            chunk.d[..n * dout].copy_from_slice(go);
            for l in (0..self.layers()).rev() {
                let (i, o) = (self.sizes[l], self.sizes[l + 1]);
                let off = self.offset(l);
                if l + 1 < self.layers() {
                    self.activation.backprop(&chunk.acts[l + 1], &mut chunk.d[..n * o]);
                }
                let d = &chunk.d[..n * o];
                // dW = aᵀ d, db = Σ_rows d.
                gemm(i, n, o, &chunk.acts[l], true, d, false, &mut chunk.grad[off..off + i * o], 0.0);
                let db = &mut chunk.grad[off + i * o..off + (i + 1) * o];
                for row in d.chunks(o) {
                    db.iter_mut().zip(row).for_each(|(g, x)| *g += x);
                }
                if l > 0 || gic.is_some() {
                    let w = &params[off..off + i * o];
                    gemm(n, o, i, d, false, w, true, &mut chunk.d_next[..n * i], 0.0);
                    std::mem::swap(&mut chunk.d, &mut chunk.d_next);
                }
            }
            if let Some(g) = gic {
                g.copy_from_slice(&chunk.d[..n * din]);
            }
        });
        grad_params.copy_from_slice(&work.chunks[0].grad);
        for chunk in &work.chunks[1..] {
            grad_params.iter_mut().zip(&chunk.grad).for_each(|(g, c)| *g += c);
        }
    }

    /// Slow, obviously-correct f64 forward pass of one input with the same flat layout: the
    /// reference that tests check the fast f32 passes against by finite differences.
    pub fn reference_forward_f64(&self, params: &[f64], x: &[f64]) -> Vec<f64> {
        let mut a = x.to_vec();
        for l in 0..self.layers() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let off = self.offset(l);
            let mut z: Vec<f64> = params[off + i * o..off + (i + 1) * o].to_vec();
            for (r, ar) in a.iter().enumerate() {
                for (c, zc) in z.iter_mut().enumerate() {
                    *zc += ar * params[off + r * o + c];
                }
            }
            if l + 1 < self.layers() {
                for v in &mut z {
                    *v = match self.activation {
                        Activation::Tanh => v.tanh(),
                        Activation::Relu => v.max(0.0),
                    };
                }
            }
            a = z;
        }
        a
    }

    /// Forward-mode Jacobian-vector product on the cached forward pass: `out = (∂out/∂θ) v` per row.
    pub fn jvp(&self, params: &[f32], work: &mut MlpWork, v: &[f32], out: &mut [f32]) {
        let dout = self.output_dim();
        assert_eq!(v.len(), self.num_params(), "tangent length");
        assert_eq!(out.len(), work.rows * dout, "jvp output length");
        work.chunks.par_iter_mut().zip(out.par_chunks_mut(work.chunk_rows * dout)).for_each(|(chunk, oc)| {
            let n = chunk.rows;
            // Tangent of the input is zero; t_l = t_{l-1} W + a_{l-1} dW + db, then × act'.
            for l in 0..self.layers() {
                let (i, o) = (self.sizes[l], self.sizes[l + 1]);
                let off = self.offset(l);
                let (w, dw, db) =
                    (&params[off..off + i * o], &v[off..off + i * o], &v[off + i * o..off + (i + 1) * o]);
                let t = &mut chunk.d_next[..n * o];
                for row in t.chunks_mut(o) {
                    row.copy_from_slice(db);
                }
                gemm(n, i, o, &chunk.acts[l], false, dw, false, t, 1.0);
                if l > 0 {
                    gemm(n, i, o, &chunk.d[..n * i], false, w, false, t, 1.0);
                }
                if l + 1 < self.layers() {
                    self.activation.backprop(&chunk.acts[l + 1], t);
                }
                std::mem::swap(&mut chunk.d, &mut chunk.d_next);
            }
            oc.copy_from_slice(&chunk.d[..n * dout]);
        });
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn fast_tanh_is_close_to_libm() {
        let worst = (-100_000..=100_000)
            .map(|i| i as f32 * 1e-4)
            .map(|x| (super::fast_tanh(x) - x.tanh()).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "max error {worst}");
    }
}
