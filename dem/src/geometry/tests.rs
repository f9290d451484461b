use super::*;
use std::collections::HashMap;

fn key(p: [f64; 3]) -> [i64; 3] {
    p.map(|c| (c * 1e9).round() as i64)
}

/// Every edge of a closed surface appears once in each direction.
fn is_closed(m: &TriMesh) -> bool {
    let mut edges: HashMap<([i64; 3], [i64; 3]), i32> = HashMap::new();
    for f in &m.facets {
        for k in 0..3 {
            let (a, b) = (key(f.v[k]), key(f.v[(k + 1) % 3]));
            *edges.entry((a, b)).or_default() += 1;
        }
    }
    edges
        .iter()
        .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)).copied() == Some(1))
}

fn all_presets() -> Vec<BlenderGeometry> {
    vec![
        BlenderGeometry::periodic_case1(),
        BlenderGeometry::periodic_case2(),
        BlenderGeometry::full_blender(),
    ]
}

#[test]
fn normals_are_unit_and_agree_with_winding() {
    for g in all_presets() {
        for (_, m) in g.meshes().unwrap() {
            for f in &m.facets {
                assert!((norm(f.normal) - 1.0).abs() < 1e-12);
                let n = cross(sub(f.v[1], f.v[0]), sub(f.v[2], f.v[0]));
                let d = n[0] * f.normal[0] + n[1] * f.normal[1] + n[2] * f.normal[2];
                assert!(d > 0.0);
            }
        }
    }
}

#[test]
fn blade_tips_at_tip_radius_and_boxes_closed() {
    for g in all_presets() {
        let b = &g.blades;
        let m = blades("b", b).unwrap();
        assert_eq!(m.facets.len(), 12 * b.rows.len() * b.blades_per_row);
        assert!(is_closed(&m));
        let mut r_max: f64 = 0.0;
        for f in &m.facets {
            for v in &f.v {
                let r = (v[1] * v[1] + v[2] * v[2]).sqrt();
                r_max = r_max.max(r);
            }
        }
        // Tip corners lie at sqrt(r_tip² + (tangential offset)²): w and n have no radial
        // component, and the largest tangential offset is the half-extent.
        let off = b.tangential_half_extent(&b.rows[0]);
        let expect = b.tip_radius_m.hypot(off);
        assert!((r_max - expect).abs() < 1e-12);
        // The centre of each tip face is exactly at the tip radius.
        for f in m.facets.chunks(12) {
            let tip = &f[10..12];
            let mut c = [0.0; 3];
            let mut seen = Vec::new();
            for t in tip {
                for v in &t.v {
                    if !seen.iter().any(|s: &[f64; 3]| key(*s) == key(*v)) {
                        seen.push(*v);
                    }
                }
            }
            assert_eq!(seen.len(), 4);
            for v in &seen {
                for k in 0..3 {
                    c[k] += v[k] / 4.0;
                }
            }
            assert!(((c[1] * c[1] + c[2] * c[2]).sqrt() - b.tip_radius_m).abs() < 1e-12);
        }
    }
}

#[test]
fn blades_stay_inside_axial_bounds() {
    for g in all_presets() {
        for row in &g.blades.rows {
            let (lo, hi) = g.blades.axial_extent(row);
            assert!(lo >= 0.0 && hi <= g.drum_length_m);
            if let Some(w) = &g.weir {
                assert!(hi < w.x_m);
            }
        }
    }
}

#[test]
fn capped_cylinder_is_closed_with_the_right_area() {
    let p = CylinderParams {
        x0_m: 0.0,
        x1_m: 0.3,
        radius_m: 0.01,
        segments: 64,
        caps: true,
        inward_normals: false,
    };
    let m = cylinder("s", &p).unwrap();
    assert!(is_closed(&m));
    let n = 64.0;
    let side = n * 2.0 * 0.01 * (std::f64::consts::PI / n).sin() * 0.3;
    let caps = 2.0 * 0.5 * n * 0.01 * 0.01 * (2.0 * std::f64::consts::PI / n).sin();
    assert!((m.area() - side - caps).abs() < 1e-12);
    // Outward normals on the side: normal · radial > 0.
    for f in &m.facets {
        let c = [0, 1, 2].map(|k| (f.v[0][k] + f.v[1][k] + f.v[2][k]) / 3.0);
        if f.normal[0].abs() < 0.5 {
            assert!(f.normal[1] * c[1] + f.normal[2] * c[2] > 0.0);
        }
    }
    let inward = cylinder(
        "h",
        &CylinderParams {
            inward_normals: true,
            ..p
        },
    )
    .unwrap();
    assert!(is_closed(&inward));
}

#[test]
fn weir_covers_the_disk_segment_below_its_height() {
    let g = BlenderGeometry::full_blender();
    let w = g.weir.clone().unwrap();
    let m = weir("w", &w).unwrap();
    let (lo, hi) = m.bounds().unwrap();
    assert!((lo[0] - w.x_m).abs() < 1e-15 && (hi[0] - w.x_m).abs() < 1e-15);
    assert!((hi[2] - (-w.drum_radius_m + w.height_m)).abs() < 1e-12);
    assert!((lo[2] + w.disk_radius_m).abs() < 1e-12);
    for f in &m.facets {
        assert!((f.normal[0] + 1.0).abs() < 1e-12);
    }
    // Every point of the disk segment lies in some strip: sample a grid.
    let quads: Vec<([f64; 3], [f64; 3])> = m
        .facets
        .chunks(2)
        .map(|q| {
            let mut a = q[0].v[0];
            let mut b = a;
            for v in q.iter().flat_map(|t| t.v.iter()) {
                for k in 0..3 {
                    a[k] = a[k].min(v[k]);
                    b[k] = b[k].max(v[k]);
                }
            }
            (a, b)
        })
        .collect();
    let z_top = -w.drum_radius_m + w.height_m;
    for i in 0..=200 {
        for j in 0..=200 {
            let y = -w.disk_radius_m + 2.0 * w.disk_radius_m * i as f64 / 200.0;
            let z = -w.disk_radius_m + (z_top + w.disk_radius_m) * j as f64 / 200.0;
            if y.hypot(z) > w.disk_radius_m {
                continue;
            }
            assert!(quads.iter().any(|(a, b)| a[1] <= y + 1e-12
                && y <= b[1] + 1e-12
                && a[2] <= z + 1e-12
                && z <= b[2] + 1e-12));
        }
    }
}

#[test]
fn bad_parameters_are_errors() {
    let mut b = BlenderGeometry::periodic_case1().blades;
    b.tip_radius_m = 0.005;
    assert!(blades("b", &b).is_err());
    let mut w = BlenderGeometry::full_blender().weir.unwrap();
    w.height_m = f64::NAN;
    assert!(weir("w", &w).is_err());
    assert!(BlenderGeometry::preset("nope").is_err());
}

#[test]
fn stl_text_round_trips_facet_count() {
    let g = BlenderGeometry::periodic_case2();
    for (_, m) in g.meshes().unwrap() {
        let s = m.to_ascii_stl();
        assert_eq!(s.matches("endfacet").count(), m.facets.len());
        assert!(s.trim_end().ends_with(&format!("endsolid {}", m.name)));
    }
}
