//! The stored datasets' sample inputs follow the one history rule
//! (`field::RpmSchedule::query_at`) of their campaigns' schedules, so the ROM is trained on
//! what the PBM asks it.

use std::path::Path;

use dem::Dataset;
use field::{RpmPoint, RpmSchedule};

#[test]
fn stored_datasets_follow_the_one_history_rule() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/dem");
    let mut checked = 0usize;
    for name in [
        "periodic-case1.drds",
        "periodic-case2.drds",
        "periodic-case1-v2.drds",
        "full-blender.drds",
    ] {
        let path = dir.join(name);
        let ds = Dataset::read(&path).unwrap();
        let schedules: Vec<RpmSchedule> = ds
            .campaigns
            .iter()
            .map(|c| RpmSchedule::new(c.provenance.schedule.clone()).unwrap())
            .collect();
        for (i, s) in ds.samples.iter().enumerate() {
            let (q, _) = schedules[s.campaign as usize].query_at(s.t_s + 1e-9);
            let ok = (q.rpm - s.rpm).abs() < 1e-9
                && (q.prev_rpm - s.prev_rpm).abs() < 1e-9
                && (q.t_since_change_s - s.t_since_change_s).abs() < 1e-6;
            assert!(ok, "{name} sample {i}: stored {s:?}, rule {q:?}");
            checked += 1;
        }
    }
    assert!(checked > 10_000, "{checked}");
}

#[test]
fn a_ramp_is_one_segment() {
    // 0-10 s at 100 rpm, a ramp to 200 rpm over 10-20 s, a hold at 200 rpm to 30 s.
    let sched = RpmSchedule::new(vec![
        RpmPoint {
            t_s: 0.0,
            rpm: 100.0,
            ramp: false,
        },
        RpmPoint {
            t_s: 10.0,
            rpm: 100.0,
            ramp: true,
        },
        RpmPoint {
            t_s: 20.0,
            rpm: 200.0,
            ramp: false,
        },
    ])
    .unwrap();
    let mut ds = dem::synthetic::dataset(&dem::synthetic::SyntheticSpec {
        mesh: (2, 2, 2),
        levels: vec![100.0],
        samples_per_level: 300,
        ..Default::default()
    });
    for s in &mut ds.samples {
        let t = s.t_s;
        let (q, _) = sched.query_at(t);
        s.rpm = q.rpm;
        s.prev_rpm = q.prev_rpm;
        s.t_since_change_s = q.t_since_change_s;
    }
    let segs = ds.segments();
    // 100 rpm from the start; then the ramp and the hold after it (which counts from the
    // ramp's end): three segments, whatever the number of samples in the ramp.
    assert_eq!(segs.len(), 3, "{segs:?}");
    assert!(segs[1].end - segs[1].start > 50);
}
