//! One campaign from the parts it was run in (`RESUME=1` of `scenarios/dem/run_campaign.sh`,
//! each part ingested on its own by `scenarios/dem/checkpoint.sh`).
//!
//! Part `k + 1` starts from the restart at which part `k`'s frames end. Its first frame is
//! part `k`'s last, so its first sample is that time again, from one frame, with no frame
//! interval and an outflow that only counts the new part's rows. That sample is dropped.
//! Everything else is concatenated in time: samples, cells, frame averaging, transport
//! counts and exits.
//!
//! The exits of a later part keep their true entry times: the ingest takes the bed at the
//! restart (`--bed-in`). The stays that straddle a restart are counted by the later part as
//! censored, since no earlier frame reaches it. The joined campaign is the last part's:
//! its schedule runs from the start, and its wall time sums the parts' (the run folder
//! carries it on). Its notes list the parts.

use std::path::PathBuf;

use super::{Dataset, ExitRecord, SampleMeta};
use crate::error::{DemError, Result};

/// The sample-major rows of `v` (`n` entries a sample) whose `keep` is true.
fn kept_rows<T: Copy>(v: &[T], n: usize, keep: &[bool]) -> Vec<T> {
    v.chunks_exact(n)
        .zip(keep)
        .filter(|(_, &k)| k)
        .flat_map(|(c, _)| c.iter().copied())
        .collect()
}

impl Dataset {
    /// Join the parts of one campaign (see the module docs), in time order. Each part holds
    /// exactly one campaign, of the same name; they must agree as [`Dataset::merge`] asks,
    /// and each must start where the previous one ends (its first sample at the previous
    /// part's last sample time) or later.
    pub fn join_parts(name: &str, parts: &[(Dataset, PathBuf)]) -> Result<Dataset> {
        let bad = |p: &PathBuf, field: &str, msg: String| DemError::format(p, field, msg);
        let Some((first, _)) = parts.first() else {
            return Err(DemError::InvalidParameter {
                name: "join",
                msg: "needs at least one part".into(),
            });
        };
        let campaign = first
            .campaigns
            .first()
            .map(|c| c.name.clone())
            .unwrap_or_default();
        let mut renamed = Vec::with_capacity(parts.len());
        let mut drop = Vec::new();
        let mut prev_end: Option<f64> = None;
        for (k, (d, path)) in parts.iter().enumerate() {
            if d.campaigns.len() != 1 || d.campaigns[0].name != campaign {
                return Err(bad(
                    path,
                    "campaigns",
                    format!(
                        "a part holds exactly one campaign named {campaign:?}; this one holds {:?}",
                        d.campaigns.iter().map(|c| &c.name).collect::<Vec<_>>()
                    ),
                ));
            }
            let (Some(s0), Some(s1)) = (d.samples.first(), d.samples.last()) else {
                return Err(bad(path, "samples", "a part without samples".into()));
            };
            let eps = 1e-6 * d.sample_interval_s;
            // The first sample of a later part repeats the previous part's last.
            let repeats = prev_end.is_some_and(|t| (s0.t_s - t).abs() <= eps);
            if let Some(t) = prev_end {
                if s0.t_s < t - eps {
                    return Err(bad(
                        path,
                        "samples",
                        format!(
                            "part {} starts at {} s, before the previous part ends ({t} s)",
                            k + 1,
                            s0.t_s
                        ),
                    ));
                }
            }
            drop.push(repeats);
            prev_end = Some(s1.t_s);
            let mut r = d.clone();
            r.campaigns[0].name = format!("{campaign}#part{}", k + 1);
            renamed.push((r, path.clone()));
        }
        let mut out = Dataset::merge(name, &renamed)?;
        // Rows to keep: all but the first sample of each part that repeats its predecessor.
        let mut keep = Vec::with_capacity(out.samples.len());
        let mut seen = vec![false; parts.len()];
        for s in &out.samples {
            let c = s.campaign as usize;
            let first_of_part = !seen[c];
            seen[c] = true;
            keep.push(!(first_of_part && drop[c]));
        }
        let n = out.n_cells();
        let filter = |v: &mut Vec<SampleMeta>| {
            let mut it = keep.iter();
            v.retain(|_| *it.next().unwrap_or(&true));
        };
        filter(&mut out.samples);
        out.cells = kept_rows(&out.cells, n, &keep);
        if let Some(a) = &mut out.averaging {
            let mut it = keep.iter();
            a.frames_per_sample.retain(|_| *it.next().unwrap_or(&true));
            a.mean_count = kept_rows(&a.mean_count, n, &keep);
        }
        if let Some(t) = &mut out.transport {
            let mut it = keep.iter();
            t.retain(|_| *it.next().unwrap_or(&true));
        }
        for s in &mut out.samples {
            s.campaign = 0;
        }
        out.exits = out
            .exits
            .iter()
            .map(|e| ExitRecord { campaign: 0, ..*e })
            .collect();
        let n_exits = out.exits.len() as u64;
        let mut c = out
            .campaigns
            .pop()
            .ok_or_else(|| DemError::InvalidParameter {
                name: "join",
                msg: "no campaign".into(),
            })?;
        c.name = campaign;
        c.n_exits = n_exits;
        let list: Vec<String> = parts
            .iter()
            .map(|(d, p)| {
                format!(
                    "{} ({}, {}-{} s)",
                    d.name,
                    p.display(),
                    d.samples.first().map_or(0.0, |s| s.t_s),
                    d.samples.last().map_or(0.0, |s| s.t_s)
                )
            })
            .collect();
        c.provenance.notes = format!(
            "{}; joined from {} parts: {}",
            c.provenance.notes,
            parts.len(),
            list.join(", ")
        );
        out.campaigns = vec![c];
        out.validate(std::path::Path::new(name))?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{dataset, SyntheticSpec};

    /// A one-campaign dataset cut at sample `k` into two parts that share sample `k`, the
    /// second part's copy holding one frame, as a resumed part's ingest gives.
    fn split(ds: &Dataset, k: usize) -> (Dataset, Dataset) {
        let n = ds.n_cells();
        let take = |r: std::ops::Range<usize>| {
            let mut d = ds.clone();
            d.samples = ds.samples[r.clone()].to_vec();
            d.cells = ds.cells[r.start * n..r.end * n].to_vec();
            if let Some(a) = &mut d.averaging {
                a.frames_per_sample = a.frames_per_sample[r.clone()].to_vec();
                a.mean_count = a.mean_count[r.start * n..r.end * n].to_vec();
            }
            if let Some(t) = &mut d.transport {
                *t = t[r].to_vec();
            }
            d
        };
        let mut a = take(0..k + 1);
        let mut b = take(k..ds.n_samples());
        let tk = ds.samples[k].t_s;
        a.exits = ds
            .exits
            .iter()
            .filter(|e| e.exit_s <= tk)
            .copied()
            .collect();
        b.exits = ds.exits.iter().filter(|e| e.exit_s > tk).copied().collect();
        a.campaigns[0].n_exits = a.exits.len() as u64;
        b.campaigns[0].n_exits = b.exits.len() as u64;
        // The repeated sample of part 2 is different data (one frame): it must go.
        b.cells[0].count = [999, 999];
        if let Some(a) = &mut b.averaging {
            a.frames_per_sample[0] = 1;
            a.mean_count[0] = [999.0, 999.0];
        }
        if let Some(t) = &mut b.transport {
            t[0].intervals = 0;
            t[0].duration_s = 0.0;
        }
        b.samples[0].outlet = None;
        a.name = "p1".into();
        b.name = "p2".into();
        (a, b)
    }

    #[test]
    fn parts_join_back_into_the_campaign() {
        let mut ds = dataset(&SyntheticSpec {
            mesh: (2, 2, 2),
            samples_per_level: 6,
            levels: vec![50.0, 100.0],
            ..Default::default()
        });
        ds.exits = (0..6)
            .map(|i| ExitRecord {
                entry_s: 0.05 * f64::from(i),
                exit_s: 0.2 * f64::from(i) + 0.15,
                material: 1 + i % 2,
                campaign: 0,
            })
            .collect();
        ds.campaigns[0].n_exits = 6;
        // Averaged frames and transport counts, one distinct value per sample.
        let mut av = super::super::Averaging::single_frames(ds.n_samples(), &ds.cells);
        for (s, f) in av.frames_per_sample.iter_mut().enumerate() {
            *f = 2 + s as u32;
        }
        ds.averaging = Some(av);
        let n = ds.n_cells();
        ds.transport = Some(
            (0..ds.n_samples())
                .map(|s| super::super::SampleTransport {
                    intervals: 5,
                    duration_s: 0.1 + s as f64,
                    source: vec![0.0; n],
                    stay: vec![0; n],
                    exits: vec![0; n],
                    entries: vec![s as u32; n],
                    moves: vec![],
                    stays: Some(vec![]),
                })
                .collect(),
        );
        ds.validate(std::path::Path::new("ds")).unwrap();
        let (a, b) = split(&ds, 4);
        let j = Dataset::join_parts(
            &ds.name,
            &[(a.clone(), "a.drds".into()), (b.clone(), "b.drds".into())],
        )
        .unwrap();
        assert_eq!(j.samples, ds.samples);
        assert_eq!(j.cells, ds.cells);
        assert_eq!(j.averaging, ds.averaging);
        assert_eq!(j.transport, ds.transport);
        assert_eq!(j.exits, ds.exits);
        assert_eq!(j.campaigns.len(), 1);
        assert_eq!(j.campaigns[0].name, ds.campaigns[0].name);
        assert_eq!(j.campaigns[0].n_exits, 6);
        assert!(j.campaigns[0]
            .provenance
            .notes
            .contains("joined from 2 parts"));
        assert_eq!(j.segments(), ds.segments());
        // Out of order, or a part of another campaign, is refused.
        let e = Dataset::join_parts("x", &[(b.clone(), "b".into()), (a.clone(), "a".into())])
            .unwrap_err()
            .to_string();
        assert!(e.contains("before the previous part ends"), "{e}");
        let mut other = b;
        other.campaigns[0].name = "other".into();
        assert!(Dataset::join_parts("x", &[(a, "a".into()), (other, "o".into())]).is_err());
        assert!(Dataset::join_parts("x", &[]).is_err());
    }
}
