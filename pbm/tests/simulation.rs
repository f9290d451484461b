//! The stepper API: one pass with an observer gives what separate runs give.

use pbm::prelude::*;
use pbm::{planned_steps, Run};

fn scenario(t_end_s: f64) -> Scenario {
    Scenario {
        schedule: RpmSchedule::steps(&[(0.0, 80.0), (7.0, 220.0), (13.0, 120.0)]).unwrap(),
        feed: Feed::constant(500.0, 0.5),
        t_end_s,
        initial_per_compartment: [0.0; 2],
    }
}

fn params() -> PbmParams {
    let mut p = PbmParams::default();
    p.compartments.housing_radius_m = Some(0.05);
    p.reports.tracer = Some(TracerPulse {
        t_s: 2.0,
        particles: 100.0,
    });
    p
}

fn holdup(run: &Run) -> f64 {
    run.health.holdup
}

#[test]
fn stepping_with_an_observer_is_the_plain_run() {
    let (p, sc) = (params(), scenario(20.0));
    let mut f = TestField::blender();
    let plain = simulate(&mut f, &p, &sc).unwrap();
    let mut f = TestField::blender();
    let mut seen = Vec::new();
    let mut obs = |s: &Simulation<'_>| -> Result<(), pbm::simulation::ObserverError> {
        seen.push(s.t_s());
        Ok(())
    };
    let sim = Simulation::new(&mut f, &p, &sc).unwrap();
    assert_eq!(sim.steps_planned(), planned_steps(&p, &sc).unwrap());
    let stepped = sim.run(&mut obs).unwrap();
    assert_eq!(seen.len() as u64, plain.health.steps + 1);
    assert_eq!(plain.records.len(), stepped.records.len());
    for (a, b) in plain.records.iter().zip(&stepped.records) {
        assert_eq!(a.holdup.map(f64::to_bits), b.holdup.map(f64::to_bits));
    }
    assert_eq!(holdup(&plain).to_bits(), holdup(&stepped).to_bits());
}

#[test]
fn the_state_at_a_stop_is_the_final_state_of_a_run_ended_there() {
    // Stops at 0.35 s steps (not on the 0.1 s grid): each one is then a breakpoint, so the
    // state there is that of a run ending at the stop (every step before it is the same).
    let (p, sc) = (params(), scenario(20.0));
    let stops: Vec<f64> = (1..12).map(|k| 0.35 * f64::from(k) + 2.5).collect();
    let mut f = TestField::blender();
    let mut sim = Simulation::with_stops(&mut f, &p, &sc, &stops).unwrap();
    let mut at = Vec::new();
    while sim.step().unwrap() {
        if let Some(&t) = stops.iter().find(|&&t| (t - sim.t_s()).abs() < 1e-9) {
            let n: f64 = sim.counts(0).iter().chain(sim.counts(1)).sum();
            at.push((t, n));
        }
    }
    assert_eq!(at.len(), stops.len());
    for (t, n) in at {
        // The same run ended at t: its stops before t are the only breakpoints it lacks.
        let earlier: Vec<f64> = stops.iter().copied().filter(|&s| s < t).collect();
        let mut f = TestField::blender();
        let ended = Simulation::with_stops(&mut f, &p, &scenario(t), &earlier)
            .unwrap()
            .run(&mut ())
            .unwrap();
        let rel = (ended.health.holdup - n).abs() / n.max(1.0);
        assert!(rel < 1e-12, "t = {t}: {n} vs {}", ended.health.holdup);
    }
}

#[test]
fn stops_on_the_step_grid_change_nothing() {
    let (p, sc) = (params(), scenario(20.0));
    let mut f = TestField::blender();
    let plain = simulate(&mut f, &p, &sc).unwrap();
    let stops: Vec<f64> = (1..20).map(f64::from).collect();
    let mut f = TestField::blender();
    let stopped = Simulation::with_stops(&mut f, &p, &sc, &stops)
        .unwrap()
        .run(&mut ())
        .unwrap();
    assert_eq!(plain.health.steps, stopped.health.steps);
    assert_eq!(holdup(&plain).to_bits(), holdup(&stopped).to_bits());
}
