//! VTK snapshots of the PBM state: legacy-VTK structured points (ParaView opens the
//! `fields/frame_NNNN.vtk` files as one time series).
//!
//! Each frame holds, per cell of the PBM mesh, the ROM velocity vector (m/s, the field at
//! that time, trilinearly interpolated when the PBM mesh is finer), the particle counts of
//! both materials and the material-1 fraction (NaN in empty cells). Cells outside the
//! compartments carry zeros.
//!
//! Frames are written by a [`FrameWriter`] observing the run itself, in one pass: the frame
//! times are stops of the [`pbm::Simulation`] (breakpoints, so the state is taken exactly
//! there; frame times on the step grid, as when `every_s` is a multiple of `dt_s`, change no
//! step). Frames are limited to [`MAX_FRAMES`].

use anyhow::Context;
use field::{Mesh, VelocityField};
use pbm::mesh::Compartments;
use pbm::simulation::{Observer, ObserverError};
use pbm::Simulation;
use rom::model::{Predictor, Rom};

use crate::output::Staged;

/// Most frames one run writes.
pub const MAX_FRAMES: usize = 200;

/// Frame times of a run of `t_end_s` with a frame every `every_s` (t = 0 and the end
/// included, at most [`MAX_FRAMES`]).
pub fn frame_times(t_end_s: f64, every_s: f64) -> Vec<f64> {
    let n = ((t_end_s / every_s).floor() as usize + 1).min(MAX_FRAMES);
    (0..n).map(|k| (k as f64 * every_s).min(t_end_s)).collect()
}

/// Writes `fields/frame_NNNN.vtk` when the observed run reaches each frame time, and
/// `fields/times.csv` on [`FrameWriter::finish`].
pub struct FrameWriter<'a> {
    staged: &'a Staged,
    pred: Predictor<'a>,
    schedule: pbm::schedule::RpmSchedule,
    times: Vec<f64>,
    next: usize,
    csv: String,
    fu: Vec<f64>,
    cu: Vec<f64>,
}

impl<'a> FrameWriter<'a> {
    /// A writer of frames at `times` (s, increasing), velocities from `rom`.
    pub fn new(staged: &'a Staged, rom: &'a Rom, scen: &pbm::Scenario, times: Vec<f64>) -> Self {
        Self {
            staged,
            pred: rom.predictor(),
            schedule: scen.schedule.clone(),
            times,
            next: 0,
            csv: String::from("frame,t_s\n"),
            fu: Vec::new(),
            cu: Vec::new(),
        }
    }

    /// Write `fields/times.csv`; an error if a frame time was never reached.
    pub fn finish(self) -> anyhow::Result<()> {
        if self.next < self.times.len() {
            anyhow::bail!(
                "fields: the run ended before frame {} at t = {} s",
                self.next,
                self.times[self.next]
            );
        }
        self.staged.write("fields/times.csv", self.csv)
    }

    fn frame(&mut self, sim: &Simulation<'_>, k: usize, t: f64) -> anyhow::Result<()> {
        let comp = sim.compartments();
        self.fu.resize(3 * comp.field_n_cells(), 0.0);
        self.cu.resize(3 * comp.len(), 0.0);
        let (q, _) = self.schedule.query_at(t.max(1e-9));
        self.pred
            .velocity_into(q, &mut self.fu)
            .with_context(|| format!("fields: ROM field at t = {t} s"))?;
        comp.velocity_from_field(&self.fu, &mut self.cu);
        let text = frame_text(comp, &self.cu, sim.counts(0), sim.counts(1), t);
        self.staged
            .write(&format!("fields/frame_{k:04}.vtk"), text)?;
        self.csv.push_str(&format!("{k},{t}\n"));
        Ok(())
    }
}

impl Observer for FrameWriter<'_> {
    fn observe(&mut self, sim: &Simulation<'_>) -> Result<(), ObserverError> {
        let t = sim.t_s();
        while let Some(&tf) = self.times.get(self.next) {
            if (tf - t).abs() > 1e-9 * tf.abs().max(1.0) {
                break;
            }
            let k = self.next;
            self.frame(sim, k, tf).map_err(ObserverError::from)?;
            self.next += 1;
        }
        Ok(())
    }
}

/// One legacy-VTK frame: velocities `cu` (component-major per compartment), counts `n1`,
/// `n2` per compartment.
fn frame_text(comp: &Compartments, cu: &[f64], n1c: &[f64], n2c: &[f64], t: f64) -> String {
    let mesh: &Mesh = comp.mesh();
    let d = mesh.spacing();
    let nc = mesh.n_cells();
    let mut vel = vec![[0.0f64; 3]; nc];
    let mut n1 = vec![0.0; nc];
    let mut n2 = vec![0.0; nc];
    let m = comp.len();
    for i in 0..m {
        let c = comp.cell(i);
        vel[c] = [cu[i], cu[m + i], cu[2 * m + i]];
        n1[c] = n1c[i];
        n2[c] = n2c[i];
    }
    let mut s = format!(
        "# vtk DataFile Version 3.0\nderom PBM state at t = {t} s\nASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS {} {} {}\nORIGIN {} {} {}\nSPACING {} {} {}\nCELL_DATA {nc}\n",
        mesh.nx + 1, mesh.ny + 1, mesh.nz + 1, mesh.lo[0], mesh.lo[1], mesh.lo[2], d[0], d[1], d[2]
    );
    // VTK orders cells x fastest, then y, then z.
    let order: Vec<usize> = (0..mesh.nz)
        .flat_map(|iz| (0..mesh.ny).flat_map(move |iy| (0..mesh.nx).map(move |ix| (ix, iy, iz))))
        .map(|(ix, iy, iz)| mesh.index(ix, iy, iz))
        .collect();
    s.push_str("VECTORS velocity_m_per_s double\n");
    for &c in &order {
        s.push_str(&format!("{} {} {}\n", vel[c][0], vel[c][1], vel[c][2]));
    }
    for (name, v) in [("material1_particles", &n1), ("material2_particles", &n2)] {
        s.push_str(&format!("SCALARS {name} double 1\nLOOKUP_TABLE default\n"));
        for &c in &order {
            s.push_str(&format!("{}\n", v[c]));
        }
    }
    s.push_str("SCALARS material1_fraction double 1\nLOOKUP_TABLE default\n");
    for &c in &order {
        let tot = n1[c] + n2[c];
        s.push_str(&format!(
            "{}\n",
            if tot > 0.0 { n1[c] / tot } else { f64::NAN }
        ));
    }
    s
}
