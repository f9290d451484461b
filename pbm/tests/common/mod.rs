//! Shared set-ups of the integration tests. Every field here is a test field: an analytic
//! stand-in for a fitted ROM.
#![allow(dead_code)]

use pbm::prelude::*;

/// The full-blender test field: 6 x 6 x 6 cells in a 0.1 m box, housing radius 0.05 m,
/// plug flow 2e-5 m/s per rpm, swirl 0.05 rad/s per rpm, downward drift 1e-5 m/s per rpm,
/// a 1 s transient after each rpm change, rpm range 30-300, settling horizon 5 s.
pub fn blender_field() -> TestField {
    TestField::cube(6, 0.1)
        .with_housing(0.05)
        .with_axial(2e-5)
        .with_swirl(0.05)
        .with_transverse(1e-5)
        .with_transient(1.0)
}

/// Default parameters with the 0.05 m housing.
pub fn blender_params() -> PbmParams {
    let mut p = PbmParams::default();
    p.compartments.housing_radius_m = Some(0.05);
    p
}

/// A scenario at constant feed 1990 particles/s, half material 1.
pub fn scenario(schedule: RpmSchedule, t_end_s: f64) -> Scenario {
    Scenario {
        schedule,
        feed: Feed::constant(1990.0, 0.5),
        t_end_s,
        initial_per_compartment: [0.0; 2],
    }
}

/// Hold-up of both materials at every record.
pub fn total_holdup(run: &pbm::Run) -> Vec<f64> {
    run.records
        .iter()
        .map(|r| r.holdup[0] + r.holdup[1])
        .collect()
}
