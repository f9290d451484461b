//! Helpers shared by the end-to-end tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};

use dem::synthetic::{dataset, SyntheticSpec};
use dem::Dataset;

/// The `derom` binary under test.
pub fn derom() -> Command {
    Command::new(env!("CARGO_BIN_EXE_derom"))
}

/// A small synthetic dataset (an analytic field named `synthetic-test`, not DEM data) on
/// `mesh` with `samples_per_level` samples per rpm level, written to `dir/synthetic.drds`;
/// returns the dataset as read back from the file (the reference) and the path.
pub fn synthetic(
    dir: &Path,
    mesh: (usize, usize, usize),
    samples_per_level: usize,
) -> (Dataset, PathBuf) {
    let ds = dataset(&SyntheticSpec {
        mesh,
        samples_per_level,
        ..Default::default()
    });
    let p = dir.join("synthetic.drds");
    ds.write(&p).unwrap();
    (Dataset::read(&p).unwrap(), p)
}

/// `derom ARGS` run by bash after the shell commands `setup` (limits, traps), which apply
/// to derom through `exec`.
pub fn derom_after(setup: &str) -> Command {
    let mut c = Command::new("bash");
    c.arg("-c")
        .arg(format!("{setup}; exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_derom"));
    c
}

/// `derom ARGS` under a file-size limit of `kib` KiB (`ulimit -f`), with SIGXFSZ ignored so
/// that a write past the limit fails with `EFBIG` ("File too large") as on a full disk,
/// instead of killing the process.
pub fn derom_with_file_limit(kib: u64) -> Command {
    derom_after(&format!("ulimit -f {kib}; trap '' XFSZ"))
}

/// Names in `dir`, sorted.
pub fn names_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Schedule of the tiny real run in `tests/data/dem` (rpm 0 from 0.1 s, 30 from 0.2 s).
pub const TINY_SCHEDULE: &str =
    "t_end_s = 0.45\n[[step]]\nt_s = 0.1\nrpm = 0.0\n[[step]]\nt_s = 0.2\nrpm = 30.0\n";

/// `tests/data/dem`: real output of the tiny LIGGGHTS deck.
pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dem")
}

/// A campaign folder `dir/name` holding copies of the real frames, log and outflow file,
/// its schedule and its manifest; returns the manifest.
pub fn campaign(dir: &Path, name: &str) -> PathBuf {
    let c = dir.join(name);
    std::fs::create_dir_all(&c).unwrap();
    for f in [
        "frame_2000.dump",
        "frame_4000.dump",
        "frame_10000.dump",
        "log.liggghts",
        "outflow.txt",
    ] {
        std::fs::copy(data_dir().join(f), c.join(f)).unwrap();
    }
    std::fs::write(c.join("s.toml"), TINY_SCHEDULE).unwrap();
    let m = c.join("campaign.toml");
    std::fs::write(
        &m,
        format!(
            "name = \"{name}\"\ngeometry = \"periodic-section\"\ndeck = \"tiny.in\"\n\
             deck_sha256 = \"00\"\nschedule = \"s.toml\"\ndt_s = 5e-5\n\
             dump = \"frame_*.dump\"\nlog = \"log.liggghts\"\noutflow = \"outflow.txt\"\n\
             wall_time_s = 1.0\nseed = 3\nengine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\n\
             command = \"liggghts -in tiny.in\"\nnotes = \"test\"\n"
        ),
    )
    .unwrap();
    m
}

/// `cmd` with SIGINT at its default action in the child. A shell without job control starts
/// background commands with SIGINT ignored, and an ignored signal stays ignored across
/// `exec`, so a test that interrupts its child must reset it to test anything.
pub fn sigint_default(cmd: &mut Command) -> &mut Command {
    use std::os::unix::process::CommandExt;
    // SAFETY: `signal` is async-signal-safe, and the closure runs in the child between
    // fork and exec, touching nothing else.
    unsafe {
        cmd.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        })
    }
}

/// Send `signal` (`-INT`, `-KILL`, ...) to `child` and wait for it at most 60 s; a child
/// that outlives that is killed and the test fails.
pub fn signal_and_wait(child: &mut Child, signal: &str) -> ExitStatus {
    let sig = match signal {
        "-INT" => libc::SIGINT,
        "-KILL" => libc::SIGKILL,
        "-TERM" => libc::SIGTERM,
        other => panic!("unknown signal {other}"),
    };
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    // SAFETY: kill(2) with a pid this test spawned and has not yet reaped.
    let rc = unsafe { libc::kill(pid, sig) };
    assert_eq!(rc, 0, "kill {signal} failed");
    let t0 = std::time::Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if t0.elapsed() > std::time::Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the child did not stop within 60 s of kill {signal}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}
