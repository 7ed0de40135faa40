//! Video ingest end to end on vtest.avi (PETS 2009 S2.L1 View 001): idempotent
//! re-ingest, and SIGKILL at random points followed by resume giving exactly the
//! event set of an uninterrupted run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::*;

fn ort_lib() -> String {
    std::env::var("CROSSWATCH_ORT_LIB").unwrap_or_else(|_| {
        panic!("CROSSWATCH_ORT_LIB is not set: run the tests through scripts/test.sh")
    })
}

fn camera_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/pets2009/view001.toml")
}

fn ingest_args(max_frames: &str) -> Vec<String> {
    [
        "ingest",
        shared_data("video/vtest.avi").to_str().unwrap(),
        "--camera",
        camera_file().to_str().unwrap(),
        "--model",
        shared_data("models/yolox_nano_416.onnx").to_str().unwrap(),
        "--ort-lib",
        &ort_lib(),
        "--max-frames",
        max_frames,
        "--batch-frames",
        "5",
        "--json",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn summary(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_str(ok(out).trim()).expect("a JSON summary")
}

fn digest(v: &serde_json::Value) -> (i64, i64, i64, i64, String) {
    (
        v["frames"].as_i64().unwrap(),
        v["detections"].as_i64().unwrap(),
        v["track_points"].as_i64().unwrap(),
        v["world_points"].as_i64().unwrap(),
        v["events_sha256"].as_str().unwrap().to_owned(),
    )
}

#[test]
fn killed_ingests_resume_to_the_uninterrupted_event_set() {
    let dir = tempfile::tempdir().unwrap();
    let args = ingest_args("40");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();

    let reference_store = dir.path().join("reference");
    let t0 = Instant::now();
    let reference = summary(&crosswatch(&reference_store, &args));
    let full_run = t0.elapsed();
    assert_eq!(reference["frames"], 40);
    assert!(
        reference["track_points"].as_i64().unwrap() > 40,
        "{reference}"
    );
    assert_eq!(reference["track_points"], reference["world_points"]);
    let again = summary(&crosswatch(&reference_store, &args));
    assert!(
        again["status"].as_str().unwrap().contains("nothing added"),
        "{again}"
    );
    assert_eq!(digest(&again), digest(&reference), "re-ingest adds nothing");

    // Kill at seeded random points of each attempt, then let the last attempt finish.
    let killed_store = dir.path().join("killed");
    let mut seed: u64 = 0x2545_f491_4f6c_dd1d;
    let mut effective_kills = 0;
    for _ in 0..4 {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let fraction = 0.15 + (seed % 1000) as f64 / 1000.0 * 0.8;
        let mut child = Command::new(env!("CARGO_BIN_EXE_crosswatch"))
            .arg("--store")
            .arg(&killed_store)
            .args(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(full_run.mul_f64(fraction).max(Duration::from_millis(50)));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL
            effective_kills += 1;
        }
        child.wait().unwrap();
    }
    assert!(
        effective_kills >= 1,
        "no kill landed while the ingest was running"
    );
    let resumed = summary(&crosswatch(&killed_store, &args));
    assert_eq!(
        digest(&resumed),
        digest(&reference),
        "after {effective_kills} kills"
    );
    let check = ok(&crosswatch(&killed_store, &["check"]));
    assert!(check.contains("consistent"), "{check}");
}

#[test]
fn ingested_tracks_export_to_mot_and_map_to_walking_speeds() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let args = ingest_args("120");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let s = summary(&crosswatch(&store, &args));
    let run = s["run_id"].as_i64().unwrap().to_string();
    let mot = dir.path().join("pred.txt");
    ok(&crosswatch(
        &store,
        &[
            "export",
            "mot",
            "--run",
            &run,
            "--class",
            "pedestrian",
            "--out",
            mot.to_str().unwrap(),
        ],
    ));
    let lines = std::fs::read_to_string(&mot).unwrap();
    assert!(
        lines.lines().count() > 200,
        "{} boxes",
        lines.lines().count()
    );
    // The world points are positions: derive and look at the walking speeds (PETS at 7 fps).
    ok(&crosswatch(
        &store,
        &["derive", "--set", "speed.window_s=1.0"],
    ));
    let med = query_json(
        &store,
        "SELECT median(speed_mps) AS m FROM speeds WHERE class = 'pedestrian' AND speed_mps IS NOT NULL",
    );
    let m = med[0]["m"].as_f64().unwrap();
    assert!((0.5..2.0).contains(&m), "median pedestrian speed {m} m/s");
}
