//! Small numerical kernels that the ROM and the PBM both run in their inner loops.

/// `Σ a_i b_i` over the common length, with four independent accumulators: the compiler
/// can vectorise it, where a single running sum is bound by the latency of one addition
/// after another. The summation order differs from a left-to-right sum, so results may
/// differ from one in the last bits.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let m = a.len().min(b.len());
    let (a, b) = (&a[..m], &b[..m]);
    let mut acc = [0.0; 4];
    let (ca, ra) = a.split_at(m - m % 4);
    let (cb, rb) = b.split_at(ca.len());
    for (x, y) in ca.chunks_exact(4).zip(cb.chunks_exact(4)) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::dot;

    #[test]
    fn dot_of_integers_is_exact_for_every_tail_length() {
        for n in 0..11 {
            let a: Vec<f64> = (0..n).map(|i| i as f64).collect();
            let b: Vec<f64> = (0..n).map(|i| (2 * i + 1) as f64).collect();
            // Σ i (2i + 1) = n(n−1)(2n−1)/3 + n(n−1)/2.
            let n = n as f64;
            let exact = n * (n - 1.0) * (2.0 * n - 1.0) / 3.0 + n * (n - 1.0) / 2.0;
            assert_eq!(dot(&a, &b).to_bits(), exact.to_bits(), "n = {n}");
        }
        assert_eq!(dot(&[1.0, 2.0, 3.0], &[1.0]).to_bits(), 1.0f64.to_bits());
    }
}
