//! Capacity closure: a compartment holds no more particles than it has room for.
//!
//! Cell-averaged DEM velocities are not divergence-free, so under the face rules of
//! [`crate::flux`] a compartment whose own normal velocity points into walls or inward on
//! every open face receives material and never releases it — a *trap* — and its hold-up
//! grows without bound (on the fitted full-blender ROM at 75–150 rpm: 55,000–73,000
//! particles after 900 s, where the DEM settles at 10,000–14,000). The closure
//!
//! ```text
//! N_max,q = φ V_q / v_p,     g_q = max(0, 1 − N_q / N_max,q),     N_q = N_1,q + N_2,q,
//! k_pq → g_q k_pq  (p ≠ q compartments),    A_pp = −Σ_q g_q k_pq − k_out,p,
//! ```
//!
//! with `φ` the packing fraction, `V_q` the compartment volume (m³, the cell volume times
//! its inside-housing fraction, [`crate::mesh::Compartments::volumes_m3`]) and `v_p` the
//! volume of one particle (m³), scales every rate *into* `q` by how much room `q` has left.
//! What `p` does not send stays in `p`. `N_q` counts both materials, not the tracer; the
//! tracer moves with the same (gated) rates. The outlet bin is never full: `k_out` is not
//! gated. `g` is evaluated from the state at the start of each coupling step and held over
//! the step, so within a step `A` is a constant Metzler generator whose columns over
//! compartments and outlet bin still sum to zero: particles are conserved to round-off and
//! uniformization keeps every count `≥ 0`, exactly as without the closure.
//!
//! # What it bounds, and what it does not
//! * **Lag.** `g` is one step behind. For a compartment that is not an inlet, let `I_q` be
//!   its ungated inflow over the step, `∫ Σ_p k_pq N_p dt`. Starting at `N_q(0) ≤ N_max,q` it
//!   ends at most at `N_q(0) + (1 − N_q(0)/N_max,q) I_q ≤ max(N_max,q, I_q)`; starting above,
//!   it receives nothing and can only drain. So with steps short enough that `I_q ≤ N_max,q`
//!   a compartment never ends a step above `max(N_q(0), N_max,q)`, and a trap approaches
//!   `N_max,q` from below geometrically; longer steps can overshoot by up to `I_q − N_max,q`
//!   for one step.
//! * **Traps** fill to `N_max,q` and then take nothing: the unbounded growth is gone.
//! * **No deadlock of a draining chain.** A full compartment blocks its upstream only while
//!   `N_q ≥ N_max,q`; if it has any open outflow (a gated rate `g_r k_qr > 0` or `k_out > 0`)
//!   it drains, `g_q > 0` again at the next step start, and the upstream flows again. Only a
//!   closed set of full compartments (every outflow into another full member) stays
//!   blocked, and that set is a trap of several compartments: bounded. The blocked flux is
//!   not re-routed to `p`'s other faces (overflow): the closure stays one factor per row,
//!   and `p` keeps draining through its open faces at their own rates.
//! * **Inlets can flood.** The feed is a given and is never gated, so an inlet compartment
//!   can exceed `N_max,q`. When the downstream cannot carry the feed — no path to the outlet
//!   once traps are full, or a throughput capacity (next point) below the feed rate
//!   somewhere on the way — the excess piles up in the inlet compartments, at the feed rate minus what
//!   gets through: the blender floods, and the closure shows it there instead of hiding it
//!   in a trap. [`crate::Health::max_fill_ratio`] reports the largest `N_q / N_max,q` seen.
//! * **Throughput capacity.** Gating caps what a chain can carry. In a line of tanks with
//!   rate `k` fed at `F` the steady state is `N_last = F/k`, `N_i = F / (k g_{i+1})`; with
//!   `y_i = N_i/N_max` and `x = F/(k N_max)` that is `y_i = x / (1 − y_{i+1})`, whose fixed
//!   point `y² − y + x = 0` exists only for `x ≤ ¼`: a long chain carries at most
//!   `k N_max / 4` (the Greenshields capacity of traffic flow), a short one somewhat more.
//!   A feed above it floods the inlets. Choose `v_p` and `φ` for the real powder; a
//!   `max_fill_ratio` well above 1 says the feed exceeds what the gated field can carry.
//! * `N_max → ∞` gives `g ≡ 1` in floating point and the run without the closure.
//!
//! ```
//! use pbm::capacity::Capacity;
//! // 2 mm spheres poured at a packing fraction of 0.6.
//! let c = Capacity::sphere(2e-3, 0.6);
//! assert!((c.particle_volume_m3 - std::f64::consts::PI / 6.0 * 8e-9).abs() < 1e-24);
//! assert!(c.validate().is_ok());
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};
use crate::mesh::Compartments;

/// The capacity closure's parameters (see the module docs).
///
/// Serde: `{"particle_volume_m3": 4.19e-9, "packing_fraction": 0.6}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capacity {
    /// Volume of one particle `v_p` (m³), finite and `> 0`.
    pub particle_volume_m3: f64,
    /// Packing fraction `φ` of a full compartment, in `(0, 1]` (random close packing of
    /// equal spheres ≈ 0.64, poured ≈ 0.55–0.6).
    pub packing_fraction: f64,
}

impl Capacity {
    /// Spheres of diameter `diameter_m` (m): `v_p = π d³ / 6`.
    pub fn sphere(diameter_m: f64, packing_fraction: f64) -> Self {
        Self {
            particle_volume_m3: std::f64::consts::PI / 6.0 * diameter_m.powi(3),
            packing_fraction,
        }
    }

    /// Refuse a non-finite or non-positive particle volume, a packing fraction outside
    /// `(0, 1]`.
    pub fn validate(&self) -> Result<()> {
        crate::error::positive("capacity.particle_volume_m3", self.particle_volume_m3)?;
        let phi = self.packing_fraction;
        if !(phi.is_finite() && phi > 0.0 && phi <= 1.0) {
            return Err(PbmError::InvalidParameter {
                name: "capacity.packing_fraction",
                msg: format!("{phi}: must lie in (0, 1]"),
            });
        }
        Ok(())
    }

    /// `N_max,q = φ V_q / v_p` of every compartment (particles).
    ///
    /// Errors: invalid parameters ([`Self::validate`]).
    pub fn max_particles(&self, comp: &Compartments) -> Result<Vec<f64>> {
        self.validate()?;
        let s = self.packing_fraction / self.particle_volume_m3;
        Ok(comp.volumes_m3().iter().map(|v| s * v).collect())
    }
}

/// The closure factors `g_q = max(0, 1 − (N_1,q + N_2,q)/N_max,q)` from a species-major
/// state (`state[s · n_rows + q]`, materials in species 0 and 1), written into `g`.
/// Returns whether any factor changed (bitwise) and the largest fill ratio
/// `max_q (N_1,q + N_2,q)/N_max,q`.
///
/// Errors: sizes that do not agree (`g`, `n_max` of one length `n ≤ n_rows`, `state` of at
/// least `2 · n_rows`).
pub fn inflow_factors(
    n_max: &[f64],
    state: &[f64],
    n_rows: usize,
    g: &mut [f64],
) -> Result<(bool, f64)> {
    let n = n_max.len();
    if g.len() != n {
        return Err(PbmError::DimensionMismatch {
            what: "closure factors",
            expected: n,
            found: g.len(),
        });
    }
    if n > n_rows || state.len() < 2 * n_rows {
        return Err(PbmError::DimensionMismatch {
            what: "state length (rows x species) for the closure",
            expected: 2 * n_rows.max(n),
            found: state.len(),
        });
    }
    let mut changed = false;
    let mut max_fill = 0.0f64;
    for q in 0..n {
        let fill = (state[q] + state[n_rows + q]) / n_max[q];
        max_fill = max_fill.max(fill);
        let gq = (1.0 - fill).clamp(0.0, 1.0);
        changed |= gq.to_bits() != g[q].to_bits();
        g[q] = gq;
    }
    Ok((changed, max_fill))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::CompartmentParams;
    use crate::test_field::TestField;

    #[test]
    fn max_particles_is_packing_times_volume_over_particle_volume() {
        // 4 x 1 x 1 line on [0, 0.4] x [0, 1] x [0, 1]: cells of 0.1 m³, no housing.
        let f = TestField::line(4, 0.4);
        let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let c = Capacity {
            particle_volume_m3: 1e-3,
            packing_fraction: 0.5,
        };
        for n in c.max_particles(&comp).unwrap() {
            assert!((n - 50.0).abs() < 1e-12, "{n}");
        }
        for bad in [
            Capacity {
                particle_volume_m3: 0.0,
                packing_fraction: 0.5,
            },
            Capacity {
                particle_volume_m3: 1e-3,
                packing_fraction: 1.5,
            },
            Capacity {
                particle_volume_m3: f64::NAN,
                packing_fraction: 0.5,
            },
        ] {
            assert!(matches!(
                bad.max_particles(&comp),
                Err(PbmError::InvalidParameter { .. })
            ));
        }
    }

    #[test]
    fn factors_count_both_materials_and_clamp_at_zero() {
        // Two rows of state per species: q = 0 half full, q = 1 over full.
        let n_max = [10.0, 10.0];
        let nr = 3; // two compartments and the outlet bin
        let state = [2.0, 8.0, 99.0, 3.0, 7.0, 99.0];
        let mut g = [1.0; 2];
        let (changed, fill) = inflow_factors(&n_max, &state, nr, &mut g).unwrap();
        assert!(changed);
        assert!((g[0] - 0.5).abs() < 1e-15 && g[1] == 0.0);
        assert!((fill - 1.5).abs() < 1e-15);
        let (changed, _) = inflow_factors(&n_max, &state, nr, &mut g).unwrap();
        assert!(!changed);
        assert!(inflow_factors(&n_max, &state[..4], nr, &mut g).is_err());
    }
}
