//! VTK snapshots of the PBM state: legacy-VTK structured points (ParaView opens the
//! `fields/frame_NNNN.vtk` files as one time series).
//!
//! Each frame holds, per cell of the PBM mesh, the ROM velocity vector (m/s, the field the
//! PBM used at that time, trilinearly interpolated when the PBM mesh is finer), the
//! particle counts of both materials and the material-1 fraction (NaN in empty cells).
//! Cells outside the compartments carry zeros.
//!
//! The PBM returns only its final state, so frame `k` is the final state of the same run
//! ended at `t_k` (every step up to `t_k` is identical, because the steps never straddle a
//! breakpoint). This costs `O(frames × run)`; frames are limited to [`MAX_FRAMES`].

use anyhow::Context;
use field::VelocityField;
use pbm::mesh::Compartments;
use pbm::PbmParams;
use rom::model::Rom;

use crate::output::Staged;

/// Most frames one run writes.
pub const MAX_FRAMES: usize = 200;

/// Write `fields/frame_NNNN.vtk` every `every_s` seconds of `scen` (including t = 0 and the
/// end), plus `fields/times.csv`.
pub fn write_fields(
    staged: &Staged,
    rom: &Rom,
    params: &PbmParams,
    scen: &pbm::Scenario,
    every_s: f64,
) -> anyhow::Result<()> {
    let mut pred = rom.predictor();
    let comp =
        Compartments::new(&params.compartment_params(), &pred).context("PBM compartments")?;
    let mesh = comp.mesh().clone();
    let n_frames = ((scen.t_end_s / every_s).floor() as usize + 1).min(MAX_FRAMES);
    let mut fu = vec![0.0; 3 * comp.field_n_cells()];
    let mut cu = vec![0.0; 3 * comp.len()];
    let mut times = String::from("frame,t_s\n");
    let d = mesh.spacing();
    for k in 0..n_frames {
        let t = (k as f64 * every_s).min(scen.t_end_s);
        let counts: Vec<f64> = if t > 0.0 {
            let s = pbm::Scenario {
                t_end_s: t,
                ..scen.clone()
            };
            let mut f = rom.predictor();
            pbm::simulate(&mut f, params, &s)
                .with_context(|| format!("fields: state at t = {t} s"))?
                .final_state
        } else {
            Vec::new()
        };
        let ns = if params.reports.tracer.is_some() {
            3
        } else {
            2
        };
        let nr = counts.len() / ns;
        let (q, _) = scen.schedule.query_at(t.max(1e-9));
        pred.velocity_into(q, &mut fu)
            .with_context(|| format!("fields: ROM field at t = {t} s"))?;
        comp.velocity_from_field(&fu, &mut cu);
        let nc = mesh.n_cells();
        let mut vel = vec![[0.0f64; 3]; nc];
        let mut n1 = vec![0.0; nc];
        let mut n2 = vec![0.0; nc];
        let m = comp.len();
        for i in 0..m {
            let c = comp.cell(i);
            vel[c] = [cu[i], cu[m + i], cu[2 * m + i]];
            if nr > 0 {
                n1[c] = counts[i];
                n2[c] = counts[nr + i];
            }
        }
        let mut s = format!(
            "# vtk DataFile Version 3.0\nderom PBM state at t = {t} s\nASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS {} {} {}\nORIGIN {} {} {}\nSPACING {} {} {}\nCELL_DATA {nc}\n",
            mesh.nx + 1, mesh.ny + 1, mesh.nz + 1, mesh.lo[0], mesh.lo[1], mesh.lo[2], d[0], d[1], d[2]
        );
        // VTK orders cells x fastest, then y, then z.
        let order: Vec<usize> = (0..mesh.nz)
            .flat_map(|iz| {
                (0..mesh.ny).flat_map(move |iy| (0..mesh.nx).map(move |ix| (ix, iy, iz)))
            })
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
        staged.write(&format!("fields/frame_{k:04}.vtk"), s)?;
        times.push_str(&format!("{k},{t}\n"));
    }
    staged.write("fields/times.csv", times)
}
