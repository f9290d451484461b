//! Small numerical kernels that the ROM and the PBM both run in their inner loops.

/// `Σ a_i b_i` over the common length, with four independent accumulators: the compiler
/// can vectorise it, where a single running sum is bound by the latency of one addition
/// after another. The summation order differs from a left-to-right sum, so results may
/// differ from one in the last bits.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    dot_by::<false>(a, b)
}

/// [`dot`], its products and additions fused (one rounding a term) when `FUSED`: for the
/// body of [`with_fma`], where a fused multiply-add is one instruction.
#[inline(always)]
pub fn dot_by<const FUSED: bool>(a: &[f64], b: &[f64]) -> f64 {
    let m = a.len().min(b.len());
    let (a, b) = (&a[..m], &b[..m]);
    let mut acc = [0.0; 4];
    let (ca, ra) = a.split_at(m - m % 4);
    let (cb, rb) = b.split_at(ca.len());
    for (x, y) in ca.chunks_exact(4).zip(cb.chunks_exact(4)) {
        for k in 0..4 {
            acc[k] = madd::<FUSED>(x[k], y[k], acc[k]);
        }
    }
    let tail = if FUSED {
        ra.iter().zip(rb).fold(0.0, |t, (x, y)| x.mul_add(*y, t))
    } else {
        ra.iter().zip(rb).map(|(x, y)| x * y).sum()
    };
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `y + a b`, fused (one rounding) when `FUSED`.
#[inline(always)]
pub fn madd<const FUSED: bool>(a: f64, b: f64, y: f64) -> f64 {
    if FUSED {
        a.mul_add(b, y)
    } else {
        y + a * b
    }
}

/// `f(true)` compiled for AVX2 and FMA where the processor has them (x86-64, detected at run
/// time by `pulp`, faer's SIMD layer), `f(false)` otherwise. `f` takes whether to fuse
/// ([`madd`], [`dot_by`]): a fused multiply-add is one instruction there and a call to the
/// software `fma` elsewhere. Results of the two differ in the last bits (one rounding a
/// term instead of two), so a processor with FMA does not reproduce one without it bit for
/// bit. `f` and what it calls should be `#[inline(always)]`, so that they are compiled
/// inside the function that has the features enabled.
#[inline(always)]
pub fn with_fma<R>(f: impl FnOnce(bool) -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        return simd.vectorize(
            #[inline(always)]
            move || f(true),
        );
    }
    f(false)
}

#[cfg(test)]
mod tests {
    use super::{dot, dot_by, madd, with_fma};

    #[test]
    fn dot_of_integers_is_exact_for_every_tail_length() {
        for n in 0..11 {
            let a: Vec<f64> = (0..n).map(|i| i as f64).collect();
            let b: Vec<f64> = (0..n).map(|i| (2 * i + 1) as f64).collect();
            // Σ i (2i + 1) = n(n−1)(2n−1)/3 + n(n−1)/2.
            let n = n as f64;
            let exact = n * (n - 1.0) * (2.0 * n - 1.0) / 3.0 + n * (n - 1.0) / 2.0;
            assert_eq!(dot(&a, &b).to_bits(), exact.to_bits(), "n = {n}");
            // Fused, in software and through the dispatch: the same exact sum.
            assert_eq!(dot_by::<true>(&a, &b).to_bits(), exact.to_bits(), "n = {n}");
            let d = with_fma(|f| {
                if f {
                    dot_by::<true>(&a, &b)
                } else {
                    dot(&a, &b)
                }
            });
            assert_eq!(d.to_bits(), exact.to_bits(), "n = {n}");
        }
        assert_eq!(dot(&[1.0, 2.0, 3.0], &[1.0]).to_bits(), 1.0f64.to_bits());
        // One rounding instead of two: (1 + 2⁻³⁰)(1 − 2⁻³⁰) − 1 = −2⁻⁶⁰ exactly when fused,
        // 0 when the product is rounded first.
        let e = 2f64.powi(-30);
        assert_eq!(
            madd::<true>(1.0 + e, 1.0 - e, -1.0).to_bits(),
            (-e * e).to_bits()
        );
        assert_eq!(
            madd::<false>(1.0 + e, 1.0 - e, -1.0).to_bits(),
            0f64.to_bits()
        );
    }
}
