//! End-to-end tests of the `crosswatch` binary on the shared sample data.

mod browser;
mod calibrate;
mod cli;
mod concurrency;
mod corrupt;
mod crash;
mod dataset;
mod export;
mod ingest;
mod layering;
mod live;
mod movements;
mod multicam;
mod recordings;
mod report;
mod s3;
mod serve;
mod spark;
/// The WebDriver client the dashboard bench uses too (one file, two crates).
#[path = "../../bench/src/webdriver.rs"]
mod webdriver;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `../shared/data` beside the repository; a test that needs it fails clearly without it.
pub fn shared_data(relative: &str) -> PathBuf {
    let path = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../shared/data")
    .join(relative);
    assert!(
        path.exists(),
        "{} is missing: the tests need the shared data folder beside the repository",
        path.display()
    );
    path
}

/// Runs the binary against a store folder.
/// Imports the PETS 2009 S2.L1 ground-plane trajectories as site `pets2009`, t = 0 at
/// `start` (Unix seconds or RFC 3339).
pub fn import_pets(store: &Path, start: &str) -> String {
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    ok(&crosswatch(
        store,
        &[
            "import",
            "trajectories",
            csv.to_str().unwrap(),
            "--site",
            "pets2009",
            "--start",
            start,
        ],
    ))
}

pub fn crosswatch(store: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_crosswatch"))
        .arg("--store")
        .arg(store)
        .args(args)
        .env_remove("CROSSWATCH_STORE")
        .output()
        .expect("the crosswatch binary runs")
}

pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "crosswatch failed ({}):\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

pub fn query_json(store: &Path, sql: &str) -> Vec<serde_json::Value> {
    let out = ok(&crosswatch(store, &["query", "--format", "json", sql]));
    out.lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect()
}
