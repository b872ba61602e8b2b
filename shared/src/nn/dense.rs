//! One dense layer `Z = X·W + b` for batched inference, on AVX2 + FMA when the CPU has them.
//!
//! [`crate::nn::gemm`] (`matrixmultiply`) packs both operands on every call and runs an 8×8
//! kernel; for φ's shapes (15 → 128 → 128 → 2) that left ~0.77 of the GEMM peak on one core. This
//! kernel packs only W, once per call, into 16-column panels, reads X in place, and keeps a 6×16
//! tile in twelve accumulators (enough to hide the FMA latency). Each output is summed in `k` order
//! by FMA from zero in blocks of `MATRIXMULTIPLY_KC` terms, each block then added to the running
//! value that starts at the bias: exactly `matrixmultiply`'s arithmetic with C pre-filled with the
//! bias, so the results are bitwise those of the GEMM path (tested), and no learning run changes.

/// `matrixmultiply`'s f32 depth block (`S_KC`): its kernel restarts its accumulators every this
/// many terms and adds them into C.
const MATRIXMULTIPLY_KC: usize = 256;

/// Output columns of a packed panel: two AVX registers.
const PANEL: usize = 16;

/// Rows of a register tile: 6 × 2 accumulators, leaving registers for W and the broadcast.
const TILE_ROWS: usize = 6;

/// Whether this CPU runs the kernel (AVX2 and FMA); otherwise callers use the GEMM path.
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::OnceLock;
        static HAS: OnceLock<bool> = OnceLock::new();
        *HAS.get_or_init(|| is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `z = x · w + bias` for row-major `x` (`n × k`), `w` (`k × m`, as an [`crate::nn::Mlp`] stores a
/// layer) and `z` (`n × m`). `packed` is scratch for W's panels, grown as needed.
///
/// # Panics
/// If [`available`] is false, or a buffer is shorter than its shape.
#[allow(clippy::too_many_arguments)]
pub fn layer(
    n: usize,
    k: usize,
    m: usize,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    z: &mut [f32],
    packed: &mut Vec<f32>,
) {
    assert!(available(), "dense::layer needs AVX2 and FMA");
    assert!(k > 0 && m > 0, "dense::layer: empty layer ({k} × {m})");
    assert!(
        x.len() >= n * k && w.len() >= k * m && bias.len() >= m && z.len() >= n * m,
        "dense::layer: buffers too small"
    );
    let panels = m.div_ceil(PANEL);
    // Each panel: k rows of 16 weights, then 16 biases; columns past m are zero.
    let stride = (k + 1) * PANEL;
    packed.clear();
    packed.resize(panels * stride, 0.0);
    for (p, panel) in packed.chunks_exact_mut(stride).enumerate() {
        let (c0, cols) = (p * PANEL, PANEL.min(m - p * PANEL));
        for (kk, row) in panel.chunks_exact_mut(PANEL).take(k).enumerate() {
            row[..cols].copy_from_slice(&w[kk * m + c0..kk * m + c0 + cols]);
        }
        panel[k * PANEL..k * PANEL + cols].copy_from_slice(&bias[c0..c0 + cols]);
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the CPU has AVX2 and FMA (asserted above); every pointer the tiles form stays within
    // the asserted lengths: rows < n of x and z, panel rows < k + 1, columns < m when stored.
    unsafe {
        for (p, panel) in packed.chunks_exact(stride).enumerate() {
            let (c0, cols) = (p * PANEL, PANEL.min(m - p * PANEL));
            let mut r = 0;
            while r < n {
                let (xp, zp) = (x.as_ptr().add(r * k), z.as_mut_ptr().add(r * m + c0));
                let args = (xp, k, panel.as_ptr(), zp, m, cols);
                match n - r {
                    1 => avx::tile::<1>(args),
                    2 => avx::tile::<2>(args),
                    3 => avx::tile::<3>(args),
                    4 => avx::tile::<4>(args),
                    5 => avx::tile::<5>(args),
                    _ => avx::tile::<TILE_ROWS>(args),
                }
                r += TILE_ROWS;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{MATRIXMULTIPLY_KC, PANEL};
    use std::arch::x86_64::*;

    /// X rows (pointer, depth k), a packed panel, Z's first element of the tile, Z's row stride,
    /// the panel's valid columns.
    pub type TileArgs = (*const f32, usize, *const f32, *mut f32, usize, usize);

    /// `R` rows of Z's 16 columns of one panel.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn tile<const R: usize>((x, k, panel, z, ldz, cols): TileArgs) {
        let bias = panel.add(k * PANEL);
        let mut out = [[_mm256_loadu_ps(bias), _mm256_loadu_ps(bias.add(8))]; R];
        let mut k0 = 0;
        while k0 < k {
            let k1 = (k0 + MATRIXMULTIPLY_KC).min(k);
            let mut acc = [[_mm256_setzero_ps(); 2]; R];
            for kk in k0..k1 {
                let w0 = _mm256_loadu_ps(panel.add(kk * PANEL));
                let w1 = _mm256_loadu_ps(panel.add(kk * PANEL + 8));
                for (r, a) in acc.iter_mut().enumerate() {
                    let xv = _mm256_broadcast_ss(&*x.add(r * k + kk));
                    a[0] = _mm256_fmadd_ps(xv, w0, a[0]);
                    a[1] = _mm256_fmadd_ps(xv, w1, a[1]);
                }
            }
            for (o, a) in out.iter_mut().zip(&acc) {
                o[0] = _mm256_add_ps(a[0], o[0]);
                o[1] = _mm256_add_ps(a[1], o[1]);
            }
            k0 = k1;
        }
        for (r, o) in out.iter().enumerate() {
            let zr = z.add(r * ldz);
            if cols == PANEL {
                _mm256_storeu_ps(zr, o[0]);
                _mm256_storeu_ps(zr.add(8), o[1]);
            } else {
                let mut row = [0.0f32; PANEL];
                _mm256_storeu_ps(row.as_mut_ptr(), o[0]);
                _mm256_storeu_ps(row.as_mut_ptr().add(8), o[1]);
                std::ptr::copy_nonoverlapping(row.as_ptr(), zr, cols);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::gemm::gemm;
    use crate::rng::Rng;

    /// The GEMM path as `Mlp::infer` runs it: Z pre-filled with the bias, then `Z += X·W`.
    fn by_gemm(n: usize, k: usize, m: usize, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let mut z: Vec<f32> = (0..n).flat_map(|_| b.iter().copied()).collect();
        gemm(n, k, m, x, false, w, false, &mut z, 1.0);
        z
    }

    #[test]
    fn layers_are_bitwise_those_of_the_gemm_path() {
        if !available() {
            eprintln!("no AVX2 + FMA here: the GEMM path is the only one");
            return;
        }
        let mut rng = Rng::new(3);
        let mut packed = Vec::new();
        // Remainder rows and columns, a depth past matrixmultiply's block, φ's and a policy's shapes.
        for &(n, k, m) in
            &[(1, 1, 1), (5, 3, 17), (7, 15, 128), (13, 128, 2), (64, 300, 33), (512, 128, 128), (6, 600, 16)]
        {
            let x: Vec<f32> = (0..n * k).map(|_| rng.range(-2.0, 2.0)).collect();
            let w: Vec<f32> = (0..k * m).map(|_| rng.range(-1.0, 1.0)).collect();
            let b: Vec<f32> = (0..m).map(|_| rng.range(-1.0, 1.0)).collect();
            let mut z = vec![f32::NAN; n * m];
            layer(n, k, m, &x, &w, &b, &mut z, &mut packed);
            let want = by_gemm(n, k, m, &x, &w, &b);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&z), bits(&want), "{n}×{k} · {k}×{m}");
        }
    }
}
