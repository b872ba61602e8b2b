//! Per-column moments of a row-major table, for standardising a network's inputs and targets
//! with the statistics of the data it is fitted on.

/// Per-column mean and population variance of `rows` (`width` values a row), in f64; a column
/// of an empty table has mean 0 and variance 0.
pub fn column_moments(rows: &[f32], width: usize) -> (Vec<f64>, Vec<f64>) {
    let n = (rows.len() / width.max(1)).max(1) as f64;
    let mut sum = vec![0.0f64; width];
    let mut sq = vec![0.0f64; width];
    for row in rows.chunks_exact(width) {
        for (j, &x) in row.iter().enumerate() {
            sum[j] += x as f64;
            sq[j] += (x as f64) * (x as f64);
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let var = sq.iter().zip(&mean).map(|(q, m)| (q / n - m * m).max(0.0)).collect();
    (mean, var)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_are_per_column() {
        let (mean, var) = column_moments(&[1.0, 10.0, 3.0, 10.0], 2);
        assert_eq!(mean, vec![2.0, 10.0]);
        assert_eq!(var, vec![1.0, 0.0]);
        assert_eq!(column_moments(&[], 3), (vec![0.0; 3], vec![0.0; 3]));
    }
}
