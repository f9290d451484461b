//! Shared set-ups of the integration tests. Every field here is a test field: an analytic
//! stand-in for a fitted ROM.
#![allow(dead_code)]

use pbm::prelude::*;

/// The full-blender test field ([`TestField::blender`]).
pub fn blender_field() -> TestField {
    TestField::blender()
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
