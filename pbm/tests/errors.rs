//! Bad input gives typed errors.

mod common;

use common::*;
use field::{FieldError, FieldStatus, Query, VelocityField};
use pbm::prelude::*;
use pbm::PbmError;

#[test]
fn rpm_outside_the_fitted_range_names_time_and_rpm() {
    let mut field = blender_field(); // fitted 30-300 rpm
    let params = blender_params();
    let sched = RpmSchedule::steps(&[(0.0, 100.0), (12.5, 400.0)]).unwrap();
    let err = simulate(&mut field, &params, &scenario(sched.clone(), 20.0)).unwrap_err();
    match &err {
        PbmError::RpmOutOfRange { t_s, rpm, min, max } => {
            assert!((t_s - 12.5).abs() < 1e-12 && (rpm - 400.0).abs() < 1e-12);
            assert!((min - 30.0).abs() < 1e-12 && (max - 300.0).abs() < 1e-12);
        }
        e => panic!("wrong error {e:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("12.5") && msg.contains("400"), "{msg}");
    // Past t_end the point is never reached: no error.
    assert!(simulate(&mut field, &params, &scenario(sched.clone(), 12.0)).is_ok());
    // Allowed explicitly: it runs and says it extrapolated.
    let mut p = params.clone();
    p.allow_extrapolation = true;
    let run = simulate(&mut field, &p, &scenario(sched, 20.0)).unwrap();
    assert!(run.health.extrapolated && run.health.min_count >= 0.0);
}

#[test]
fn negative_or_non_finite_rates_are_refused() {
    let mut field = blender_field();
    let params = blender_params();
    let sched = RpmSchedule::constant(100.0).unwrap();
    for rate in [-1.0, f64::NAN, f64::INFINITY] {
        let mut sc = scenario(sched.clone(), 5.0);
        sc.feed.rate = FeedRate::Constant(rate);
        let e = simulate(&mut field, &params, &sc).unwrap_err();
        assert!(matches!(e, PbmError::InvalidRate { .. }), "{rate}: {e:?}");
    }
    let mut sc = scenario(sched.clone(), 5.0);
    sc.feed.rate = FeedRate::Steps(vec![(0.0, 10.0), (1.0, -5.0)]);
    assert!(matches!(
        simulate(&mut field, &params, &sc),
        Err(PbmError::InvalidRate { .. })
    ));
    let mut sc = scenario(sched.clone(), 5.0);
    sc.feed.fraction = FeedFraction::Constant(1.5);
    assert!(matches!(
        simulate(&mut field, &params, &sc),
        Err(PbmError::InvalidRate { .. })
    ));
    let mut p = params.clone();
    p.reports.tracer = Some(TracerPulse {
        t_s: 1.0,
        particles: f64::NAN,
    });
    assert!(matches!(
        simulate(&mut field, &p, &scenario(sched.clone(), 5.0)),
        Err(PbmError::InvalidRate { .. })
    ));
    assert!(matches!(
        RpmSchedule::constant(f64::NAN),
        Err(FieldError::InvalidValue { .. })
    ));
    assert!(matches!(
        RpmSchedule::constant(-10.0),
        Err(FieldError::InvalidValue { .. })
    ));
}

#[test]
fn schedules_out_of_order_are_refused() {
    let e = RpmSchedule::steps(&[(0.0, 100.0), (10.0, 150.0), (5.0, 200.0)]).unwrap_err();
    match e {
        FieldError::ScheduleOrder {
            index,
            t_s,
            prev_t_s,
            ..
        } => assert!(index == 2 && (t_s - 5.0).abs() < 1e-12 && (prev_t_s - 10.0).abs() < 1e-12),
        e => panic!("wrong error {e:?}"),
    }
    assert!(matches!(
        RpmSchedule::steps(&[(0.0, 100.0), (0.0, 150.0)]),
        Err(FieldError::ScheduleOrder { .. })
    ));
    let mut field = blender_field();
    let mut sc = scenario(RpmSchedule::constant(100.0).unwrap(), 5.0);
    sc.feed.rate = FeedRate::Steps(vec![(2.0, 10.0), (1.0, 5.0)]);
    assert!(matches!(
        simulate(&mut field, &blender_params(), &sc),
        Err(PbmError::ScheduleOrder { .. })
    ));
}

/// A test field that returns NaN in one cell.
struct NanField(TestField);

impl VelocityField for NanField {
    fn mesh(&self) -> &field::Mesh {
        self.0.mesh()
    }
    fn rpm_range(&self) -> (f64, f64) {
        self.0.rpm_range()
    }
    fn settling_horizon_s(&self) -> f64 {
        self.0.settling_horizon_s()
    }
    fn is_active(&self, cell: usize) -> bool {
        self.0.is_active(cell)
    }
    fn velocity_into(&mut self, q: Query, out: &mut [f64]) -> field::Result<FieldStatus> {
        let s = self.0.velocity_into(q, out)?;
        out[7] = f64::NAN;
        Ok(s)
    }
}

#[test]
fn a_non_finite_field_and_bad_numerics_are_refused() {
    let mut field = NanField(blender_field());
    let sc = scenario(RpmSchedule::constant(100.0).unwrap(), 5.0);
    match simulate(&mut field, &blender_params(), &sc) {
        Err(PbmError::NonFiniteVelocity { cell, .. }) => assert_eq!(cell, 7),
        r => panic!("wrong result {:?}", r.err()),
    }
    let mut field = blender_field();
    let mut p = blender_params();
    p.dt_s = 0.0;
    assert!(matches!(
        simulate(&mut field, &p, &sc),
        Err(PbmError::InvalidParameter { name: "dt_s", .. })
    ));
    let mut p = blender_params();
    p.integrator = Integrator::Dopri5 {
        rtol: -1.0,
        atol: 1e-6,
    };
    assert!(matches!(
        simulate(&mut field, &p, &sc),
        Err(PbmError::InvalidParameter { .. })
    ));
    // A housing that holds no cell centre.
    let mut p = blender_params();
    p.compartments.housing_radius_m = Some(1e-4);
    assert!(matches!(
        simulate(&mut field, &p, &sc),
        Err(PbmError::NoCompartments)
    ));
}
