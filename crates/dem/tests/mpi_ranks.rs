//! Results do not depend on the number of MPI processes: the `slabs` example (built by the
//! test, in its profile) run under `mpirun -np 2` and `-np 3` (more
//! processes than cores is fine) prints the hashes of the run in one process, bitwise: of
//! the state, of the whole final snapshot (every grain's state and counters, the places of
//! the last neighbor build, the contact records) and of the diagnostics (flow-plane
//! crossings, collision intervals, ended contacts). Also when the split run starts from a
//! one-process snapshot, resumes from its own snapshot on another number of processes, or
//! is unsplit after each of several runs (`HOPPERFLOW_SLABS_MODE`, see the example).
//! `HOPPERFLOW_MPIRUN` names the launcher (default: `mpirun.mpich` where it exists, else
//! `mpirun`), `HOPPERFLOW_MPI_RANKS` the process counts (default "2 3").
#![cfg(feature = "mpi")]

use std::path::PathBuf;
use std::process::Command;

/// The example, built afresh (`cargo test` does not rebuild examples it only compiles
/// for checking) in this test's profile: target/<profile>/deps/mpi_ranks-<hash> ->
/// target/<profile>/examples/slabs.
fn example() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let exe = std::env::current_exe().expect("test executable");
            let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
            let mut build = Command::new(env!("CARGO"));
            build.args(["build", "-p", "hopperflow-dem", "--features", "mpi"]);
            build.args(["--example", "slabs"]);
            if dir.file_name().is_some_and(|n| n == "release") {
                build.arg("--release");
            }
            let status = build.status().expect("run cargo build");
            assert!(status.success(), "building the slabs example failed");
            dir.join("examples").join("slabs")
        })
        .clone()
}

fn launcher() -> String {
    if let Ok(m) = std::env::var("HOPPERFLOW_MPIRUN") {
        return m;
    }
    let has = |c: &str| {
        Command::new("sh")
            .args(["-c", &format!("command -v {c}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if has("mpirun.mpich") {
        "mpirun.mpich".into()
    } else {
        "mpirun".into()
    }
}

/// The lines of hashes the example prints (state, snapshot, diagnostics).
fn hashes_of(out: std::process::Output, what: &str) -> Vec<String> {
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{what} failed: {}\n{text}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<String> = ["state hash ", "snapshot hash ", "diagnostics hash "]
        .iter()
        .map(|h| {
            text.lines()
                .find(|l| l.starts_with(h))
                .unwrap_or_else(|| panic!("{what}: no {h}in\n{text}"))
                .to_string()
        })
        .collect();
    eprintln!("{what}: {}", text.lines().next().unwrap_or(""));
    lines
}

/// The hashes of `args` run in one process, and under `mpirun -np N` for each N of
/// `HOPPERFLOW_MPI_RANKS` (with THREADS threads each), the split run reached as `mode`
/// says (`HOPPERFLOW_SLABS_MODE`; "" a plain split run): all must agree.
fn agree(args: &[&str], threads: &str, env: &[(&str, &str)], mode: &str) {
    let ex = example();
    assert!(ex.exists(), "{} not built", ex.display());
    let one = Command::new(&ex)
        .args(args)
        .arg("1")
        .args(extra(args))
        .envs(env.iter().copied())
        .env("HOPPERFLOW_ONE_PROCESS", "1")
        .output()
        .expect("run the example");
    let want = hashes_of(one, "one process");
    eprintln!("  {}", want.join("\n  "));
    let ranks = std::env::var("HOPPERFLOW_MPI_RANKS").unwrap_or_else(|_| "2 3".into());
    for np in ranks.split_whitespace() {
        let out = Command::new(launcher())
            .args(["-np", np])
            .arg(&ex)
            .args(args)
            .arg(threads)
            .args(extra(args))
            .envs(env.iter().copied())
            .env("HOPPERFLOW_SLABS_MODE", mode)
            .output()
            .expect("run mpirun");
        let what = format!("{np} processes, {threads} threads each, mode {mode:?}");
        let got = hashes_of(out, &what);
        for (g, w) in got.iter().zip(&want) {
            assert_eq!(g, w, "{what} against one process ({args:?})");
        }
    }
}

/// The data file and grain count for `cone`.
fn extra(args: &[&str]) -> Vec<String> {
    if args[0] == "cone" {
        vec![data().display().to_string(), "6000".into()]
    } else {
        Vec::new()
    }
}

fn data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/reference/hopper_settled_N40000.data")
}

const TUBE_ENV: [(&str, &str); 2] = [
    ("HOPPERFLOW_BLOCK_GRAINS", "200"),
    ("HOPPERFLOW_MIN_GRAINS_PER_THREAD", "0"),
];
const CONE_ENV: [(&str, &str); 1] = [("HOPPERFLOW_BLOCK_GRAINS", "500")];

fn check_data() {
    assert!(
        data().exists(),
        "the shared packing {} is missing",
        data().display()
    );
}

/// The tube (periodic along z, a cylinder wall, grains thrown at random: 6 neighbor builds
/// in 600 steps, grains crossing slabs and the periodic boundary), 2 threads per process.
#[test]
fn a_gas_in_a_periodic_tube_does_not_depend_on_the_number_of_processes() {
    agree(&["tube", "600"], "2", &TUBE_ENV, "");
}

/// A dense packing flowing out of the hopper (the shared packing's 6000 lowest grains), in
/// work blocks of 500 grains, so that a grain's many contacts are summed over several
/// blocks held by different processes: the one-process order is what the slabs must keep
/// (with each process's own blocks instead, this test fails).
#[test]
fn a_dense_hopper_flow_does_not_depend_on_the_number_of_processes() {
    check_data();
    agree(&["cone", "300"], "1", &CONE_ENV, "");
}

/// A split run that starts from a one-process snapshot taken mid-run (lists valid, built
/// 250 steps earlier than the split) continues as the one process would have (splitting
/// with a fresh neighbor build at the current positions instead, this test fails).
#[test]
fn a_split_run_resumes_a_one_process_snapshot_bitwise() {
    agree(&["tube", "600"], "2", &TUBE_ENV, "restore:250");
    check_data();
    agree(&["cone", "300"], "1", &CONE_ENV, "restore:120");
}

/// A split run's snapshot resumes on another number of processes (N - 1: alone for N = 2).
#[test]
fn a_split_run_resumes_on_another_number_of_processes_bitwise() {
    agree(&["tube", "600"], "2", &TUBE_ENV, "recount:250");
    check_data();
    agree(&["cone", "300"], "1", &CONE_ENV, "recount:120");
}

/// Runs each followed by `unsplit` (every process holding the whole state between them,
/// as the Python binding does) are the one-process run.
#[test]
fn runs_unsplit_after_each_are_the_one_process_run() {
    agree(&["tube", "600"], "2", &TUBE_ENV, "unsplit:4");
    check_data();
    agree(&["cone", "300"], "1", &CONE_ENV, "unsplit:3");
}
