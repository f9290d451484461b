//! `derom info FILE`: what a dataset (`.drds`) or model (`.drom`) file holds.
//!
//! For a dataset: the file's format version and size, the mesh, samples and the frames
//! averaged per sample, whether transport counts are present (with the share of moves
//! between cells not sharing a face, and whether the stays are recorded by length), each
//! campaign's provenance (deck, engine, dt, wall time, seed, notes with lineage), and the
//! constant-rpm segments: rpm, duration and whether the hold-up settled. *Settled* is the
//! rule of `derom dem levels`: over the segment's last [`SETTLED_WINDOW_S`] the mean
//! hold-up (total mean count in the mesh) of the last third differs from that of the first
//! third by at most [`SETTLED_TOLERANCE`] of it ([`derom::compare::drift`]); `n/a` for a
//! periodic section, whose hold-up is fixed. For a model: format version, size, the dataset
//! it was fitted to, the mesh and the training samples.

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::Context;

/// Window at the end of a segment over which the hold-up must be steady (s).
pub const SETTLED_WINDOW_S: f64 = 15.0;
/// Relative band around the window's mean hold-up.
pub const SETTLED_TOLERANCE: f64 = 0.02;

/// Arguments of `derom info`.
#[derive(clap::Args)]
pub struct InfoArgs {
    /// A dataset (`.drds`) or model (`.drom`) file.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
}

/// Whether a segment settled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Settled {
    /// Within the band over the last window.
    Yes,
    /// Drifted by more than the tolerance over the window.
    No,
    /// Shorter than the window.
    TooShort,
    /// Periodic section: the hold-up is fixed.
    NotApplicable,
}

/// [`Settled`] of the hold-up series `h` (one value per sample, `dt_s` apart).
pub fn settled(h: &[f64], dt_s: f64, periodic: bool) -> Settled {
    if periodic {
        return Settled::NotApplicable;
    }
    let n = (SETTLED_WINDOW_S / dt_s).round().max(1.0) as usize;
    if h.len() < n {
        return Settled::TooShort;
    }
    match derom::compare::drift(h, n) {
        Some(d) if d.abs() <= SETTLED_TOLERANCE => Settled::Yes,
        _ => Settled::No,
    }
}

/// Run `derom info`.
pub fn run(a: InfoArgs) -> anyhow::Result<()> {
    let path = &a.file;
    let size = std::fs::metadata(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .len();
    let mut head = [0u8; 12];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .with_context(|| {
            format!(
                "{}: not a derom file (shorter than 12 bytes)",
                path.display()
            )
        })?;
    let version = u32::from_le_bytes([head[8], head[9], head[10], head[11]]);
    if &head[..8] == dem::dataset::MAGIC {
        let ds = dem::Dataset::read(path).map_err(|e| anyhow::anyhow!("{e}"))?;
        print!("{}", dataset_info(&ds, path, version, size));
        Ok(())
    } else if &head[..8] == rom::model::MODEL_MAGIC {
        let m = rom::model::Rom::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
        println!(
            "{}: derom model, format version {version}, {}",
            path.display(),
            bytes(size)
        );
        println!(
            "fitted to dataset {:?}: {} training samples",
            m.dataset, m.n_train
        );
        let g = &m.mesh;
        println!(
            "mesh: {} {}x{}x{}, {} active cells",
            g.geometry,
            g.nx,
            g.ny,
            g.nz,
            m.active.len()
        );
        Ok(())
    } else {
        anyhow::bail!(
            "{}: neither a derom dataset nor a model (bad magic)",
            path.display()
        )
    }
}

fn bytes(n: u64) -> String {
    format!(
        "{n} bytes ({:.2} MiB) on disk",
        n as f64 / (1u64 << 20) as f64
    )
}

/// The report of a dataset read from `path` (format `version`, `size` bytes).
pub fn dataset_info(ds: &dem::Dataset, path: &Path, version: u32, size: u64) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let m = &ds.mesh;
    let _ = writeln!(
        o,
        "{}: derom dataset {:?}, format version {version}, {}",
        path.display(),
        ds.name,
        bytes(size)
    );
    let _ = writeln!(
        o,
        "mesh: {} {}x{}x{} cells, x [{}, {}] m{}, y [{}, {}] m, z [{}, {}] m",
        m.geometry,
        m.nx,
        m.ny,
        m.nz,
        m.lo[0],
        m.hi[0],
        if m.periodic_x { " (periodic)" } else { "" },
        m.lo[1],
        m.hi[1],
        m.lo[2],
        m.hi[2]
    );
    let frames: Vec<u32> = (0..ds.n_samples())
        .map(|s| ds.frames_in_sample(s))
        .collect();
    let (lo, hi) = (
        frames.iter().min().copied().unwrap_or(0),
        frames.iter().max().copied().unwrap_or(0),
    );
    let mean = frames.iter().map(|&f| f64::from(f)).sum::<f64>() / frames.len().max(1) as f64;
    let _ = writeln!(
        o,
        "samples: {} every {} s; frames averaged per sample: {lo}–{hi} (mean {mean:.2}){}",
        ds.n_samples(),
        ds.sample_interval_s,
        if ds.averaging.is_none() {
            " (one frame per sample, no averaging recorded)"
        } else {
            ""
        }
    );
    match ds.transport_summary() {
        None => {
            let _ = writeln!(o, "transport counts: absent");
        }
        Some(t) => {
            let _ = writeln!(
                o,
                "transport counts: present; {} moves between cells, {} between cells not \
                 sharing a face ({}); {} stays, {} exits, {} entries",
                t.moves,
                t.non_neighbour,
                crate::dem_cmd::share(t.non_neighbour, t.moves),
                t.stays,
                t.exits,
                t.entries
            );
            if let Some((ended, censored)) = t.stays_ended {
                let _ = writeln!(
                    o,
                    "stays by length: recorded; {ended} ended, {censored} of them begun before \
                     the first frame ({})",
                    crate::dem_cmd::share(censored, ended)
                );
            }
        }
    }
    let _ = writeln!(
        o,
        "thresholds: RSD cells > {} particles, mask < {}; {} exit records",
        ds.rsd_min_particles,
        ds.mask_min_particles,
        ds.exits.len()
    );
    for (i, c) in ds.campaigns.iter().enumerate() {
        let p = &c.provenance;
        let n = ds
            .samples
            .iter()
            .filter(|s| s.campaign as usize == i)
            .count();
        let _ = writeln!(o, "campaign {i} {:?}: {n} samples", c.name);
        let _ = writeln!(
            o,
            "  engine {} ({}), deck {} (sha256 {}), dt {} s, wall time {} s, seed {}, \
             at most {} particles",
            p.engine,
            p.engine_version,
            p.deck,
            p.deck_sha256,
            p.dt_s,
            p.wall_time_s,
            p.seed.map_or("none".into(), |s| s.to_string()),
            p.n_particles
        );
        if let Some(f) = &c.feed {
            let _ = writeln!(
                o,
                "  feed {} particles/s, material-1 fraction {}",
                f.rate_per_s, f.material1_fraction
            );
        }
        if !p.command.is_empty() {
            let _ = writeln!(o, "  command: {}", p.command);
        }
        if !p.notes.is_empty() {
            let _ = writeln!(o, "  notes: {}", p.notes);
        }
    }
    let _ = writeln!(
        o,
        "segments (settled: mean hold-up of the last third of the last {1} s within ±{0} % of \
         its first third's):",
        SETTLED_TOLERANCE * 100.0,
        SETTLED_WINDOW_S
    );
    let _ = writeln!(o, "| campaign | rpm | from rpm | duration (s) | settled |");
    let _ = writeln!(o, "|---|---|---|---|---|");
    for seg in ds.segments() {
        let h: Vec<f64> = (seg.start..seg.end).map(|s| ds.holdup(s)).collect();
        let st = match settled(&h, ds.sample_interval_s, m.periodic_x) {
            Settled::Yes => "yes",
            Settled::No => "no",
            Settled::TooShort => "no (shorter than the window)",
            Settled::NotApplicable => "n/a",
        };
        let _ = writeln!(
            o,
            "| {} | {:.2} | {:.2} | {:.1} | {st} |",
            ds.campaigns
                .get(seg.campaign as usize)
                .map_or("?", |c| c.name.as_str()),
            seg.rpm,
            seg.prev_rpm,
            (seg.end - seg.start) as f64 * ds.sample_interval_s
        );
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settled_is_a_drift_of_at_most_two_percent_over_the_last_window() {
        // 0.1 s samples: 150 in the window, thirds of 50.
        let mut h = vec![100.0; 200];
        assert_eq!(settled(&h, 0.1, false), Settled::Yes);
        assert_eq!(settled(&h, 0.1, true), Settled::NotApplicable);
        // Noise that does not drift: alternating ±5 %.
        for (k, x) in h.iter_mut().enumerate() {
            *x = if k % 2 == 0 { 105.0 } else { 95.0 };
        }
        assert_eq!(settled(&h, 0.1, false), Settled::Yes);
        // A rise of 3 % over the last third.
        for x in &mut h[150..] {
            *x = 103.0;
        }
        assert_eq!(settled(&h, 0.1, false), Settled::No);
        for x in &mut h[150..] {
            *x = 101.5;
        }
        assert_eq!(settled(&h, 0.1, false), Settled::Yes);
        assert_eq!(settled(&h[..100], 0.1, false), Settled::TooShort);
    }
}
