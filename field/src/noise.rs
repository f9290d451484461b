//! A seeded, counter-based standard normal stream: number `k` of stream `seed` is a pure
//! function of both, so draws do not depend on the order they are asked for (the white-noise
//! feed of the PBM, the Kriging ensemble of the ROM).

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Standard normal number `k` of stream `seed` (SplitMix64 + Box–Muller).
pub fn normal(seed: u64, k: u64) -> f64 {
    let a = splitmix(seed ^ splitmix(2 * k));
    let b = splitmix(seed ^ splitmix(2 * k + 1));
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stream_has_unit_moments_and_is_reproducible() {
        let n = 200_000u64;
        let (mut m1, mut m2) = (0.0, 0.0);
        for k in 0..n {
            let z = normal(11, k);
            m1 += z;
            m2 += z * z;
        }
        let (m1, m2) = (m1 / n as f64, m2 / n as f64);
        // Standard errors: 1/sqrt(n) = 0.0022 for the mean, sqrt(2/n) = 0.0032 for m2.
        assert!(m1.abs() < 0.01 && (m2 - 1.0).abs() < 0.015, "{m1} {m2}");
        assert_eq!(normal(3, 7).to_bits(), normal(3, 7).to_bits());
    }
}
