//! Slow-stay reservoirs (`pbm::phases`) against closed forms: the exit-time moments of a
//! compartment with a reservoir, the steady state left where the closure puts it, and
//! nothing trapped when the slow phase goes away.

use pbm::phases::{PhaseLevel, SlowCell, StayPhases};
use pbm::prelude::*;

/// A table with one level at `rpm`: cell `(0, 0, 0)` with share `w` and mean slow stay
/// `t_s`, and, when `bare_rpm` is given, a level there without slow cells.
fn table(rpm: f64, w: f64, t_s: f64, bare_rpm: Option<f64>) -> StayPhases {
    let mut levels = vec![PhaseLevel {
        rpm,
        cells: vec![SlowCell {
            cell: [0, 0, 0],
            share: w,
            mean_stay_s: t_s,
        }],
    }];
    if let Some(r) = bare_rpm {
        levels.push(PhaseLevel {
            rpm: r,
            cells: Vec::new(),
        });
    }
    StayPhases {
        source: "test".into(),
        levels,
    }
}

/// Two tanks in series along x (Δx = 0.1 m), u = 0.1 m/s at 100 rpm: k = 1 /s in both, the
/// second discharging. Velocity closure, tracer pulse of 1,000 at `pulse_s`.
fn line_case(phases: Option<StayPhases>, pulse_s: f64) -> (TestField, PbmParams) {
    let field = TestField::line(2, 0.2).with_axial(1e-3);
    let params = PbmParams {
        face_velocity: FaceVelocity::Average,
        reports: ReportRequest {
            tracer: Some(TracerPulse {
                t_s: pulse_s,
                particles: 1000.0,
            }),
            ..Default::default()
        },
        stay_phases: phases,
        ..PbmParams::default()
    };
    (field, params)
}

/// Mean and second moment of the time to absorption of the two-state chain mobile ⇄
/// reservoir started in the mobile state: `m = (−Q)⁻¹ 1`, `s = 2 (−Q)⁻¹ m` (Q the
/// generator among the transient states, rows "from").
fn absorption_moments(k1: f64, alpha: f64, beta: f64) -> (f64, f64) {
    // −Q = [[k1 + α, −α], [−β, β]]; its inverse by the 2 × 2 formula.
    let (a, b, c, d) = (k1 + alpha, -alpha, -beta, beta);
    let det = a * d - b * c;
    let inv = |x: [f64; 2]| [(d * x[0] - b * x[1]) / det, (-c * x[0] + a * x[1]) / det];
    let m = inv([1.0, 1.0]);
    let s = inv(m);
    (m[0], 2.0 * s[0])
}

#[test]
fn the_exit_time_moments_of_a_compartment_with_a_reservoir_are_the_closed_form() {
    let (w, t_s) = (0.4, 5.0);
    let (mut field, params) = line_case(Some(table(100.0, w, t_s, None)), 0.0);
    let scenario = Scenario {
        schedule: RpmSchedule::constant(100.0).unwrap(),
        feed: Feed::constant(10.0, 0.5),
        t_end_s: 400.0,
        initial_per_compartment: [0.0; 2],
    };
    let run = simulate(&mut field, &params, &scenario).unwrap();
    let rtd = run.rtd.unwrap();
    assert!((rtd.recovered - 1.0).abs() < 1e-9, "{}", rtd.recovered);
    // Closed form: the first tank's stay is the mobile phase (exit rate k' = k/(1 − w))
    // interleaved with reservoir visits (α = β w/(1 − w), β = k'/(T k' − w/(1 − w))); the
    // second tank's is exponential with rate 1.
    let k = 1.0;
    let k1 = k / (1.0 - w);
    let r = w / (1.0 - w);
    let beta = k1 / (t_s * k1 - r);
    let alpha = beta * r;
    let (m0, s0) = absorption_moments(k1, alpha, beta);
    // Its mean is the cell's 1/k: the count and flux of the closure are kept.
    assert!((m0 - 1.0 / k).abs() < 1e-12, "{m0}");
    let mean = m0 + 1.0;
    let var = (s0 - m0 * m0) + 1.0;
    assert!(
        (rtd.mean_s / mean - 1.0).abs() < 1e-6,
        "{} vs {mean}",
        rtd.mean_s
    );
    assert!(
        (rtd.variance_s2 / var - 1.0).abs() < 1e-6,
        "{} vs {var}",
        rtd.variance_s2
    );
    // Without the reservoir: two tanks, σ²/τ² = 1/2.
    let (mut field, params) = line_case(None, 0.0);
    let plain = simulate(&mut field, &params, &scenario)
        .unwrap()
        .rtd
        .unwrap();
    assert!(
        (plain.sigma2_theta - 0.5).abs() < 1e-6,
        "{}",
        plain.sigma2_theta
    );
    assert!(rtd.sigma2_theta > 2.0 * plain.sigma2_theta);
}

#[test]
fn the_reservoir_keeps_the_steady_state_and_releases_all_when_the_phase_goes() {
    // 100 rpm with the slow phase for 200 s, then 200 rpm where the table has none.
    let scenario = Scenario {
        schedule: RpmSchedule::steps(&[(0.0, 100.0), (200.0, 200.0)]).unwrap(),
        feed: Feed::constant(10.0, 0.5),
        t_end_s: 400.0,
        initial_per_compartment: [0.0; 2],
    };
    let at = |run: &pbm::run::Run, t: f64| {
        let r = run
            .records
            .iter()
            .min_by(|a, b| (a.t_s - t).abs().total_cmp(&(b.t_s - t).abs()))
            .unwrap();
        r.holdup[0] + r.holdup[1]
    };
    let (mut field, with) = line_case(Some(table(100.0, 0.6, 8.0, Some(150.0))), 300.0);
    let (_, without) = line_case(None, 300.0);
    let a = simulate(&mut field, &with, &scenario).unwrap();
    let b = simulate(&mut field, &without, &scenario).unwrap();
    for run in [&a, &b] {
        assert!(run.health.mass_balance_rel_error < 1e-10);
        assert!(run.health.min_count >= 0.0);
    }
    // Settled at 100 rpm: 10 /s through two tanks of 1 s each, 20 particles, either way.
    assert!((at(&a, 199.9) - 20.0).abs() < 1e-6, "{}", at(&a, 199.9));
    assert!((at(&b, 199.9) - 20.0).abs() < 1e-6);
    // At 200 rpm (k = 2 /s) the reservoir has given everything back: 10 particles.
    assert!((a.health.holdup - 10.0).abs() < 1e-6, "{}", a.health.holdup);
    assert!((b.health.holdup - 10.0).abs() < 1e-6);
    // The tracer, pulsed at 300 s with no slow phase left, sees plain tanks.
    let (ra, rb) = (a.rtd.unwrap(), b.rtd.unwrap());
    assert!((ra.sigma2_theta - rb.sigma2_theta).abs() < 1e-6);
}

#[test]
fn a_table_outside_the_mesh_is_refused() {
    let mut t = table(100.0, 0.4, 5.0, None);
    t.levels[0].cells[0].cell = [0, 3, 0];
    let (mut field, params) = line_case(Some(t), 0.0);
    let scenario = Scenario {
        schedule: RpmSchedule::constant(100.0).unwrap(),
        feed: Feed::constant(10.0, 0.5),
        t_end_s: 10.0,
        initial_per_compartment: [0.0; 2],
    };
    let err = simulate(&mut field, &params, &scenario).unwrap_err();
    assert!(err.to_string().contains("stay_phases"), "{err}");
}
