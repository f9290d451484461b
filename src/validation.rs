//! `[validation]` scenarios: k-fold and leave-one-segment-out cross-validation of the ROM
//! on a stored dataset, beside the seed paper's Tables 2–4. No PBM.

use std::path::Path;

use anyhow::Context;
use dem::Dataset;
use rom::cv::{cross_validate, paper_reference, CvReport, Folds};
use serde_json::json;

use crate::output::Staged;
use crate::scenario::Loaded;

fn table(r: &CvReport, paper: Option<&rom::cv::PaperTable>) -> String {
    let mut s = format!(
        "{} CV, inputs {}: components u_x/u_y/u_z = {:?}{}, {:.1} s\n{:<12} {:>12} {:>12} {:>11} {:>13}\n",
        r.scheme,
        r.inputs,
        r.n_components,
        paper.map(|p| format!(" (paper {:?})", p.1)).unwrap_or_default(),
        r.wall_s,
        "quantity",
        "PMSE-mean %",
        "PMSE-raw %",
        "RMSE",
        "paper PMSE %"
    );
    for e in &r.errors {
        let p = paper
            .and_then(|(rows, _)| rows.iter().find(|(n, _)| *n == e.name))
            .map_or_else(|| "-".to_string(), |(_, v)| format!("{v:.2}"));
        s.push_str(&format!(
            "{:<12} {:>12.2} {:>12.2} {:>11.3e} {:>13}\n",
            e.name, e.pmse_mean_pct, e.pmse_raw_pct, e.rmse, p
        ));
    }
    s
}

/// Run a validation scenario and write `report.json` and `tables.txt` into `out_dir`.
pub fn run(sc: &Loaded, out_dir: &Path, json_out: bool) -> anyhow::Result<()> {
    let v = sc
        .file
        .validation
        .as_ref()
        .context("not a validation scenario")?;
    if v.folds < 2 {
        return Err(sc.err("validation.folds", v.folds, "must be >= 2").into());
    }
    let path = sc.existing(
        "rom.dataset",
        sc.file.rom.dataset.as_deref().ok_or_else(|| {
            sc.err(
                "rom.dataset",
                "(missing)",
                "a validation scenario needs a dataset",
            )
        })?,
    )?;
    let params = crate::rom_source::params(sc)?;
    let ds = Dataset::read(&path).with_context(|| format!("reading dataset {}", path.display()))?;
    let staged = Staged::new(out_dir)?;
    let mut reports = vec![cross_validate(
        &ds,
        &params,
        Folds::KFold {
            k: v.folds,
            seed: v.seed,
        },
    )?];
    if v.by_segment {
        reports.push(cross_validate(&ds, &params, Folds::BySegment)?);
    }
    let paper = paper_reference(&ds.name);
    let text: String = reports
        .iter()
        .map(|r| table(r, paper.as_ref()) + "\n")
        .collect();
    let report = json!({
        "scenario": sc.name,
        "dataset": path,
        "reports": reports.iter().map(|r| {
            let mut v = serde_json::to_value(r).unwrap_or_default();
            if let Some(o) = v.as_object_mut() { o.remove("assignment"); }
            v
        }).collect::<Vec<_>>(),
        "paper": paper.as_ref().map(|(rows, comps)| json!({
            "pmse_pct": rows.iter().map(|(n, v)| ((*n).to_string(), *v)).collect::<std::collections::BTreeMap<_, _>>(),
            "components": comps,
            "source": "Rogers et al., AIChE J. 60 (2014) 3184, Tables 2-4",
        })),
    });
    staged.write("report.json", serde_json::to_string_pretty(&report)?)?;
    staged.write("tables.txt", &text)?;
    let dir = staged.commit()?;
    if json_out {
        println!("{report}");
    } else {
        print!(
            "dataset {} ({} samples)\n\n{text}wrote {}\n",
            ds.name,
            ds.n_samples(),
            dir.display()
        );
    }
    Ok(())
}
