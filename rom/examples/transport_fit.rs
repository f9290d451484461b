//! Fit the transport fields of a dataset and print their size and fit time:
//! `[TRANSPORT_MAX_EXACT=N] [TRANSPORT_W_STEP=D] cargo run --release -p rom --example transport_fit --
//! data/dem/full-blender.drds [STRIDE] [PREV:RPM:T ...]`.
use std::time::Instant;

use dem::Dataset;
use rom::model::RomParams;
use rom::transport::{TransportRom, FIELD_NAMES};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: transport_fit DATASET")?;
    let ds = Dataset::read(std::path::Path::new(&path))?;
    let stride: usize = std::env::args().nth(2).map_or(Ok(1), |s| s.parse())?;
    let rows: Vec<usize> = (0..ds.n_samples()).step_by(stride.max(1)).collect();
    let mut p = RomParams::default();
    // TRANSPORT_MAX_EXACT=N: the transport fields' exact limit (default 10,000);
    // TRANSPORT_W_STEP=D: the step of the binned inputs (default 0.02, 0 for none).
    if let Ok(v) = std::env::var("TRANSPORT_MAX_EXACT") {
        p.transport.max_exact = v.parse()?;
    }
    if let Ok(v) = std::env::var("TRANSPORT_W_STEP") {
        p.transport.w_step = v.parse()?;
    }
    let t0 = Instant::now();
    let t = TransportRom::fit(
        &ds,
        &rows,
        &p.transport,
        p.savgol.as_ref(),
        &p.pca,
        &p.kriging,
    )?;
    println!(
        "{} samples, {} cells modelled, fit {:.1} s, {} distinct training inputs",
        rows.len(),
        t.cells.len(),
        t0.elapsed().as_secs_f64(),
        distinct_inputs(&ds, &rows, &t, p.transport.w_step)
    );
    for (name, k) in FIELD_NAMES.iter().zip(t.n_scores()) {
        println!("{name}: {k} scores");
    }
    // Predicted total count at (prev rpm, rpm, time since change) triples given as
    // further arguments `PREV:RPM:T`.
    let mut scratch = t.scratch();
    let nc = ds.n_cells();
    let (mut n, mut j) = (vec![0.0; nc], vec![0.0; 3 * nc]);
    for a in std::env::args().skip(3) {
        let v: Vec<f64> = a.split(':').map(str::parse).collect::<Result<_, _>>()?;
        let [prev_rpm, rpm, t_since_change_s] = v[..] else {
            return Err(format!("{a}: expected PREV:RPM:T").into());
        };
        let q = field::Query {
            prev_rpm,
            rpm,
            t_since_change_s,
        };
        t.predict_into(&q, &mut scratch, &mut n, &mut j);
        println!("{a}: predicted total count {:.0}", n.iter().sum::<f64>());
    }
    Ok(())
}

/// The distinct transport inputs of the training rows, as the fit forms them with the
/// fitted settling table.
fn distinct_inputs(ds: &dem::Dataset, rows: &[usize], t: &TransportRom, w_step: f64) -> usize {
    let mut seen = std::collections::BTreeSet::new();
    let mut x = [0.0; 3];
    for &r in rows {
        let s = &ds.samples[r];
        let q = field::Query {
            prev_rpm: s.prev_rpm,
            rpm: s.rpm,
            t_since_change_s: s.t_since_change_s,
        };
        rom::transport::training_inputs(&q, t.settling_tau_s_at(q.rpm), w_step, &mut x);
        seen.insert(x.map(f64::to_bits));
    }
    seen.len()
}
