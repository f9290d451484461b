//! Replays every committed fuzz input (`fuzz/corpus/TARGET/*` and the crash reproducers in
//! `fuzz/artifacts/TARGET/*`) through the entry point its target fuzzes
//! (`derom::fuzz::TARGET`). A reader that panics on any of them fails this test, so a
//! crash found once stays fixed.
//!
//! `cargo test --test fuzz_replay -- --ignored write_seed_corpora` rewrites the hand-made
//! seeds (`seed-*` files) the corpora started from; see docs/robustness.md.

use std::path::{Path, PathBuf};

type Entry = fn(&[u8]);

const TARGETS: [(&str, Entry); 5] = [
    ("dump", derom::fuzz::dump),
    ("outflow", derom::fuzz::outflow),
    ("dataset", derom::fuzz::dataset),
    ("model", derom::fuzz::model),
    ("scenario", derom::fuzz::scenario),
];

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

fn inputs(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

#[test]
fn committed_corpora_and_reproducers_replay_without_panics() {
    for (target, entry) in TARGETS {
        let corpus = inputs(&fuzz_dir().join("corpus").join(target));
        assert!(
            corpus.len() >= 3,
            "fuzz/corpus/{target} holds {} inputs: the committed corpus is missing",
            corpus.len()
        );
        let artifacts = inputs(&fuzz_dir().join("artifacts").join(target));
        for path in corpus.iter().chain(&artifacts) {
            let data = std::fs::read(path).unwrap();
            let outcome = std::panic::catch_unwind(|| entry(&data));
            assert!(outcome.is_ok(), "{target}: {} panics", path.display());
        }
    }
}

/// The seeds' inner bytes for a container format: mode byte 1, then the gzip payload.
fn inner(file: &[u8]) -> Vec<u8> {
    use std::io::Read;
    let mut out = vec![1u8];
    flate2::read::GzDecoder::new(&file[12..])
        .read_to_end(&mut out)
        .unwrap();
    out
}

fn tiny_synthetic(levels: Vec<f64>, samples_per_level: usize) -> dem::Dataset {
    dem::synthetic::dataset(&dem::synthetic::SyntheticSpec {
        mesh: (2, 2, 2),
        levels,
        samples_per_level,
        ..Default::default()
    })
}

#[test]
#[ignore = "rewrites the hand-made seeds of fuzz/corpus"]
fn write_seed_corpora() {
    let corpus = fuzz_dir().join("corpus");
    let put = |target: &str, name: &str, bytes: &[u8]| {
        let d = corpus.join(target);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(format!("seed-{name}")), bytes).unwrap();
    };
    let dem = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dem");
    let text = |f: &str| std::fs::read_to_string(dem.join(f)).unwrap();
    let head = |s: &str, n: usize| s.lines().take(n).collect::<Vec<_>>().join("\n") + "\n";
    // Dumps: whole small real frames, the head of a larger one, a gzip frame.
    put("dump", "frame_10000", text("frame_10000.dump").as_bytes());
    put(
        "dump",
        "frame_2000-head",
        head(&text("frame_2000.dump"), 30).as_bytes(),
    );
    put("dump", "all-head", head(&text("all.dump"), 40).as_bytes());
    put(
        "dump",
        "frame_4000-gz",
        &std::fs::read(dem.join("frame_4000.dump.gz")).unwrap(),
    );
    // Outflow: the head of a real file.
    put("outflow", "head", head(&text("outflow.txt"), 20).as_bytes());
    put(
        "outflow",
        "header-only",
        head(&text("outflow.txt"), 1).as_bytes(),
    );
    // Datasets and models: tiny synthetic ones (seeds only, not DEM data), as whole files
    // (mode 0) and as the container's payload (mode 1).
    let tmp = tempfile::tempdir().unwrap();
    let ds = tiny_synthetic(vec![60.0, 200.0, 120.0], 4);
    let dsp = tmp.path().join("tiny.drds");
    ds.write(&dsp).unwrap();
    let bytes = std::fs::read(&dsp).unwrap();
    put("dataset", "file", &[&[0u8][..], &bytes].concat());
    put("dataset", "payload", &inner(&bytes));
    let ds = tiny_synthetic(vec![60.0, 200.0, 120.0, 90.0, 240.0], 6);
    let params = rom::model::RomParams {
        active_fraction: 1.0,
        ..Default::default()
    };
    let model = params.fit(&ds, None).unwrap();
    let mp = tmp.path().join("tiny.drom");
    model.save(&mp).unwrap();
    let bytes = std::fs::read(&mp).unwrap();
    put("model", "file", &[&[0u8][..], &bytes].concat());
    put("model", "payload", &inner(&bytes));
    // Scenarios: every shipped one.
    let sc = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    for p in inputs(&sc) {
        if p.extension().is_some_and(|e| e == "toml") {
            let stem = p.file_stem().unwrap().to_string_lossy().into_owned();
            put("scenario", &stem, &std::fs::read(&p).unwrap());
        }
    }
}
