//! Blender geometry as ASCII STL: housing and shaft (cylinders along x), pitched flat paddle
//! blades, an outlet weir plate and flat insertion / outlet faces.
//!
//! All lengths are in metres; x is the blender axis, z is vertical (gravity along −z), and the
//! blades turn about +x. A blade of row `k` and index `j` sits at the azimuth
//!
//! ```text
//! θ_kj = phase_k + j · 360° / n_blades        (θ = 0 along +y, θ = 90° along +z)
//! ```
//!
//! with radial direction `e_r = (0, cos θ, sin θ)` and tangential direction
//! `e_t = e_x × e_r = (0, −sin θ, cos θ)` (the direction a blade moves in under positive
//! rotation about +x). The blade is a thin box spanning `r ∈ [root_radius, tip_radius]` along
//! `e_r`, `width` along `w = cos α e_x + sin α e_t` and `thickness` along
//! `n = −sin α e_x + cos α e_t`, where α is the pitch angle: α = 0 is a flat paddle in the
//! axial–radial plane (no conveying), and under positive rotation the leading face pushes
//! material along `n`, i.e. toward −x for α > 0 and toward +x for α < 0.
//!
//! ```
//! use dem::geometry::{CylinderParams, cylinder};
//! let c = CylinderParams { x0_m: 0.0, x1_m: 0.04, radius_m: 0.01, segments: 24, caps: false,
//!                          inward_normals: false };
//! let mesh = cylinder("shaft", &c).unwrap();
//! assert_eq!(mesh.facets.len(), 48);
//! assert!(mesh.to_ascii_stl().starts_with("solid shaft"));
//! ```
//!
//! # References
//! Rogers, Hashemi & Ierapetritou, AIChE J. 60 (2014) 3184, Table 1 (periodic-section cases:
//! fill level, blade angle, weir height ratio, blade width, shaft angle) and the full-blender
//! case (0.33 m long, 0.1 m diameter, all-forward blades).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{DemError, Result};

/// One triangle with its outward unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Facet {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Vertices, counter-clockwise seen from the side the normal points to.
    pub v: [[f64; 3]; 3],
}

/// A named triangle mesh (one STL `solid`).
#[derive(Debug, Clone, PartialEq)]
pub struct TriMesh {
    /// Solid name written after `solid`.
    pub name: String,
    /// Triangles.
    pub facets: Vec<Facet>,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn add_scaled(p: [f64; 3], terms: &[(f64, [f64; 3])]) -> [f64; 3] {
    let mut q = p;
    for (s, d) in terms {
        for k in 0..3 {
            q[k] += s * d[k];
        }
    }
    q
}

impl TriMesh {
    /// An empty mesh.
    pub fn new(name: impl Into<String>) -> Self {
        TriMesh {
            name: name.into(),
            facets: Vec::new(),
        }
    }

    /// Add triangle `a, b, c` with the normal `(b − a) × (c − a)` normalised; degenerate
    /// triangles (area below 1e-18 m²) are refused.
    pub fn push_tri(&mut self, a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> Result<()> {
        let n = cross(sub(b, a), sub(c, a));
        let len = norm(n);
        if !(len.is_finite() && len > 2e-18) {
            return Err(DemError::InvalidParameter {
                name: "geometry",
                msg: format!(
                    "{}: degenerate or non-finite triangle {a:?} {b:?} {c:?}",
                    self.name
                ),
            });
        }
        self.facets.push(Facet {
            normal: [n[0] / len, n[1] / len, n[2] / len],
            v: [a, b, c],
        });
        Ok(())
    }

    /// Add quad `a, b, c, d` (counter-clockwise) as two triangles.
    pub fn push_quad(&mut self, a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]) -> Result<()> {
        self.push_tri(a, b, c)?;
        self.push_tri(a, c, d)
    }

    /// Append all facets of `other`.
    pub fn extend(&mut self, other: TriMesh) {
        self.facets.extend(other.facets);
    }

    /// Total surface area (m²).
    pub fn area(&self) -> f64 {
        self.facets
            .iter()
            .map(|f| 0.5 * norm(cross(sub(f.v[1], f.v[0]), sub(f.v[2], f.v[0]))))
            .sum()
    }

    /// Axis-aligned bounding box `(lo, hi)`; `None` for an empty mesh.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let mut it = self.facets.iter().flat_map(|f| f.v.iter());
        let first = *it.next()?;
        let (mut lo, mut hi) = (first, first);
        for p in it {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        Some((lo, hi))
    }

    /// The mesh as ASCII STL text (`%.9e` numbers).
    pub fn to_ascii_stl(&self) -> String {
        let mut s = String::with_capacity(64 + self.facets.len() * 260);
        let _ = writeln!(s, "solid {}", self.name);
        for f in &self.facets {
            let n = f.normal;
            let _ = writeln!(s, "  facet normal {:.9e} {:.9e} {:.9e}", n[0], n[1], n[2]);
            s.push_str("    outer loop\n");
            for v in &f.v {
                let _ = writeln!(s, "      vertex {:.9e} {:.9e} {:.9e}", v[0], v[1], v[2]);
            }
            s.push_str("    endloop\n  endfacet\n");
        }
        let _ = writeln!(s, "endsolid {}", self.name);
        s
    }

    /// Write the mesh as an ASCII STL file.
    pub fn write_stl(&self, path: &Path) -> Result<()> {
        std::fs::write(path, self.to_ascii_stl()).map_err(|e| DemError::io(path, e))
    }
}

fn positive(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(DemError::InvalidParameter {
            name,
            msg: format!("must be finite and > 0, got {v}"),
        })
    }
}

fn finite(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(DemError::InvalidParameter {
            name,
            msg: format!("must be finite, got {v}"),
        })
    }
}

/// A cylinder along x (housing or shaft).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CylinderParams {
    /// Start of the cylinder along x (m).
    pub x0_m: f64,
    /// End of the cylinder along x (m).
    pub x1_m: f64,
    /// Radius (m). Vertices lie on the circle; facets sit up to `r (1 − cos(π/n))` inside it.
    pub radius_m: f64,
    /// Facets around the circumference (≥ 3).
    pub segments: usize,
    /// Close both ends with flat fans.
    pub caps: bool,
    /// Normals pointing to the axis (a housing seen from inside) instead of away from it.
    pub inward_normals: bool,
}

/// Triangulated cylinder along x.
pub fn cylinder(name: &str, p: &CylinderParams) -> Result<TriMesh> {
    finite("x0_m", p.x0_m)?;
    finite("x1_m", p.x1_m)?;
    positive("radius_m", p.radius_m)?;
    positive("x1_m - x0_m", p.x1_m - p.x0_m)?;
    if p.segments < 3 {
        return Err(DemError::InvalidParameter {
            name: "segments",
            msg: format!("need at least 3, got {}", p.segments),
        });
    }
    let mut m = TriMesh::new(name);
    let ring = |x: f64, k: usize| {
        let a = 2.0 * std::f64::consts::PI * (k % p.segments) as f64 / p.segments as f64;
        [x, p.radius_m * a.cos(), p.radius_m * a.sin()]
    };
    for k in 0..p.segments {
        let (a, b) = (ring(p.x0_m, k), ring(p.x0_m, k + 1));
        let (c, d) = (ring(p.x1_m, k + 1), ring(p.x1_m, k));
        // a -> b -> c -> d winds with the outward normal (e_θ × e_x = e_r).
        if p.inward_normals {
            m.push_quad(a, d, c, b)?;
        } else {
            m.push_quad(a, b, c, d)?;
        }
        if p.caps {
            let (c0, c1) = ([p.x0_m, 0.0, 0.0], [p.x1_m, 0.0, 0.0]);
            let (e, f) = (ring(p.x1_m, k), ring(p.x1_m, k + 1));
            if p.inward_normals {
                m.push_tri(c0, a, b)?;
                m.push_tri(c1, f, e)?;
            } else {
                m.push_tri(c0, b, a)?;
                m.push_tri(c1, e, f)?;
            }
        }
    }
    Ok(m)
}

/// One row of blades.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BladeRow {
    /// Axial position of the blade centres (m).
    pub x_m: f64,
    /// Azimuth of the row's first blade (degrees, 0 = +y, 90 = +z).
    pub phase_deg: f64,
    /// Pitch angle α (degrees; see the module docs: α < 0 conveys toward +x under positive
    /// rotation).
    pub pitch_deg: f64,
}

/// Pitched flat paddle blades on a shaft along x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BladeParams {
    /// Rows in any order.
    pub rows: Vec<BladeRow>,
    /// Blades per row, evenly spaced in azimuth.
    pub blades_per_row: usize,
    /// Blade width along the pitched direction `w` (m).
    pub width_m: f64,
    /// Blade thickness along the blade normal (m).
    pub thickness_m: f64,
    /// Inner end of the blade (m); at or inside the shaft radius so the blade meets the shaft.
    pub root_radius_m: f64,
    /// Blade tip radius (m): the outer edge's mid-line lies on this radius.
    pub tip_radius_m: f64,
}

impl BladeParams {
    /// Axial extent `(x_min, x_max)` of row `row` (m): `x ± (w/2 |cos α| + t/2 |sin α|)`.
    pub fn axial_extent(&self, row: &BladeRow) -> (f64, f64) {
        let a = row.pitch_deg.to_radians();
        let h = 0.5 * self.width_m * a.cos().abs() + 0.5 * self.thickness_m * a.sin().abs();
        (row.x_m - h, row.x_m + h)
    }

    /// Tangential half-extent of a blade (m): `w/2 |sin α| + t/2 |cos α|`.
    pub fn tangential_half_extent(&self, row: &BladeRow) -> f64 {
        let a = row.pitch_deg.to_radians();
        0.5 * self.width_m * a.sin().abs() + 0.5 * self.thickness_m * a.cos().abs()
    }
}

/// All blades as closed thin boxes (12 triangles each).
pub fn blades(name: &str, p: &BladeParams) -> Result<TriMesh> {
    positive("width_m", p.width_m)?;
    positive("thickness_m", p.thickness_m)?;
    positive("root_radius_m", p.root_radius_m)?;
    positive(
        "tip_radius_m - root_radius_m",
        p.tip_radius_m - p.root_radius_m,
    )?;
    if p.blades_per_row == 0 || p.rows.is_empty() {
        return Err(DemError::InvalidParameter {
            name: "blades",
            msg: "need at least one row and one blade per row".into(),
        });
    }
    let mut m = TriMesh::new(name);
    for row in &p.rows {
        finite("x_m", row.x_m)?;
        finite("phase_deg", row.phase_deg)?;
        finite("pitch_deg", row.pitch_deg)?;
        if row.pitch_deg.abs() >= 90.0 {
            return Err(DemError::InvalidParameter {
                name: "pitch_deg",
                msg: format!("must lie in (-90, 90), got {}", row.pitch_deg),
            });
        }
        let a = row.pitch_deg.to_radians();
        for j in 0..p.blades_per_row {
            let th = (row.phase_deg + 360.0 * j as f64 / p.blades_per_row as f64).to_radians();
            let er = [0.0, th.cos(), th.sin()];
            let et = [0.0, -th.sin(), th.cos()];
            let w = [a.cos(), a.sin() * et[1], a.sin() * et[2]];
            let n = [-a.sin(), a.cos() * et[1], a.cos() * et[2]];
            let c = [row.x_m, 0.0, 0.0];
            let (hw, ht) = (0.5 * p.width_m, 0.5 * p.thickness_m);
            // Corner (i, k, l): radius root/tip, ∓w/2, ∓t/2.
            let corner = |i: usize, k: usize, l: usize| {
                let r = if i == 0 {
                    p.root_radius_m
                } else {
                    p.tip_radius_m
                };
                let sw = if k == 0 { -hw } else { hw };
                let st = if l == 0 { -ht } else { ht };
                add_scaled(c, &[(r, er), (sw, w), (st, n)])
            };
            // (e_r, w, n) is right-handed: e_r × w = n up to sign; check and wind accordingly.
            let handed = {
                let x = cross(er, w);
                x[0] * n[0] + x[1] * n[1] + x[2] * n[2] > 0.0
            };
            let mut quad = |q: [(usize, usize, usize); 4]| -> Result<()> {
                let v = q.map(|(i, k, l)| corner(i, k, l));
                if handed {
                    m.push_quad(v[0], v[1], v[2], v[3])
                } else {
                    m.push_quad(v[0], v[3], v[2], v[1])
                }
            };
            // Faces of the box [r0,r1] x [w-,w+] x [n-,n+] in a right-handed (r, w, n) frame.
            quad([(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)])?; // n−
            quad([(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)])?; // n+
            quad([(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)])?; // w−
            quad([(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)])?; // w+
            quad([(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)])?; // root
            quad([(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)])?; // tip
        }
    }
    Ok(m)
}

/// Outlet weir: the part of a disk at `x` below height `height_m` above the drum bottom.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeirParams {
    /// Axial position of the plate (m).
    pub x_m: f64,
    /// Disk radius (m); slightly larger than the drum so no gap is left at the wall.
    pub disk_radius_m: f64,
    /// Drum radius (m): the drum bottom is at `z = −drum_radius_m`.
    pub drum_radius_m: f64,
    /// Weir height above the drum bottom (m); the plate covers `z ≤ −drum_radius + height`.
    pub height_m: f64,
    /// Horizontal strips the disk segment is meshed in.
    pub strips: usize,
}

/// The weir plate as flat strips facing −x (upstream). Each strip spans the chord at its
/// wider end, so the strips cover the whole disk segment and leave no gap at the drum wall
/// (the corners that stick out beyond the disk lie outside the drum).
pub fn weir(name: &str, p: &WeirParams) -> Result<TriMesh> {
    finite("x_m", p.x_m)?;
    positive("disk_radius_m", p.disk_radius_m)?;
    positive("drum_radius_m", p.drum_radius_m)?;
    positive("height_m", p.height_m)?;
    if p.strips == 0 {
        return Err(DemError::InvalidParameter {
            name: "strips",
            msg: "need at least one strip".into(),
        });
    }
    let z_lo = -p.disk_radius_m;
    let z_hi = (-p.drum_radius_m + p.height_m).min(p.disk_radius_m);
    positive("weir top above the disk bottom", z_hi - z_lo)?;
    let half = |z: f64| (p.disk_radius_m * p.disk_radius_m - z * z).max(0.0).sqrt();
    let mut m = TriMesh::new(name);
    for k in 0..p.strips {
        let za = z_lo + (z_hi - z_lo) * k as f64 / p.strips as f64;
        let zb = z_lo + (z_hi - z_lo) * (k + 1) as f64 / p.strips as f64;
        let h = half(za).max(half(zb));
        if h <= 1e-9 {
            continue;
        }
        // Normal −x: wind clockwise in (y, z) seen from +x.
        m.push_quad(
            [p.x_m, -h, za],
            [p.x_m, -h, zb],
            [p.x_m, h, zb],
            [p.x_m, h, za],
        )?;
    }
    if m.facets.is_empty() {
        return Err(DemError::InvalidParameter {
            name: "weir",
            msg: "no strip has a positive width".into(),
        });
    }
    Ok(m)
}

/// A flat rectangle normal to x (`x = x_m`, y and z ranges), or normal to z
/// (`z = z_m`, x and y ranges): outlet planes and insertion faces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RectParams {
    /// Axis the rectangle is normal to: 0 = x, 2 = z.
    pub normal_axis: usize,
    /// Position along that axis (m).
    pub at_m: f64,
    /// Range along the first in-plane axis (y for normal x, x for normal z) (m).
    pub a_range_m: [f64; 2],
    /// Range along the second in-plane axis (z for normal x, y for normal z) (m).
    pub b_range_m: [f64; 2],
    /// Normal along the negative axis instead of the positive one.
    pub flip: bool,
}

/// Two-triangle rectangle.
pub fn rectangle(name: &str, p: &RectParams) -> Result<TriMesh> {
    finite("at_m", p.at_m)?;
    positive("a_range_m", p.a_range_m[1] - p.a_range_m[0])?;
    positive("b_range_m", p.b_range_m[1] - p.b_range_m[0])?;
    let [a0, a1] = p.a_range_m;
    let [b0, b1] = p.b_range_m;
    let pt = |a: f64, b: f64| match p.normal_axis {
        0 => Ok([p.at_m, a, b]),
        2 => Ok([a, b, p.at_m]),
        k => Err(DemError::InvalidParameter {
            name: "normal_axis",
            msg: format!("0 (x) or 2 (z), got {k}"),
        }),
    };
    let (v0, v1, v2, v3) = (pt(a0, b0)?, pt(a1, b0)?, pt(a1, b1)?, pt(a0, b1)?);
    let mut m = TriMesh::new(name);
    // (y, z) and (x, y) are right-handed about +x and +z respectively.
    if p.flip {
        m.push_quad(v0, v3, v2, v1)?;
    } else {
        m.push_quad(v0, v1, v2, v3)?;
    }
    Ok(m)
}

/// A whole blender: every STL file a deck reads, with the parameters that made it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlenderGeometry {
    /// Preset name (`periodic-case1`, `periodic-case2`, `full-blender`).
    pub preset: String,
    /// `periodic-section` or `full-blender`.
    pub geometry: String,
    /// Drum radius (m); the deck uses an analytic `xcylinder` wall of this radius.
    pub drum_radius_m: f64,
    /// Drum length (m).
    pub drum_length_m: f64,
    /// Optional STL housing (`housing.stl`); decks normally use the analytic drum instead.
    pub housing: Option<CylinderParams>,
    /// Shaft (`shaft.stl`).
    pub shaft: CylinderParams,
    /// Blades (`blades.stl`).
    pub blades: BladeParams,
    /// Outlet weir (`weir.stl`), full blender only.
    pub weir: Option<WeirParams>,
    /// Flat faces: inlets and the outlet plane (`<name>.stl`).
    pub faces: Vec<(String, RectParams)>,
}

impl BlenderGeometry {
    /// Periodic section of Table 1, Case 1 (blade angle 13.29°, blade width 29.04 mm): one row
    /// of two blades at the section's mid-length, parked vertical (θ = 90°, 270°).
    pub fn periodic_case1() -> Self {
        Self::periodic("periodic-case1", 13.29, 0.02904)
    }

    /// Periodic section of Table 1, Case 2 (blade angle 36.31°, blade width 25.7 mm).
    pub fn periodic_case2() -> Self {
        Self::periodic("periodic-case2", 36.31, 0.0257)
    }

    fn periodic(preset: &str, pitch_deg: f64, width_m: f64) -> Self {
        let (r, l) = (0.04, 0.04);
        BlenderGeometry {
            preset: preset.into(),
            geometry: "periodic-section".into(),
            drum_radius_m: r,
            drum_length_m: l,
            housing: Some(CylinderParams {
                x0_m: 0.0,
                x1_m: l,
                radius_m: r,
                segments: 96,
                caps: false,
                inward_normals: true,
            }),
            shaft: CylinderParams {
                x0_m: 0.0,
                x1_m: l,
                radius_m: 0.01,
                segments: 24,
                caps: false,
                inward_normals: false,
            },
            blades: BladeParams {
                rows: vec![BladeRow {
                    x_m: 0.5 * l,
                    phase_deg: 90.0,
                    pitch_deg,
                }],
                blades_per_row: 2,
                width_m,
                thickness_m: 0.002,
                root_radius_m: 0.009,
                tip_radius_m: 0.039,
            },
            weir: None,
            faces: Vec::new(),
        }
    }

    /// The radius (m) of the drum the PBM cuts the compartments of a mesh of `geometry`
    /// with: the full blender's drum; `None` for the periodic section (its box lies inside
    /// the drum and every cell is kept) and for unknown geometries.
    pub fn pbm_housing_radius_m(geometry: &str) -> Option<f64> {
        (geometry == "full-blender").then(|| Self::full_blender().drum_radius_m)
    }

    /// The full blender (0.33 m × 0.1 m): ten rows of two all-forward blades (α = −45°,
    /// conveying toward the outlet at +x), a weir of height 0.6 D at x = 0.327 m, two inlet
    /// faces side by side at the feed end (material 1 at y < 0, material 2 at y > 0) and an
    /// outlet plane at x = 0.329 m.
    pub fn full_blender() -> Self {
        let (r, l) = (0.05, 0.33);
        let rows = (0..10)
            .map(|k| BladeRow {
                x_m: 0.04 + 0.03 * k as f64,
                phase_deg: if k % 2 == 0 { 90.0 } else { 0.0 },
                pitch_deg: -45.0,
            })
            .collect();
        let inlet = |y: [f64; 2]| RectParams {
            normal_axis: 2,
            at_m: 0.026,
            a_range_m: [0.004, 0.024],
            b_range_m: y,
            flip: true,
        };
        BlenderGeometry {
            preset: "full-blender".into(),
            geometry: "full-blender".into(),
            drum_radius_m: r,
            drum_length_m: l,
            housing: Some(CylinderParams {
                x0_m: 0.0,
                x1_m: l,
                radius_m: r,
                segments: 96,
                caps: false,
                inward_normals: true,
            }),
            shaft: CylinderParams {
                x0_m: 0.0,
                x1_m: l,
                radius_m: 0.01,
                segments: 24,
                caps: true,
                inward_normals: false,
            },
            blades: BladeParams {
                rows,
                blades_per_row: 2,
                width_m: 0.025,
                thickness_m: 0.002,
                root_radius_m: 0.009,
                tip_radius_m: 0.0485,
            },
            weir: Some(WeirParams {
                x_m: 0.327,
                disk_radius_m: 0.0505,
                drum_radius_m: r,
                height_m: 0.06,
                strips: 12,
            }),
            faces: vec![
                ("inlet1".into(), inlet([-0.026, -0.006])),
                ("inlet2".into(), inlet([0.006, 0.026])),
                (
                    "outlet".into(),
                    RectParams {
                        normal_axis: 0,
                        at_m: 0.329,
                        a_range_m: [-0.052, 0.052],
                        b_range_m: [-0.052, 0.052],
                        flip: false,
                    },
                ),
            ],
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "periodic-case1" => Ok(Self::periodic_case1()),
            "periodic-case2" => Ok(Self::periodic_case2()),
            "full-blender" => Ok(Self::full_blender()),
            _ => Err(DemError::InvalidParameter {
                name: "preset",
                msg: format!(
                    "unknown preset {name:?} (periodic-case1, periodic-case2, full-blender)"
                ),
            }),
        }
    }

    /// Every mesh with its file name.
    pub fn meshes(&self) -> Result<Vec<(String, TriMesh)>> {
        let mut out = Vec::new();
        if let Some(h) = &self.housing {
            out.push(("housing.stl".into(), cylinder("housing", h)?));
        }
        out.push(("shaft.stl".into(), cylinder("shaft", &self.shaft)?));
        out.push(("blades.stl".into(), blades("blades", &self.blades)?));
        if let Some(w) = &self.weir {
            out.push(("weir.stl".into(), weir("weir", w)?));
        }
        for (name, f) in &self.faces {
            out.push((format!("{name}.stl"), rectangle(name, f)?));
        }
        Ok(out)
    }

    /// Write every STL file and `geometry.json` (these parameters) into `dir`, creating it.
    pub fn write_all(&self, dir: &Path) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir).map_err(|e| DemError::io(dir, e))?;
        let mut written = Vec::new();
        for (file, mesh) in self.meshes()? {
            let path = dir.join(file);
            mesh.write_stl(&path)?;
            written.push(path);
        }
        let path = dir.join("geometry.json");
        let json = serde_json::to_string_pretty(self).map_err(|e| DemError::InvalidParameter {
            name: "geometry",
            msg: e.to_string(),
        })?;
        std::fs::write(&path, json + "\n").map_err(|e| DemError::io(&path, e))?;
        written.push(path);
        Ok(written)
    }
}

#[cfg(test)]
// Parsed values are compared exactly: the text "0.04" must parse to the f64 0.04.
#[allow(clippy::float_cmp)]
mod tests;
