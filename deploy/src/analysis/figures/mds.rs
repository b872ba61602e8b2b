//! Classical (Torgerson) MDS into the plane. For Euclidean distances between latent points it is
//! exactly PCA of the centred points (the top eigenvectors of B = −½ J D² J are the centred
//! points' top left singular vectors scaled by their singular values), so it is computed by one
//! SVD of the centred `m × k` points with nalgebra, which also gives the axes to project other
//! points (a wall's image) into the same plane.

use nalgebra::DMatrix;

/// A linear map of `k`-D points onto a plane: subtract `mean`, project on two orthonormal axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Projection {
    mean: Vec<f64>,
    axes: [Vec<f64>; 2],
}

impl Projection {
    /// The plane of the first two coordinates (the second axis is zero for 1-D points).
    pub fn coordinates(k: usize) -> Self {
        let unit = |c: usize| (0..k).map(|i| (i == c) as u8 as f64).collect();
        Self { mean: vec![0.0; k], axes: [unit(0), unit(1)] }
    }

    /// The plane of the top two principal axes of the rows of `z` (`m × k`): the classical MDS
    /// plane of those points. Each axis's sign makes its largest component positive, so the
    /// picture does not flip between runs of the same data.
    pub fn fit(z: &[f32], k: usize) -> Self {
        let m = z.len() / k.max(1);
        let mut mean = vec![0.0; k];
        for row in z.chunks_exact(k) {
            mean.iter_mut().zip(row).for_each(|(a, &v)| *a += v as f64 / m as f64);
        }
        let centred = DMatrix::from_fn(m, k, |i, j| z[i * k + j] as f64 - mean[j]);
        let v_t = centred.svd(false, true).v_t.expect("V was asked for");
        let axis = |c: usize| -> Vec<f64> {
            if c >= v_t.nrows() {
                return vec![0.0; k];
            }
            let a: Vec<f64> = v_t.row(c).iter().copied().collect();
            let big = a.iter().copied().fold(0.0f64, |b, v| if v.abs() > b.abs() { v } else { b });
            a.into_iter().map(|v| if big < 0.0 { -v } else { v }).collect()
        };
        Self { mean, axes: [axis(0), axis(1)] }
    }

    /// The coordinates themselves for 2-D points (a 2-D latent's own axes mean something), the
    /// principal plane otherwise.
    pub fn for_drawing(z: &[f32], k: usize) -> Self {
        if k == 2 {
            Self::coordinates(2)
        } else {
            Self::fit(z, k)
        }
    }

    /// The rows of `z` (`n × k`) in this plane.
    pub fn apply(&self, z: &[f32]) -> Vec<(f64, f64)> {
        let k = self.mean.len();
        let on = |row: &[f32], axis: &[f64]| -> f64 {
            row.iter().zip(&self.mean).zip(axis).map(|((&v, m), a)| (v as f64 - m) * a).sum()
        };
        z.chunks_exact(k.max(1)).map(|row| (on(row, &self.axes[0]), on(row, &self.axes[1]))).collect()
    }
}

/// Classical MDS of the rows of `z` (`m × k`) into the plane.
pub fn classical_mds(z: &[f32], k: usize) -> Vec<(f64, f64)> {
    Projection::fit(z, k).apply(z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::rng::Rng;

    fn dist(a: &[f32]) -> impl Fn(usize, usize) -> f64 + '_ {
        move |i, j| (0..4).map(|c| ((a[i * 4 + c] - a[j * 4 + c]) as f64).powi(2)).sum::<f64>().sqrt()
    }

    #[test]
    fn mds_of_planar_points_keeps_their_distances() {
        let mut rng = Rng::new(4);
        // Points on a plane embedded in 4-D (rotated): MDS must recover all pairwise distances.
        let m = 40;
        let mut z = vec![0.0; m * 4];
        for i in 0..m {
            let (a, b) = (rng.range(-3.0, 3.0), rng.range(-1.0, 1.0));
            z[i * 4..(i + 1) * 4].copy_from_slice(&[a + b, a - b, 0.5 * a, 2.0 * b]);
        }
        let y = classical_mds(&z, 4);
        let d4 = dist(&z);
        for i in 0..m {
            for j in 0..m {
                let d2 = (y[i].0 - y[j].0).hypot(y[i].1 - y[j].1);
                assert!(
                    (d4(i, j) - d2).abs() < 1e-4 * (1.0 + d4(i, j)),
                    "pair {i},{j}: {} vs {d2}",
                    d4(i, j)
                );
            }
        }
    }

    #[test]
    fn two_dimensional_points_are_drawn_in_their_own_coordinates() {
        let z = [1.0, 2.0, -3.0, 0.5];
        assert_eq!(Projection::for_drawing(&z, 2).apply(&z), vec![(1.0, 2.0), (-3.0, 0.5)]);
        assert_eq!(Projection::coordinates(1).apply(&[4.0]), vec![(4.0, 0.0)]);
    }
}
