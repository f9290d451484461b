//! Eq. 8 of Rogers et al. (2014): the relative standard deviation of a composition.

/// Eq. 8: `RSD = σ / C̄` of `values`, with the sample standard deviation (`N − 1`).
/// `None` for fewer than two values or a mean `≤ 0`. One pass (Welford's update), so it
/// is accurate for values close to their mean and allocates nothing.
pub fn rsd(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (mut n, mut mean, mut m2) = (0usize, 0.0, 0.0);
    for v in values {
        n += 1;
        let d = v - mean;
        mean += d / n as f64;
        m2 += d * (v - mean);
    }
    if n < 2 || mean <= 0.0 {
        return None;
    }
    Some((m2.max(0.0) / (n as f64 - 1.0)).sqrt() / mean)
}

/// Cells holding more particles than this enter the Eq. 8 RSD (the default of datasets,
/// ROMs and scenarios: one constant, one type).
pub const DEFAULT_RSD_MIN_PARTICLES: u32 = 30;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rsd_is_the_sample_cv() {
        // values 1, 2, 3: mean 2, sample sd 1.
        let r = rsd([1.0, 2.0, 3.0]).unwrap();
        assert!((r - 0.5).abs() < 1e-15);
        assert!(rsd([1.0]).is_none());
        assert!(rsd([0.0, 0.0]).is_none());
        // Welford stays exact near a large mean: 1e8 + {1, 2, 3}.
        let r = rsd([1e8 + 1.0, 1e8 + 2.0, 1e8 + 3.0]).unwrap();
        assert!((r * (1e8 + 2.0) - 1.0).abs() < 1e-7);
    }
}
