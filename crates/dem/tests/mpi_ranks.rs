//! Results do not depend on the number of MPI processes: the `slabs` example (built by
//! `cargo test --features mpi` beside this test) run under `mpirun -np 2` and `-np 3` (more
//! processes than cores is fine) prints the state hash of the run in one process, bitwise.
//! `HOPPERFLOW_MPIRUN` names the launcher (default: `mpirun.mpich` where it exists, else
//! `mpirun`), `HOPPERFLOW_MPI_RANKS` the process counts (default "2 3").
#![cfg(feature = "mpi")]

use std::path::PathBuf;
use std::process::Command;

fn example() -> PathBuf {
    // target/<profile>/deps/mpi_ranks-<hash> -> target/<profile>/examples/slabs
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    dir.join("examples").join("slabs")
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

fn hash_of(out: std::process::Output, what: &str) -> String {
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{what} failed: {}\n{text}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let line = text
        .lines()
        .find(|l| l.starts_with("state hash "))
        .unwrap_or_else(|| panic!("{what}: no state hash in\n{text}"));
    eprintln!("{what}: {}", text.lines().next().unwrap_or(""));
    line["state hash ".len()..].to_string()
}

#[test]
fn the_state_hash_does_not_depend_on_the_number_of_processes() {
    let ex = example();
    assert!(ex.exists(), "{} not built", ex.display());
    let steps = "600";
    let one = Command::new(&ex)
        .args(["tube", steps, "1"])
        .env("HOPPERFLOW_ONE_PROCESS", "1")
        .output()
        .expect("run the example");
    let want = hash_of(one, "one process");
    let ranks = std::env::var("HOPPERFLOW_MPI_RANKS").unwrap_or_else(|_| "2 3".into());
    for np in ranks.split_whitespace() {
        let out = Command::new(launcher())
            .args(["-np", np])
            .arg(&ex)
            .args(["tube", steps, "1"])
            .output()
            .expect("run mpirun");
        let got = hash_of(out, &format!("{np} processes"));
        assert_eq!(got, want, "{np} processes against one");
    }
}
