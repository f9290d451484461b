//! `derom dem ingest` interrupted and restarted, on the real LIGGGHTS frames of
//! `tests/data/dem`: a killed ingest leaves no dataset under its final name; the rerun
//! resumes from the campaigns it had finished (several manifests) or says that it starts over
//! (one manifest), and the dataset it writes equals an uninterrupted ingest.
//!
//! The ingest is stopped at a known point without timing: one dump file is a named pipe
//! that nobody writes, so the reader blocks on it until the test kills the process.

mod common;

use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use common::{campaign, data_dir, derom, names_in};

/// Replace `file` by a named pipe nobody writes: a reader opening it blocks.
fn make_pipe(file: &Path) {
    std::fs::remove_file(file).unwrap();
    let ok = Command::new("mkfifo").arg(file).status().unwrap();
    assert!(ok.success(), "mkfifo failed");
}

fn restore(file: &Path) {
    std::fs::remove_file(file).unwrap();
    let name = file.file_name().unwrap();
    std::fs::copy(data_dir().join(name), file).unwrap();
}

fn ingest(manifests: &[&Path], out: &Path) -> Command {
    let mut c = derom();
    c.args(["dem", "ingest"]).args(manifests).arg("-o").arg(out);
    c
}

fn wait_for(child: &mut Child, what: &str, cond: impl Fn() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "ingest ended before {what}"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no {what} after 60 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn read(p: &Path) -> dem::Dataset {
    dem::Dataset::read(p).unwrap()
}

#[test]
fn an_interrupted_ingest_of_two_campaigns_resumes_after_the_finished_one() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (
        campaign(tmp.path(), "tiny-a"),
        campaign(tmp.path(), "tiny-b"),
    );
    // Uninterrupted reference.
    let reference = tmp.path().join("ref").join("out.drds");
    std::fs::create_dir_all(reference.parent().unwrap()).unwrap();
    let o = ingest(&[&a, &b], &reference).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(names_in(reference.parent().unwrap()) == ["out.drds"]);

    // Interrupted while reading the second campaign (SIGKILL: no clean-up of its own).
    let out_dir = tmp.path().join("work");
    std::fs::create_dir_all(&out_dir).unwrap();
    let out = out_dir.join("out.drds");
    let pipe = b.parent().unwrap().join("frame_10000.dump");
    make_pipe(&pipe);
    let state = out_dir.join(".out.drds.ingest");
    let mut child = ingest(&[&a, &b], &out).spawn().unwrap();
    wait_for(&mut child, "checkpoint of tiny-a", || {
        names_in(&state)
            .iter()
            .any(|f| f.starts_with("tiny-a-") && f.ends_with(".drds"))
    });
    common::signal_and_wait(&mut child, "-KILL");
    assert!(
        !out.exists(),
        "a killed ingest left a dataset under the final name"
    );
    assert!(
        names_in(&out_dir).iter().all(|f| f.starts_with('.')),
        "{:?}",
        names_in(&out_dir)
    );

    // The rerun says it resumes, reads only the second campaign again, and writes the
    // same dataset as the uninterrupted ingest.
    restore(&pipe);
    let o = ingest(&[&a, &b], &out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("resuming an interrupted ingest"), "{err}");
    assert!(err.contains("tiny-a: resumed from"), "{err}");
    assert!(!err.contains("tiny-b: resumed"), "{err}");
    let (got, want) = (read(&out), read(&reference));
    assert_eq!(got.campaigns, want.campaigns);
    assert_eq!(got.samples, want.samples);
    assert_eq!(got.cells, want.cells);
    assert_eq!(got.exits, want.exits);
    assert_eq!(
        names_in(&out_dir),
        ["out.drds"],
        "the resume state is removed"
    );
}

#[test]
fn an_interrupted_ingest_of_one_campaign_says_it_starts_over() {
    let tmp = tempfile::tempdir().unwrap();
    let b = campaign(tmp.path(), "tiny-b");
    let reference = tmp.path().join("ref.drds");
    let o = ingest(&[&b], &reference).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let out_dir = tmp.path().join("work");
    std::fs::create_dir_all(&out_dir).unwrap();
    let out = out_dir.join("ref.drds");
    let pipe = b.parent().unwrap().join("frame_10000.dump");
    make_pipe(&pipe);
    let mut child = common::sigint_default(&mut ingest(&[&b], &out))
        .spawn()
        .unwrap();
    let pid = out_dir.join(".ref.drds.ingest").join("pid");
    let me = child.id().to_string();
    wait_for(&mut child, "resume state", || {
        std::fs::read_to_string(&pid).is_ok_and(|p| p == me)
    });
    // Another ingest into the same output while the first one runs is refused.
    let o = ingest(&[&b], &out).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("another derom dem ingest"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // SIGINT: the default action ends the process where it stands.
    let status = common::signal_and_wait(&mut child, "-INT");
    assert!(!status.success());
    assert!(!out.exists());

    restore(&pipe);
    let o = ingest(&[&b], &out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("was interrupted") && err.contains("starting over"),
        "{err}"
    );
    let (got, want) = (read(&out), read(&reference));
    assert_eq!(got.samples, want.samples);
    assert_eq!(got.cells, want.cells);
    assert_eq!(got.exits, want.exits);
    assert_eq!(names_in(&out_dir), ["ref.drds"]);
}
