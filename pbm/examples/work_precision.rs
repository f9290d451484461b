//! Print the work-precision table of the integrators on the analytic test field, on the
//! 6 x 6 x 6 blender mesh and on a 24 x 24 x 24 mesh reading the field trilinearly.
//!
//! `cargo run --release -p pbm --example work_precision [t_end_s] [meshes, e.g. 6,24]`

use pbm::precision::default_cases;
use pbm::precision::{work_precision, WorkPrecisionRow};
use pbm::prelude::*;

fn print(rows: &[WorkPrecisionRow]) {
    print!("{}", pbm::precision::format_work_precision(rows));
}

fn main() -> Result<(), pbm::PbmError> {
    let t_end_s: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(30.0);
    let dt_s = 0.1;
    // An empty blender filling up: steps and a ramp between 60 and 250 rpm; the feed
    // fraction steps from 1 to 0 at 1 s.
    let schedule = RpmSchedule::new(vec![
        RpmPoint {
            t_s: 0.0,
            rpm: 100.0,
            ramp: false,
        },
        RpmPoint {
            t_s: 0.3 * t_end_s,
            rpm: 250.0,
            ramp: true,
        },
        RpmPoint {
            t_s: 0.6 * t_end_s,
            rpm: 60.0,
            ramp: false,
        },
    ])?;
    let scenario = Scenario {
        schedule,
        feed: Feed {
            rate: FeedRate::Constant(1990.0),
            fraction: FeedFraction::Step {
                t_s: 1.0,
                before: 1.0,
                after: 0.0,
            },
        },
        t_end_s,
        initial_per_compartment: [0.0, 0.0],
    };
    let meshes: Vec<usize> = match std::env::args().nth(2) {
        Some(a) => a.split(',').filter_map(|s| s.parse().ok()).collect(),
        None => vec![6, 24],
    };
    for n in meshes {
        let mut field = TestField::cube(6, 0.1)
            .with_housing(0.05)
            .with_axial(1e-4)
            .with_swirl(0.05)
            .with_transverse(1e-5)
            .with_transient(1.0);
        let mut params = PbmParams {
            dt_s,
            ..PbmParams::default()
        };
        params.compartments.housing_radius_m = Some(0.05);
        params.compartments.mesh = Some(pbm::test_field::cube_mesh(n, 0.1));
        println!("\n{n} x {n} x {n} mesh, test field, {t_end_s} s, dt = {dt_s} s");
        let rows = work_precision(&mut field, &params, &scenario, &default_cases(dt_s))?;
        print(&rows);
    }
    Ok(())
}
