//! The sizes and the kernel breakdown behind docs/limits.md: the synthetic
//! ROM bench case (active cells, scores, surfaces, distinct input values), prediction timed on
//! the fitting thread and on a fresh thread, a breakdown
//! of one prediction with replicas of the private kernels, and the PBM meshes of the benches
//! (compartments, faces, Poisson terms) with one sparse product in CSR and in a fixed-width
//! 6-neighbour layout. Run: `cargo run --release --example limits_probe`.

use field::{Query, VelocityField};
use pbm::flux::Generator;
use pbm::integrate::{equal_shares, Source, Stepper};
use pbm::mesh::Compartments;
use pbm::prelude::*;

fn main() {
    // ---- ROM bench case ----
    let spec = dem::synthetic::bench_spec();
    let ds = dem::synthetic::dataset(&spec);
    let rom = rom::model::RomParams::default().fit(&ds, None).unwrap();
    println!(
        "ROM: n_cells {} active {} n_train {}",
        ds.n_cells(),
        rom.active.len(),
        rom.n_train
    );
    println!("ROM: scores per comp {:?}", rom.n_scores());
    for p in &rom.pca {
        let l = &p.loadings;
        println!(
            "  pca loadings {}x{} col_stride {}",
            l.nrows(),
            l.ncols(),
            l.col_stride()
        );
    }
    let x = rom::model::inputs_of(
        &ds,
        &(0..ds.n_samples()).collect::<Vec<_>>(),
        rom.params.inputs,
    );
    let d = rom.params.inputs.dims();
    let mut all = rom
        .groups
        .iter()
        .map(|g| {
            (
                format!("group comp {} first {}", g.comp, g.first),
                &g.kriging,
            )
        })
        .collect::<Vec<_>>();
    if let Some(r) = &rom.rsd {
        all.push(("rsd".into(), r));
    }
    for (name, k) in all {
        let sc = k.scaler();
        let mut uniq = vec![];
        for a in 0..d {
            let mut v: Vec<f64> = (0..k.n_samples())
                .map(|i| (x[i * d + a] - sc.lo[a]) / sc.span[a])
                .collect();
            v.sort_by(f64::total_cmp);
            v.dedup_by(|a, b| (*a - *b).abs() <= 0.0);
            uniq.push(v.len());
        }
        println!(
            "  {name}: N {} d {} outputs {} model {:?} ranges {:?} uniq {:?}",
            k.n_samples(),
            k.dims(),
            k.n_outputs(),
            k.variogram().model,
            k.variogram().ranges,
            uniq
        );
    }
    println!("  pls: {}", rom.pls.is_some());
    {
        let q = Query {
            prev_rpm: 100.0,
            rpm: 163.0,
            t_since_change_s: 1.37,
        };
        let mut out = vec![0.0; 3 * ds.n_cells()];
        let time = |label: &str, out: &mut Vec<f64>| {
            let mut pr = rom.predictor();
            for _ in 0..1000 {
                pr.predict_into(q, out).unwrap();
            }
            let t = std::time::Instant::now();
            let reps = 100_000;
            for _ in 0..reps {
                pr.predict_into(std::hint::black_box(q), out).unwrap();
                std::hint::black_box(pr.rsd(q).unwrap());
            }
            println!(
                "  {label}: predict_into+rsd {:.2} us",
                t.elapsed().as_secs_f64() / reps as f64 * 1e6
            );
        };
        time("same thread after fit", &mut out);
        std::thread::scope(|s| {
            s.spawn(|| {
                let mut o = vec![0.0; 3 * ds.n_cells()];
                time("fresh thread", &mut o);
            });
        });
        time("same thread again", &mut out);
        // Breakdown with replicas of the private kernels (same code as kriging/mod.rs).
        let k0 = &rom.groups[0].kriging;
        let n = k0.n_samples();
        let sc = k0.scaler();
        let mut vals = vec![];
        let mut idx = vec![];
        for a in 0..d {
            let xs: Vec<f64> = (0..n)
                .map(|i| (x[i * d + a] - sc.lo[a]) / sc.span[a])
                .collect();
            let mut v = xs.clone();
            v.sort_by(f64::total_cmp);
            v.dedup_by(|a, b| (*a - *b).abs() <= 0.0);
            idx.push(
                xs.iter()
                    .map(|xi| v.partition_point(|u| u < xi) as u32)
                    .collect::<Vec<u32>>(),
            );
            vals.push(v);
        }
        let model = k0.variogram().model;
        let ranges = k0.variogram().ranges.clone();
        let mut qv = [0.0; 3];
        rom.params.inputs.fill(q, &mut qv);
        let reps = 200_000;
        let mut g: Vec<f64> = Vec::new();
        let t = std::time::Instant::now();
        for _ in 0..reps {
            g.clear();
            for k in 0..3 {
                let qq = (std::hint::black_box(qv[k]) - sc.lo[k]) / sc.span[k];
                let a = ranges[k];
                g.extend(vals[k].iter().map(|v| model.rho((v - qq).abs() / a)));
            }
            std::hint::black_box(&g);
        }
        println!(
            "  tables (139 rho/exp): {:.3} us per Kriging call",
            t.elapsed().as_secs_f64() / reps as f64 * 1e6
        );
        let (g0, rest) = g.split_at(vals[0].len());
        let (g1, g2) = rest.split_at(vals[1].len());
        let mut r = vec![0.0; n];
        let t = std::time::Instant::now();
        for _ in 0..reps {
            for (((ri, &i0), &i1), &i2) in r.iter_mut().zip(&idx[0]).zip(&idx[1]).zip(&idx[2]) {
                *ri = g0[i0 as usize] * g1[i1 as usize] * g2[i2 as usize];
            }
            std::hint::black_box(&mut r);
        }
        println!(
            "  r gather (N=2000): {:.3} us per Kriging call",
            t.elapsed().as_secs_f64() / reps as f64 * 1e6
        );
        use field::kernels::dot;
        let alpha: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let t = std::time::Instant::now();
        for _ in 0..reps {
            std::hint::black_box(dot(std::hint::black_box(&r), std::hint::black_box(&alpha)));
        }
        println!(
            "  dot (N=2000, 4 acc): {:.3} us per output",
            t.elapsed().as_secs_f64() / reps as f64 * 1e6
        );
        let scores: Vec<Vec<f64>> = rom
            .pca
            .iter()
            .map(|p| vec![0.3; p.n_components()])
            .collect();
        let mut cells = vec![0.0; rom.active.len()];
        let t = std::time::Instant::now();
        for _ in 0..reps {
            out.fill(0.0);
            for c in 0..3 {
                rom.pca[c].reconstruct_into(&scores[c], &mut cells);
                for (j, &cell) in rom.active.iter().enumerate() {
                    out[c * 216 + cell] = cells[j];
                }
            }
            std::hint::black_box(&mut out);
        }
        println!(
            "  reconstruct 3 comps + scatter: {:.3} us",
            t.elapsed().as_secs_f64() / reps as f64 * 1e6
        );
    }

    // ---- PBM step bench case ----
    // The benches' field: the full-blender test field, never settled.
    let field = || TestField::blender().with_horizon(1e9);
    for n in [6usize, 24] {
        let mut f = field();
        let params = CompartmentParams {
            mesh: Some(pbm::test_field::cube_mesh(n, 0.1)),
            housing_radius_m: Some(0.05),
            ..Default::default()
        };
        let comp = Compartments::new(&params, &f).unwrap();
        let mut gen = Generator::new(&comp, false);
        let nr = gen.n_rows();
        let mut fu = vec![0.0; 3 * comp.field_n_cells()];
        let mut cu = vec![0.0; 3 * comp.len()];
        let mut state = vec![1.0; 2 * nr];
        let mut stepper = Stepper::new(Integrator::Uniformization);
        let rates = [995.0, 995.0];
        let shares = equal_shares(comp.inlet().len(), rates.len());
        let q = Query {
            prev_rpm: 100.0,
            rpm: 250.0,
            t_since_change_s: 0.5,
        };
        f.velocity_into(q, &mut fu).unwrap();
        comp.velocity_from_field(&fu, &mut cu);
        gen.fill(&comp, &cu, FaceVelocity::Average);
        let src = Source {
            inlet: comp.inlet(),
            rates: &rates,
            shares: &shares,
        };
        let st = stepper.advance(&gen, 1, src, &mut state, 0.1, 0.0).unwrap();
        {
            let reps = if n == 6 { 20_000 } else { 300 };
            let t = std::time::Instant::now();
            for _ in 0..reps {
                f.velocity_into(std::hint::black_box(q), &mut fu).unwrap();
                comp.velocity_from_field(&fu, &mut cu);
                gen.fill(&comp, &cu, FaceVelocity::Average);
            }
            let a = t.elapsed().as_secs_f64() / reps as f64 * 1e6;
            let mut id = 10u64;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                id += 1;
                std::hint::black_box(
                    stepper
                        .advance(&gen, id, src, &mut state, 0.1, 0.0)
                        .unwrap(),
                );
            }
            let b = t.elapsed().as_secs_f64() / reps as f64 * 1e6;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                std::hint::black_box(
                    stepper
                        .advance(&gen, id, src, &mut state, 0.1, 0.0)
                        .unwrap(),
                );
            }
            let c = t.elapsed().as_secs_f64() / reps as f64 * 1e6;
            println!("  {n}^3 breakdown: field+map+fill {a:.2} us, advance (new gen id) {b:.2} us, advance (cached) {c:.2} us");
        }
        {
            // Replica of the uniformization matvec (CSR, species one after the other) vs a
            // padded fixed-width layout with the two species interleaved.
            let (row_ptr, col, val) = gen.csr();
            let lam = gen.max_exit_rate().max(10.0);
            let pdiag: Vec<f64> = gen
                .diag()
                .iter()
                .map(|d| (1.0 + d / lam).max(0.0))
                .collect();
            let pval: Vec<f64> = val.iter().map(|v| v / lam).collect();
            let nrow = gen.n_rows();
            let mut v = vec![1.0; 2 * nrow];
            let mut w = vec![0.0; 2 * nrow];
            let reps = if n == 6 { 20_000 } else { 200 };
            let t = std::time::Instant::now();
            for _ in 0..reps {
                for s in 0..2 {
                    let vin = &v[s * nrow..(s + 1) * nrow];
                    let vout = &mut w[s * nrow..(s + 1) * nrow];
                    for i in 0..nrow {
                        let mut y = pdiag[i] * vin[i];
                        for j in row_ptr[i]..row_ptr[i + 1] {
                            y += pval[j] * vin[col[j] as usize];
                        }
                        vout[i] = y;
                    }
                }
                std::mem::swap(&mut v, &mut w);
            }
            let csr = t.elapsed().as_secs_f64() / reps as f64 * 1e6;
            // ELL-6 for compartment rows (max 6 neighbours), outlet row in CSR; species interleaved.
            let nc = nrow - 1;
            let maxw = (0..nc).map(|i| row_ptr[i + 1] - row_ptr[i]).max().unwrap();
            assert!(maxw <= 6, "{maxw}");
            let mut ec = vec![0u32; 6 * nc];
            let mut ev = vec![0.0f64; 6 * nc];
            for i in 0..nc {
                for (k, j) in (row_ptr[i]..row_ptr[i + 1]).enumerate() {
                    ec[6 * i + k] = col[j];
                    ev[6 * i + k] = pval[j];
                }
                for k in (row_ptr[i + 1] - row_ptr[i])..6 {
                    ec[6 * i + k] = i as u32;
                }
            }
            let mut vi = vec![[1.0f64; 2]; nrow];
            let mut wi = vec![[0.0f64; 2]; nrow];
            let t = std::time::Instant::now();
            for _ in 0..reps {
                for i in 0..nc {
                    let d = pdiag[i];
                    let mut y0 = d * vi[i][0];
                    let mut y1 = d * vi[i][1];
                    let c = &ec[6 * i..6 * i + 6];
                    let e = &ev[6 * i..6 * i + 6];
                    for k in 0..6 {
                        let x = vi[c[k] as usize];
                        y0 += e[k] * x[0];
                        y1 += e[k] * x[1];
                    }
                    wi[i] = [y0, y1];
                }
                let i = nc;
                let d = pdiag[i];
                let (mut y0, mut y1) = (d * vi[i][0], d * vi[i][1]);
                for j in row_ptr[i]..row_ptr[i + 1] {
                    let x = vi[col[j] as usize];
                    y0 += pval[j] * x[0];
                    y1 += pval[j] * x[1];
                }
                wi[i] = [y0, y1];
                std::mem::swap(&mut vi, &mut wi);
            }
            let ell = t.elapsed().as_secs_f64() / reps as f64 * 1e6;
            let diff: f64 = (0..nrow)
                .map(|i| (vi[i][0] - v[i]).abs())
                .fold(0.0, f64::max);
            println!("  {n}^3 one matvec, 2 species: CSR as in integrate.rs {csr:.3} us, ELL-6 interleaved {ell:.3} us (max diff {diff:e})");
        }
        let (rp, col, _) = gen.csr();
        let row_len: Vec<usize> = (0..nr).map(|i| rp[i + 1] - rp[i]).collect();
        println!("PBM {n}^3: field cells {} compartments {} rows {} faces {} nnz_offdiag {} inlet {} outlet {} interp {} Lambda {:.3} lam=Lambda*h {:.3} matvecs(K) {} max row len {}",
            comp.field_n_cells(), comp.len(), nr, comp.faces().len(), col.len(), comp.inlet().len(), comp.outlet().len(), comp.interpolated(),
            gen.max_exit_rate(), gen.max_exit_rate()*0.1, st.matvecs, row_len.iter().max().unwrap());
    }
    // ---- PBM scenario with ROM ----
    let spec = dem::synthetic::bench_spec();
    let mut ds = dem::synthetic::dataset(&spec);
    ds.mesh.lo = [0.0, -0.05, -0.05];
    ds.mesh.hi = [0.33, 0.05, 0.05];
    ds.mesh.periodic_x = false;
    let fitted = rom::model::RomParams::default().fit(&ds, None).unwrap();
    println!(
        "scenario ROM: active {} scores {:?}",
        fitted.active.len(),
        fitted.n_scores()
    );
    let pts: Vec<(f64, f64)> = (0..10)
        .map(|k| (9.0 * k as f64, if k % 2 == 0 { 80.0 } else { 220.0 }))
        .collect();
    let sc = Scenario {
        schedule: RpmSchedule::steps(&pts).unwrap(),
        feed: Feed::constant(1990.0, 0.5),
        t_end_s: 90.0,
        initial_per_compartment: [0.0; 2],
    };
    let mut params = PbmParams::default();
    params.compartments.housing_radius_m = Some(0.05);
    let mut f = fitted.predictor();
    let comp = Compartments::new(&params.compartments, &f).unwrap();
    let gen = Generator::new(&comp, false);
    println!(
        "scenario ROM comp: compartments {} rows {} faces {} nnz {} inlet {} outlet {}",
        comp.len(),
        gen.n_rows(),
        comp.faces().len(),
        gen.csr().1.len(),
        comp.inlet().len(),
        comp.outlet().len()
    );
    let run = simulate(&mut f, &params, &sc).unwrap();
    let h = &run.health;
    println!(
        "scenario ROM: steps {} field_evals {} reuses {} matvecs {} ({:.1}/step) wall {:.3} s",
        h.steps,
        h.field_evaluations,
        h.field_reuses,
        h.matvecs,
        h.matvecs as f64 / h.steps as f64,
        h.wall_s
    );
    let mut f = field();
    let run = simulate(&mut f, &params, &sc).unwrap();
    let h = &run.health;
    println!("scenario test field: steps {} field_evals {} reuses {} matvecs {} ({:.1}/step) wall {:.3} s", h.steps, h.field_evaluations, h.field_reuses, h.matvecs, h.matvecs as f64 / h.steps as f64, h.wall_s);
}
