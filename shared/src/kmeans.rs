//! k-means clustering of points in φ-space: for the paper's hierarchical RL over clusters of the
//! latent space (the actors assign states to clusters) and for figure 4's room purity.
//!
//! Deterministic for a given [`Rng`]: k-means++ seeding, Lloyd iterations until no assignment
//! changes (or [`MAX_ITERATIONS`]), the best of several restarts by inertia.

use crate::rng::Rng;

/// Lloyd iterations per restart at most; a restart that has not settled by then keeps its last
/// assignment (k-means on a few thousand points settles in tens).
pub const MAX_ITERATIONS: usize = 300;

/// A clustering: `k` centroids and the cluster of every point it was fitted on.
#[derive(Debug, Clone, PartialEq)]
pub struct KMeans {
    /// Point dimension.
    pub dim: usize,
    /// Centroids, `k × dim`.
    pub centroids: Vec<f32>,
    /// The cluster of each fitted point.
    pub labels: Vec<usize>,
    /// Sum of squared distances of the points to their centroids.
    pub inertia: f32,
}

impl KMeans {
    /// Number of clusters.
    pub fn k(&self) -> usize {
        self.centroids.len() / self.dim
    }

    /// The cluster whose centroid is nearest to `point` (ties: the lower index).
    pub fn assign(&self, point: &[f32]) -> usize {
        assert_eq!(point.len(), self.dim, "a point of dimension {}", self.dim);
        nearest(&self.centroids, self.dim, point).0
    }
}

fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The nearest centroid of `point` and its squared distance.
fn nearest(centroids: &[f32], dim: usize, point: &[f32]) -> (usize, f32) {
    let mut best = (0, f32::INFINITY);
    for (c, centroid) in centroids.chunks_exact(dim).enumerate() {
        let d = sq_dist(centroid, point);
        if d < best.1 {
            best = (c, d);
        }
    }
    best
}

/// Clusters `points` (`n × dim`, row-major) into `k` clusters: `restarts` runs of k-means++
/// seeding and Lloyd iterations, keeping the lowest inertia (the first on a tie). Panics on
/// `dim == 0`, a length that is not rows of `dim`, `k == 0`, fewer than `k` points, no restarts
/// or a non-finite coordinate.
pub fn kmeans(points: &[f32], dim: usize, k: usize, restarts: usize, rng: &mut Rng) -> KMeans {
    assert!(dim > 0, "k-means needs points of dimension ≥ 1");
    assert!(points.len().is_multiple_of(dim), "{} values are not points of dimension {dim}", points.len());
    let n = points.len() / dim;
    assert!(k > 0 && k <= n, "k-means of {n} points into {k} clusters");
    assert!(restarts > 0, "k-means needs at least one restart");
    assert!(points.iter().all(|x| x.is_finite()), "k-means of a non-finite point");
    let mut best: Option<KMeans> = None;
    for _ in 0..restarts {
        let run = lloyd(points, dim, seed_plus_plus(points, dim, k, rng));
        if best.as_ref().is_none_or(|b| run.inertia < b.inertia) {
            best = Some(run);
        }
    }
    best.expect("at least one restart")
}

/// k-means++ seeding: the first centroid a uniform point, each next one a point drawn with
/// probability ∝ its squared distance to the nearest centroid so far (uniform when every point
/// sits on a centroid already).
fn seed_plus_plus(points: &[f32], dim: usize, k: usize, rng: &mut Rng) -> Vec<f32> {
    let n = points.len() / dim;
    let row = |i: usize| &points[i * dim..(i + 1) * dim];
    let mut centroids = row(rng.below(n)).to_vec();
    let mut d2: Vec<f64> = (0..n).map(|i| sq_dist(row(i), &centroids) as f64).collect();
    while centroids.len() < k * dim {
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 {
            let mut u = rng.uniform() * total;
            // The last point with weight catches rounding at the end of the cumulative sum.
            let last = d2.iter().rposition(|&w| w > 0.0).unwrap_or(n - 1);
            (0..n)
                .find(|&i| {
                    u -= d2[i];
                    u < 0.0 && d2[i] > 0.0
                })
                .unwrap_or(last)
        } else {
            rng.below(n)
        };
        let c = row(pick).to_vec();
        d2.iter_mut().enumerate().for_each(|(i, w)| *w = w.min(sq_dist(row(i), &c) as f64));
        centroids.extend(c);
    }
    centroids
}

/// Lloyd iterations from `centroids` until no assignment changes or [`MAX_ITERATIONS`]. An
/// emptied cluster moves to the point farthest from its centroid, so every cluster keeps points.
fn lloyd(points: &[f32], dim: usize, mut centroids: Vec<f32>) -> KMeans {
    let (n, k) = (points.len() / dim, centroids.len() / dim);
    let mut labels = vec![usize::MAX; n];
    let mut dists = vec![0.0f32; n];
    for _ in 0..MAX_ITERATIONS {
        let mut changed = false;
        for (i, p) in points.chunks_exact(dim).enumerate() {
            let (c, d) = nearest(&centroids, dim, p);
            changed |= labels[i] != c;
            (labels[i], dists[i]) = (c, d);
        }
        if !changed {
            break;
        }
        let mut sums = vec![0.0f64; k * dim];
        let mut counts = vec![0usize; k];
        for (p, &c) in points.chunks_exact(dim).zip(&labels) {
            counts[c] += 1;
            sums[c * dim..(c + 1) * dim].iter_mut().zip(p).for_each(|(s, x)| *s += *x as f64);
        }
        for c in 0..k {
            if counts[c] == 0 {
                let far = (0..n).max_by(|&a, &b| dists[a].total_cmp(&dists[b]).then(b.cmp(&a))).unwrap_or(0);
                centroids[c * dim..(c + 1) * dim].copy_from_slice(&points[far * dim..(far + 1) * dim]);
                // Not the farthest point again for the next empty cluster.
                dists[far] = 0.0;
            } else {
                let m = counts[c] as f64;
                centroids[c * dim..(c + 1) * dim]
                    .iter_mut()
                    .zip(&sums[c * dim..(c + 1) * dim])
                    .for_each(|(x, s)| *x = (s / m) as f32);
            }
        }
    }
    // The inertia of the final assignment to the final centroids.
    let mut inertia = 0.0f64;
    for (i, p) in points.chunks_exact(dim).enumerate() {
        let (c, d) = nearest(&centroids, dim, p);
        labels[i] = c;
        inertia += d as f64;
    }
    KMeans { dim, centroids, labels, inertia: inertia as f32 }
}

/// Purity of a clustering against true classes: the fraction of points whose cluster's majority
/// class is their own class. 1 when every cluster holds one class; about the largest class's
/// share for a labelling unrelated to the classes. `labels` are in `0..k`, `truth` in
/// `0..classes`; NaN for no points.
pub fn purity(labels: &[usize], truth: &[usize], k: usize, classes: usize) -> f32 {
    assert_eq!(labels.len(), truth.len(), "a cluster and a class for every point");
    if labels.is_empty() {
        return f32::NAN;
    }
    let mut counts = vec![0usize; k * classes];
    for (&l, &t) in labels.iter().zip(truth) {
        assert!(l < k && t < classes, "cluster {l} of {k} or class {t} of {classes} out of range");
        counts[l * classes + t] += 1;
    }
    let majority: usize = counts.chunks_exact(classes).map(|c| c.iter().copied().max().unwrap_or(0)).sum();
    majority as f32 / labels.len() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `per` points around each of the four corners (±1, ±1), spread `s`, and their corner.
    fn blobs(per: usize, s: f32, rng: &mut Rng) -> (Vec<f32>, Vec<usize>) {
        let corners = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)];
        let (mut points, mut truth) = (vec![], vec![]);
        for _ in 0..per {
            for (c, (x, y)) in corners.iter().enumerate() {
                points.extend([x + s * rng.normal(), y + s * rng.normal()]);
                truth.push(c);
            }
        }
        (points, truth)
    }

    #[test]
    fn separable_blobs_are_recovered() {
        let mut rng = Rng::new(3);
        let (points, truth) = blobs(50, 0.1, &mut rng);
        let km = kmeans(&points, 2, 4, 5, &mut rng);
        assert_eq!(km.k(), 4);
        assert_eq!(purity(&km.labels, &truth, 4, 4), 1.0);
        // Each centroid sits on its corner, and assign() agrees with the fitted labels.
        for (i, p) in points.chunks_exact(2).enumerate() {
            assert_eq!(km.assign(p), km.labels[i]);
        }
        for c in km.centroids.chunks_exact(2) {
            assert!((c[0].abs() - 1.0).abs() < 0.05 && (c[1].abs() - 1.0).abs() < 0.05, "{c:?}");
        }
        assert!(km.inertia < 200.0 * 2.0 * 0.1 * 0.1 * 1.5, "inertia {}", km.inertia);
    }

    #[test]
    fn a_labelling_unrelated_to_the_classes_has_low_purity() {
        let mut rng = Rng::new(4);
        let truth: Vec<usize> = (0..2000).map(|i| i % 4).collect();
        let labels: Vec<usize> = (0..2000).map(|_| rng.below(4)).collect();
        let p = purity(&labels, &truth, 4, 4);
        assert!(p > 0.25 && p < 0.32, "{p}");
        assert!(purity(&[], &[], 4, 4).is_nan());
        // Two clusters for four classes: at most half the points can be in their cluster's class.
        assert_eq!(purity(&[0, 0, 1, 1], &[0, 1, 2, 3], 2, 4), 0.5);
    }

    #[test]
    fn the_same_seed_gives_the_same_clustering() {
        let (points, _) = blobs(40, 0.6, &mut Rng::new(5));
        let a = kmeans(&points, 2, 5, 3, &mut Rng::new(9));
        let b = kmeans(&points, 2, 5, 3, &mut Rng::new(9));
        assert_eq!(a, b);
        // More restarts never end worse: the same stream makes the first three runs again.
        let more = kmeans(&points, 2, 5, 8, &mut Rng::new(9));
        assert!(more.inertia <= a.inertia);
    }

    #[test]
    fn fewer_distinct_points_than_clusters_still_cluster() {
        let points = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0];
        let km = kmeans(&points, 2, 3, 2, &mut Rng::new(1));
        assert_eq!((km.k(), km.inertia), (3, 0.0));
        assert_eq!(km.labels[0], km.labels[1]);
        assert_ne!(km.labels[0], km.labels[2]);
    }

    #[test]
    #[should_panic(expected = "not points of dimension 2")]
    fn a_ragged_point_array_is_refused() {
        kmeans(&[0.0, 1.0, 2.0], 2, 1, 1, &mut Rng::new(1));
    }

    #[test]
    #[should_panic(expected = "3 points into 4 clusters")]
    fn more_clusters_than_points_is_refused() {
        kmeans(&[0.0; 6], 2, 4, 1, &mut Rng::new(1));
    }
}
