//! The scenario the PBM benchmarks share (`pbm/benches/pbm.rs`, and `benches/pipeline.rs`
//! of the derom package, which includes this file).

use pbm::prelude::*;

/// 90 s, rpm alternating 80 ↔ 220 every 9 s (ten points), feed 1,990 /s at 50 %.
pub fn ten_changes_90s() -> Scenario {
    let pts: Vec<(f64, f64)> = (0..10)
        .map(|k| (9.0 * k as f64, if k % 2 == 0 { 80.0 } else { 220.0 }))
        .collect();
    Scenario {
        schedule: RpmSchedule::steps(&pts).unwrap(),
        feed: Feed::constant(1990.0, 0.5),
        t_end_s: 90.0,
        initial_per_compartment: [0.0; 2],
    }
}
