//! The Kriging estimate `μ + r'α` (Eq. 1 in its dual form) in a time that does not grow
//! with the number of samples along a segment, exact up to rounding.
//!
//! **Why.** DEM training samples are not scattered. Within one constant-rpm segment the
//! inputs move along a straight line of the input space, 0.1 s apart: the velocity inputs
//! `(prev rpm, rpm, t)` along `t`, the transport inputs `(rpm, (prev − rpm) w, w)` along a
//! line through the settled point `(rpm, 0, 0)`. The full blender's 8,009 samples lie on 19
//! such lines. The direct sum over all samples costs `O(N · n_out)` per query (140–250 µs on
//! the stored model); summed line by line as below it costs `O(L (log n + m · n_out))` for
//! `L` lines and `m` moments.
//!
//! **The sum along a line.** Write the samples of one line as `x_j = o + s_j v` (scaled
//! inputs, `s_j ∈ [−1, 1]` sorted). For a query `q`, with `e = q − o`, the correlation is a
//! product over the input dimensions, `r_j = Π_d ρ(|e_d − s_j v_d| / a_d)`:
//! - a dimension with `v_d = 0` gives every sample of the line the same factor;
//! - a moving dimension (`v_d ≠ 0`) has its root `s = r_d = e_d / v_d` and, in `s`, the
//!   half-support `w_d = a_d / |v_d|`, so `h_d = |s − r_d| / w_d = A s + B` with
//!   `A = σ / w_d`, `B = −σ r_d / w_d` on the side `σ = ±1` of the root;
//! - **spherical** family, `ρ(h) = 1 − 1.5 h + 0.5 h³` for `h < 1` and 0 beyond: between
//!   consecutive breakpoints `r_d`, `r_d ± w_d`, the product over `k` moving dimensions is a
//!   polynomial `Σ_p c_p s^p` of degree `3k`, and
//!   `Σ_j α_j r_j = Σ_p c_p Σ_{j in the interval} α_j s_j^p` takes prefix sums of the
//!   moments `α_j s_j^p` over the sorted samples;
//! - **exponential** family, `ρ(h) = e^{−3h}`: on each side pattern the product is
//!   `e^{β s + γ}` with `β = −3 Σ_d σ_d / w_d` fixed by the pattern, so prefix sums
//!   (`β ≥ 0`) or suffix sums (`β < 0`) of `α_j e^{β (s_j − s_A)}` (anchor `s_A = ±1`,
//!   every stored exponent `≤ 0`) do. The Gaussian family has no such form and keeps the
//!   direct sum.
//!
//! **Replicated inputs.** Samples at one point of a line (the binned transport inputs put
//! 4.5 training rows on each distinct input on average in the stored full blender) have the
//! same correlation with every query, so they enter the sums once, with the sum of their
//! coefficients: the sums and their memory run over the distinct points only.
//!
//! **When it is used** (`LineIndex::build`). Lines are runs of consecutive training rows
//! that are collinear to `1e-12` (scaled units), runs on the same line merged. The index is
//! built only when (a) the family is spherical or exponential, (b) at most three dimensions
//! move along any line, (c) there are at most `N / 16` lines (otherwise the direct sum is
//! cheaper), (d) the rounding amplification is bounded: `Π_d (1 + 2/w_d)³ ≤ 10⁶` (spherical:
//! the monomial coefficients grow with the `s`-range over the half-support) and
//! `2 Σ_d 3/w_d ≤ 600` (exponential: the exponents stay representable), and (e) at seven probe
//! queries (training points, points between them, one outside the data) it reproduces the
//! direct sum to `1e-10 Σ_j |α_j r_j|` per output, the scale of the direct sum's own
//! rounding. Otherwise the model predicts by the direct sum, as before.

use field::kernels::{madd, with_fma};

use super::variogram::Model;

/// Most dimensions moving along one line.
const MAX_MOVING: usize = 3;
/// Most moments per line (`3 · MAX_MOVING + 1`).
const MAX_MOMENTS: usize = 3 * MAX_MOVING + 1;
/// Collinearity tolerance (scaled input units).
const COLLINEAR_TOL: f64 = 1e-12;
/// Largest spherical rounding amplification accepted.
const MAX_AMPLIFICATION: f64 = 1e6;
/// Largest exponent span accepted for the exponential family.
const MAX_EXPONENT_SPAN: f64 = 600.0;
/// Tolerance of the probe check, relative to `Σ_j |α_j r_j|`.
const PROBE_TOL: f64 = 1e-10;

/// One line of training samples: `x_j = origin + s_j dir`, `s_j` ascending in `[−1, 1]`.
#[derive(Debug, Clone)]
struct Line {
    origin: Vec<f64>,
    /// Moving dimensions, their `dir` component and half-support `w_d = a_d / |v_d|`.
    moving: Vec<(usize, f64, f64)>,
    /// Fixed dimensions.
    fixed: Vec<usize>,
    s: Vec<f64>,
    /// Cumulative sums, `(n + 1) × n_sums × n_out`: spherical moments `α s^p`
    /// (`n_sums = 3k + 1`), or per side pattern (`n_sums = 2^k`) the exponential sums.
    cum: Vec<f64>,
    n_sums: usize,
    /// Exponential: rate `β` of each side pattern (bit `d` set: above the root of moving
    /// dimension `d`).
    rates: Vec<f64>,
}

/// The training samples of a fitted model grouped into lines, with the cumulative sums of
/// their Kriging coefficients (see the module docs).
#[derive(Debug, Clone)]
pub(super) struct LineIndex {
    model: Model,
    ranges: Vec<f64>,
    n_out: usize,
    lines: Vec<Line>,
}

/// A run or line of samples while they are grouped: origin, unit direction (`None`: one
/// point so far) and the member rows.
type Group = (Vec<f64>, Option<Vec<f64>>, Vec<usize>);

/// Runs of consecutive collinear rows, merged by line (`None`: more than `N / 16` runs).
fn group_lines(x: &[f64], d: usize) -> Option<Vec<Group>> {
    let n = x.len() / d;
    let row = |i: usize| &x[i * d..(i + 1) * d];
    let on_line = |o: &[f64], dir: &Option<Vec<f64>>, p: &[f64]| -> bool {
        match dir {
            None => o.iter().zip(p).all(|(a, b)| (a - b).abs() <= COLLINEAR_TOL),
            Some(v) => {
                let s: f64 = p.iter().zip(o).zip(v).map(|((p, o), v)| (p - o) * v).sum();
                p.iter()
                    .zip(o)
                    .zip(v)
                    .all(|((p, o), v)| (p - o - s * v).abs() <= COLLINEAR_TOL)
            }
        }
    };
    let mut runs: Vec<Group> = Vec::new();
    for i in 0..n {
        let p = row(i);
        if let Some((o, dir, members)) = runs.last_mut() {
            if on_line(o, dir, p) {
                members.push(i);
                continue;
            }
            if dir.is_none() {
                let diff: Vec<f64> = p.iter().zip(o.iter()).map(|(p, o)| p - o).collect();
                let norm = diff.iter().map(|v| v * v).sum::<f64>().sqrt();
                if norm >= 1e-6 {
                    *dir = Some(diff.iter().map(|v| v / norm).collect());
                    members.push(i);
                    continue;
                }
            }
        }
        if runs.len() > n / 16 {
            return None;
        }
        runs.push((p.to_vec(), None, vec![i]));
    }
    // Merge runs lying on one line: lines first, then single points.
    runs.sort_by_key(|r| (r.1.is_none(), std::cmp::Reverse(r.2.len())));
    let mut lines: Vec<Group> = Vec::new();
    for run in runs {
        let target = lines
            .iter_mut()
            .find(|(o, dir, _)| run.2.iter().all(|&i| on_line(o, dir, row(i))));
        match target {
            Some(line) => line.2.extend(run.2),
            None => lines.push(run),
        }
    }
    Some(lines)
}

/// `(Σ r_i a_i, Σ |r_i a_i|)` with four independent accumulators each.
fn dot_abs(r: &[f64], a: &[f64]) -> (f64, f64) {
    let (mut s, mut m) = ([0.0; 4], [0.0; 4]);
    let mut rc = r.chunks_exact(4);
    let mut ac = a.chunks_exact(4);
    for (x, y) in rc.by_ref().zip(ac.by_ref()) {
        for k in 0..4 {
            let t = x[k] * y[k];
            s[k] += t;
            m[k] += t.abs();
        }
    }
    let (mut ts, mut tm) = (0.0, 0.0);
    for (x, y) in rc.remainder().iter().zip(ac.remainder()) {
        ts += x * y;
        tm += (x * y).abs();
    }
    (
        (s[0] + s[1]) + (s[2] + s[3]) + ts,
        (m[0] + m[1]) + (m[2] + m[3]) + tm,
    )
}

/// Multiply the polynomial `p` (coefficients ascending, `deg + 1` used) by the cubic `c`.
fn mul_cubic(p: &mut [f64; MAX_MOMENTS], deg: usize, c: [f64; 4]) {
    let mut out = [0.0; MAX_MOMENTS];
    for i in 0..=deg {
        for (k, ck) in c.iter().enumerate() {
            out[i + k] += p[i] * ck;
        }
    }
    *p = out;
}

impl LineIndex {
    /// Build the index for scaled inputs `x` (`n × d`), coefficients `alpha`
    /// (`n_out × n`, output-major) and the fitted family and ranges; `None` where the
    /// module docs' conditions fail.
    pub(super) fn build(
        x: &[f64],
        d: usize,
        alpha: &[f64],
        n_out: usize,
        model: Model,
        ranges: &[f64],
    ) -> Option<LineIndex> {
        let n = x.len() / d.max(1);
        if n == 0 || n_out == 0 || model == Model::Gaussian || ranges.len() != d {
            return None;
        }
        if ranges.iter().any(|a| !(a.is_finite() && *a > 0.0)) {
            return None;
        }
        let groups = group_lines(x, d)?;
        let mut lines = Vec::with_capacity(groups.len());
        for (o, dir, members) in groups {
            let dir = dir.unwrap_or_else(|| vec![0.0; d]);
            // Parameter along the unit direction, then rescaled to [−1, 1].
            let raw: Vec<f64> = members
                .iter()
                .map(|&i| {
                    x[i * d..(i + 1) * d]
                        .iter()
                        .zip(&o)
                        .zip(&dir)
                        .map(|((p, o), v)| (p - o) * v)
                        .sum()
                })
                .collect();
            let lo = raw.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = raw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let (centre, half) = ((lo + hi) / 2.0, ((hi - lo) / 2.0).max(0.0));
            let half = if half > 0.0 { half } else { 1.0 };
            let origin: Vec<f64> = o.iter().zip(&dir).map(|(o, v)| o + centre * v).collect();
            let mut order: Vec<(f64, usize)> = raw
                .iter()
                .zip(&members)
                .map(|(r, &i)| ((r - centre) / half, i))
                .collect();
            order.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut moving = Vec::new();
            let mut fixed = Vec::new();
            for k in 0..d {
                let v = dir[k] * half;
                if v.abs() > 1e-15 && hi > lo {
                    moving.push((k, v, ranges[k] / v.abs()));
                } else {
                    fixed.push(k);
                }
            }
            if moving.len() > MAX_MOVING {
                return None;
            }
            // Samples at one point of the line (replicated inputs: the binned transport
            // inputs put several training rows on each distinct input) share every
            // correlation, so they enter as one point with the sum of their coefficients:
            // exact (the points are equal bit for bit), and the sums below run over the
            // distinct points only.
            let mut s: Vec<f64> = Vec::with_capacity(order.len());
            let mut am: Vec<f64> = Vec::with_capacity(order.len() * n_out);
            for &(sj, i) in &order {
                if s.last() != Some(&sj) {
                    s.push(sj);
                    am.extend((0..n_out).map(|out| alpha[out * n + i]));
                } else {
                    let last = am.len() - n_out;
                    for (out, v) in am[last..].iter_mut().enumerate() {
                        *v += alpha[out * n + i];
                    }
                }
            }
            let nl = s.len();
            let (n_sums, rates) = match model {
                Model::Spherical => {
                    let amp: f64 = moving.iter().map(|m| (1.0 + 2.0 / m.2).powi(3)).product();
                    if amp > MAX_AMPLIFICATION {
                        return None;
                    }
                    (3 * moving.len() + 1, Vec::new())
                }
                _ => {
                    let span: f64 = moving.iter().map(|m| 6.0 / m.2).sum();
                    if span > MAX_EXPONENT_SPAN {
                        return None;
                    }
                    let rates: Vec<f64> = (0..1usize << moving.len())
                        .map(|bits| {
                            moving
                                .iter()
                                .enumerate()
                                .map(|(b, m)| {
                                    let sigma = if bits >> b & 1 == 1 { 1.0 } else { -1.0 };
                                    -3.0 * sigma / m.2
                                })
                                .sum()
                        })
                        .collect();
                    (rates.len(), rates)
                }
            };
            let stride = n_sums * n_out;
            let mut cum = vec![0.0; (nl + 1) * stride];
            match model {
                Model::Spherical => {
                    for (j, &sj) in s.iter().enumerate() {
                        let a = &am[j * n_out..(j + 1) * n_out];
                        let (head, tail) = cum.split_at_mut((j + 1) * stride);
                        let prev = head[j * stride..].chunks_exact(n_out);
                        let next = tail[..stride].chunks_exact_mut(n_out);
                        let mut pw = 1.0;
                        for (nx, pv) in next.zip(prev) {
                            for ((x, p), ai) in nx.iter_mut().zip(pv).zip(a) {
                                *x = p + ai * pw;
                            }
                            pw *= sj;
                        }
                    }
                }
                _ => {
                    for (b, &beta) in rates.iter().enumerate() {
                        if beta >= 0.0 {
                            // Prefix sums, anchor s = +1.
                            for (j, &sj) in s.iter().enumerate() {
                                let t = (beta * (sj - 1.0)).exp();
                                for out in 0..n_out {
                                    cum[(j + 1) * stride + b * n_out + out] =
                                        cum[j * stride + b * n_out + out] + am[j * n_out + out] * t;
                                }
                            }
                        } else {
                            // Suffix sums, anchor s = −1: cum[j] = Σ_{i ≥ j}.
                            for (j, &sj) in s.iter().enumerate().rev() {
                                let t = (beta * (sj + 1.0)).exp();
                                for out in 0..n_out {
                                    cum[j * stride + b * n_out + out] = cum
                                        [(j + 1) * stride + b * n_out + out]
                                        + am[j * n_out + out] * t;
                                }
                            }
                        }
                    }
                }
            }
            lines.push(Line {
                origin,
                moving,
                fixed,
                s,
                cum,
                n_sums,
                rates,
            });
        }
        let index = LineIndex {
            model,
            ranges: ranges.to_vec(),
            n_out,
            lines,
        };
        index.probe(x, d, alpha).then_some(index)
    }

    /// Number of lines.
    pub(super) fn n_lines(&self) -> usize {
        self.lines.len()
    }

    /// Number of distinct points the sums run over (replicated samples count once).
    #[cfg(test)]
    pub(super) fn n_points(&self) -> usize {
        self.lines.iter().map(|l| l.s.len()).sum()
    }

    /// Compare with the direct sum at probe queries (see the module docs).
    fn probe(&self, x: &[f64], d: usize, alpha: &[f64]) -> bool {
        let n = x.len() / d;
        let mut probes: Vec<Vec<f64>> = Vec::new();
        for k in 0..3 {
            let i = k * (n - 1) / 2;
            let j = (i + n / 3 + 1) % n;
            probes.push(x[i * d..(i + 1) * d].to_vec());
            probes.push(
                (0..d)
                    .map(|c| 0.37 * x[i * d + c] + 0.63 * x[j * d + c])
                    .collect(),
            );
        }
        probes.push(vec![1.2; d]);
        let mut fast = vec![0.0; self.n_out];
        let mut r = vec![0.0; n];
        for q in &probes {
            for (i, ri) in r.iter_mut().enumerate() {
                *ri = (0..d)
                    .map(|c| self.model.rho((q[c] - x[i * d + c]).abs() / self.ranges[c]))
                    .product();
            }
            fast.fill(0.0);
            self.add_into(q, &mut fast);
            for (out, f) in fast.iter().enumerate() {
                let (sum, abs) = dot_abs(&r, &alpha[out * n..(out + 1) * n]);
                let agrees = (f - sum).abs() <= PROBE_TOL * abs + f64::MIN_POSITIVE;
                if !agrees {
                    return false;
                }
            }
        }
        true
    }

    /// Add `r'α` of every output at the scaled query `q` to `out`. On an x86-64 processor
    /// with AVX2 and FMA (detected at run time) the sums over the outputs are vector
    /// instructions with fused multiply-adds (one rounding a term instead of two).
    pub(super) fn add_into(&self, q: &[f64], out: &mut [f64]) {
        with_fma(
            #[inline(always)]
            |fused| {
                if fused {
                    self.add_into_in::<true>(q, out)
                } else {
                    self.add_into_in::<false>(q, out)
                }
            },
        )
    }

    #[inline(always)]
    fn add_into_in<const FUSED: bool>(&self, q: &[f64], out: &mut [f64]) {
        let n_out = self.n_out;
        for line in &self.lines {
            let mut fixed = 1.0;
            for &k in &line.fixed {
                fixed *= self
                    .model
                    .rho((q[k] - line.origin[k]).abs() / self.ranges[k]);
            }
            if fixed == 0.0 {
                continue;
            }
            // Roots of the moving dimensions and the breakpoints inside the samples' span.
            let mut roots = [0.0; MAX_MOVING];
            let mut cuts = [0.0; 3 * MAX_MOVING];
            let mut n_cuts = 0;
            let (first, last) = (line.s[0], line.s[line.s.len() - 1]);
            for (m, &(k, v, w)) in line.moving.iter().enumerate() {
                let r = (q[k] - line.origin[k]) / v;
                roots[m] = r;
                let candidates = match self.model {
                    Model::Spherical => [r - w, r, r + w],
                    _ => [r, r, r],
                };
                for c in candidates {
                    if c > first && c < last && !cuts[..n_cuts].contains(&c) {
                        cuts[n_cuts] = c;
                        n_cuts += 1;
                    }
                }
            }
            let cuts = &mut cuts[..n_cuts];
            cuts.sort_by(f64::total_cmp);
            let stride = line.n_sums * n_out;
            let mut lo = 0;
            for piece in 0..=cuts.len() {
                let hi = if piece == cuts.len() {
                    line.s.len()
                } else {
                    line.s.partition_point(|&s| s < cuts[piece])
                };
                if hi <= lo {
                    continue;
                }
                let mid = 0.5 * (line.s[lo] + line.s[hi - 1]);
                let (a, b) = (&line.cum[lo * stride..], &line.cum[hi * stride..]);
                match self.model {
                    Model::Spherical => {
                        let mut poly = [0.0; MAX_MOMENTS];
                        poly[0] = fixed;
                        let mut deg = 0;
                        let mut zero = false;
                        for (m, &(_, _, w)) in line.moving.iter().enumerate() {
                            let sigma = if mid >= roots[m] { 1.0 } else { -1.0 };
                            if (mid - roots[m]).abs() >= w {
                                zero = true;
                                break;
                            }
                            let (ca, cb) = (sigma / w, -sigma * roots[m] / w);
                            let cubic = [
                                1.0 - 1.5 * cb + 0.5 * cb * cb * cb,
                                -1.5 * ca + 1.5 * ca * cb * cb,
                                1.5 * ca * ca * cb,
                                0.5 * ca * ca * ca,
                            ];
                            mul_cubic(&mut poly, deg, cubic);
                            deg += 3;
                        }
                        if !zero {
                            for (p, c) in poly.iter().enumerate().take(deg + 1) {
                                let (ap, bp) = (&a[p * n_out..], &b[p * n_out..]);
                                for ((v, x), y) in
                                    out.iter_mut().zip(&bp[..n_out]).zip(&ap[..n_out])
                                {
                                    *v = madd::<FUSED>(*c, x - y, *v);
                                }
                            }
                        }
                    }
                    _ => {
                        let mut bits = 0;
                        let mut gamma = 0.0;
                        for (m, &(_, _, w)) in line.moving.iter().enumerate() {
                            let sigma = if mid >= roots[m] { 1.0 } else { -1.0 };
                            if sigma > 0.0 {
                                bits |= 1 << m;
                            }
                            gamma += 3.0 * sigma * roots[m] / w;
                        }
                        let beta = line.rates[bits];
                        let (anchor, sign) = if beta >= 0.0 {
                            (1.0, 1.0)
                        } else {
                            (-1.0, -1.0)
                        };
                        let c = fixed * (beta * anchor + gamma).exp() * sign;
                        let (ab, bb) = (&a[bits * n_out..], &b[bits * n_out..]);
                        for ((v, x), y) in out.iter_mut().zip(&bb[..n_out]).zip(&ab[..n_out]) {
                            *v = madd::<FUSED>(c, x - y, *v);
                        }
                    }
                }
                lo = hi;
            }
        }
    }
}
