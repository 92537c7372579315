//! The one percentile of the crate, for latency figures and voxel hit counts.

/// The `p`-th percentile (0..=100) of `sorted` (ascending), interpolated linearly between the
/// two nearest ranks (numpy's default); 0 when empty. An exact rank is returned as it is, so an
/// infinite value there stays infinite (interpolating would give inf * 0 = NaN).
pub fn percentile<T: Copy + Into<f64>>(sorted: &[T], p: f64) -> f64 {
    let Some(last) = sorted.len().checked_sub(1) else {
        return 0.0;
    };
    let rank = p.clamp(0.0, 100.0) / 100.0 * last as f64;
    let (lo, hi) = (rank.floor() as usize, rank.ceil() as usize);
    if lo == hi {
        return sorted[lo].into();
    }
    let frac = rank - lo as f64;
    sorted[lo].into() * (1.0 - frac) + sorted[hi].into() * frac
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_between_ranks_and_hit_the_ends() {
        let sorted = [1.0f64, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&sorted, 50.0), 3.0);
        assert_eq!(percentile(&sorted, 0.0), 1.0);
        assert_eq!(percentile(&sorted, 100.0), 5.0);
        assert!((percentile(&sorted, 99.0) - 4.96).abs() < 1e-12);
        assert_eq!(percentile(&[7u32], 95.0), 7.0);
        assert_eq!(percentile::<f32>(&[], 50.0), 0.0);
        let ratios = [1.0f64, 2.0, f64::INFINITY];
        assert_eq!(percentile(&ratios, 50.0), 2.0);
        assert_eq!(percentile(&ratios, 100.0), f64::INFINITY);
        assert_eq!(percentile(&ratios, 75.0), f64::INFINITY);
    }
}
