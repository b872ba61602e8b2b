//! Conjugate gradient for `H x = b` with `H` symmetric positive definite, given only `v ↦ H v`.

/// Runs at most `iters` CG iterations from x = 0, stopping when the squared residual drops below
/// `tol`. `hvp(v, out)` writes `H v` into `out`. Returns `(x, r)` with the residual r = b − H x
/// (CG's recursive one), so `xᵀ H x = xᵀ b − xᵀ r` costs no further product.
pub fn conjugate_gradient(
    mut hvp: impl FnMut(&[f32], &mut [f32]),
    b: &[f32],
    iters: usize,
    tol: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = b.len();
    let mut x = vec![0.0; n];
    let mut r = b.to_vec();
    let mut p = b.to_vec();
    let mut hp = vec![0.0; n];
    let mut rr: f32 = dot(&r, &r);
    for _ in 0..iters {
        if rr < tol {
            break;
        }
        hvp(&p, &mut hp);
        let alpha = rr / dot(&p, &hp).max(1e-30);
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * hp[i];
        }
        let rr_new = dot(&r, &r);
        let beta = rr_new / rr;
        for i in 0..n {
            p[i] = r[i] + beta * p[i];
        }
        rr = rr_new;
    }
    (x, r)
}

/// Dot product accumulated in f64 (CG is sensitive to rounding in long sums).
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum::<f64>() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_known_spd_system() {
        // H = Aᵀ A + I for a fixed A: SPD, condition number moderate.
        let n = 6;
        let a: Vec<f32> = (0..n * n).map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0).collect();
        let mut h = vec![0.0f32; n * n];
        for i in 0..n {
            for j in 0..n {
                h[i * n + j] =
                    (0..n).map(|k| a[k * n + i] * a[k * n + j]).sum::<f32>() + if i == j { 1.0 } else { 0.0 };
            }
        }
        let x_true: Vec<f32> = (0..n).map(|i| i as f32 - 2.5).collect();
        let b: Vec<f32> = (0..n).map(|i| (0..n).map(|j| h[i * n + j] * x_true[j]).sum()).collect();
        let hv = |v: &[f32], out: &mut [f32]| {
            for i in 0..n {
                out[i] = (0..n).map(|j| h[i * n + j] * v[j]).sum();
            }
        };
        let (x, r) = conjugate_gradient(hv, &b, 50, 1e-12);
        for (xi, ti) in x.iter().zip(&x_true) {
            assert!((xi - ti).abs() < 1e-3, "{x:?} vs {x_true:?}");
        }
        // The quadratic form from the residual equals the one from an explicit product, also
        // when CG stops early.
        let (x3, r3) = conjugate_gradient(hv, &b, 3, 0.0);
        for (x, r) in [(&x, &r), (&x3, &r3)] {
            let mut hx = vec![0.0; n];
            hv(x, &mut hx);
            let (direct, cheap) = (dot(x, &hx), dot(x, &b) - dot(x, r));
            assert!((direct - cheap).abs() < 1e-3 * direct.abs(), "{direct} vs {cheap}");
        }
    }
}
