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

    // Kill each attempt once a seeded number of further batches is committed, plus a
    // seeded delay so that kills land anywhere inside a batch; then let one finish.
    let killed_store = dir.path().join("killed");
    let checkpoints = || -> i64 {
        let log = killed_store.join("log.sqlite");
        let Ok(conn) =
            rusqlite::Connection::open_with_flags(&log, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        else {
            return 0;
        };
        conn.query_row("SELECT count(*) FROM run_checkpoints", [], |r| r.get(0))
            .unwrap_or(0)
    };
    let mut seed: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let mut effective_kills = 0;
    for _ in 0..4 {
        let target = (checkpoints() + 1 + (next() % 2) as i64).min(7);
        let extra = Duration::from_millis(next() % 40);
        let mut child = Command::new(env!("CARGO_BIN_EXE_crosswatch"))
            .arg("--store")
            .arg(&killed_store)
            .args(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + full_run * 20;
        while child.try_wait().unwrap().is_none()
            && checkpoints() < target
            && Instant::now() < deadline
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        std::thread::sleep(extra);
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL
            effective_kills += 1;
        }
        child.wait().unwrap();
    }
    assert!(
        effective_kills >= 3,
        "only {effective_kills} kills landed while the ingest was running"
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
    // The annotated video carries every track point as a box coloured by its risk level.
    let video = dir.path().join("annotated.avi");
    let out = ok(&crosswatch(
        &store,
        &[
            "render",
            "--run",
            &run,
            "--out",
            video.to_str().unwrap(),
            "--max-frames",
            "120",
        ],
    ));
    let expected = format!("120 frames, {} boxes", s["track_points"]);
    assert!(out.contains(&expected), "{out} (expected {expected})");
    assert!(!out.contains("grey"), "risk levels are derived: {out}");
}

/// Image-space track points are facts: a corrected calibration moves the positions on
/// the next derive, without re-ingesting, and the old positions stay queryable.
#[test]
fn a_corrected_calibration_moves_positions_without_reingest() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let write_camera = |name: &str, x_offset_m: f64| {
        let path = dir.path().join(name);
        std::fs::write(
            &path,
            format!(
                "id = \"view001\"\nsite = \"pets-h\"\nwidth_px = 768\nheight_px = 576\nfps = 7.0\n\
                 homography = [[0.05, 0.0, {x_offset_m:?}], [0.0, -0.05, 28.8], [0.0, 0.0, 1.0]]\n"
            ),
        )
        .unwrap();
        path
    };
    let first = write_camera("h1.toml", 0.0);
    let corrected = write_camera("h2.toml", 2.0);
    let video = shared_data("video/vtest.avi");
    let s = ok(&crosswatch(
        &store,
        &[
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            first.to_str().unwrap(),
            "--motion-only",
            "--max-frames",
            "30",
            "--json",
        ],
    ));
    assert!(s.contains("\"run_id\""), "{s}");
    let before = query_json(
        &store,
        "SELECT object_id, t_s, x_m, y_m FROM positions ORDER BY object_id, t_s",
    );
    assert!(before.len() > 10, "{} positions", before.len());

    let added = ok(&crosswatch(
        &store,
        &["calibrate", "add", "--camera", corrected.to_str().unwrap()],
    ));
    assert!(added.contains("version 2 (new)"), "{added}");
    let derived = ok(&crosswatch(&store, &["derive"]));
    assert!(
        derived.contains("re-projected run 1 with calibration version 2"),
        "{derived}"
    );
    let after = query_json(
        &store,
        "SELECT object_id, t_s, x_m, y_m FROM positions ORDER BY object_id, t_s",
    );
    assert_eq!(after.len(), before.len());
    for (b, a) in before.iter().zip(&after) {
        assert_eq!(a["object_id"], b["object_id"]);
        let dx = a["x_m"].as_f64().unwrap() - b["x_m"].as_f64().unwrap();
        let dy = a["y_m"].as_f64().unwrap() - b["y_m"].as_f64().unwrap();
        assert!(
            (dx - 2.0).abs() < 1e-9 && dy.abs() < 1e-9,
            "moved by ({dx}, {dy})"
        );
    }
    // The old positions stay queryable; nothing was re-ingested.
    let versions = query_json(
        &store,
        "SELECT calibration_id, count(*) AS n FROM world_points GROUP BY calibration_id ORDER BY calibration_id",
    );
    assert_eq!(versions.len(), 2);
    assert_eq!(versions[0]["n"], versions[1]["n"]);
    let again = ok(&crosswatch(&store, &["derive"]));
    assert!(!again.contains("re-projected"), "{again}");
    let same = ok(&crosswatch(
        &store,
        &["calibrate", "add", "--camera", corrected.to_str().unwrap()],
    ));
    assert!(same.contains("nothing added"), "{same}");
}

/// A truncated copy and a copy with garbage overwriting its middle: a clear error naming
/// the file, the frames decoded before are committed, the run stays incomplete, and a
/// second attempt neither loses nor duplicates anything.
#[test]
fn truncated_and_corrupt_videos_fail_clearly_and_keep_what_was_committed() {
    let dir = tempfile::tempdir().unwrap();
    let original = std::fs::read(shared_data("video/vtest.avi")).unwrap();
    let truncated = dir.path().join("truncated.avi");
    std::fs::write(&truncated, &original[..original.len() * 2 / 5]).unwrap();
    let garbage = dir.path().join("garbage.avi");
    let mut bytes = original.clone();
    let mid = bytes.len() / 2;
    for (i, b) in bytes[mid..mid + 200_000].iter_mut().enumerate() {
        *b = (i * 7919 % 251) as u8;
    }
    std::fs::write(&garbage, bytes).unwrap();
    let camera = camera_file();
    for video in [&truncated, &garbage] {
        let store = dir.path().join(format!(
            "store-{}",
            video.file_stem().unwrap().to_string_lossy()
        ));
        let args = [
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
            "--motion-only",
            "--batch-frames",
            "50",
        ];
        let counts = || -> (i64, i64, i64) {
            let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
            let q = |sql: &str| conn.query_row(sql, [], |r| r.get::<_, i64>(0)).unwrap();
            (
                q("SELECT count(*) FROM frames"),
                q("SELECT count(*) FROM run_outcomes WHERE outcome = 'failed'"),
                q("SELECT count(*) FROM run_outcomes WHERE outcome = 'completed'"),
            )
        };
        let mut first_frames = 0;
        for attempt in 1..=2 {
            let out = crosswatch(&store, &args);
            assert!(!out.status.success(), "{}: must fail", video.display());
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                err.contains(video.to_str().unwrap()) && err.contains("truncated or corrupt"),
                "{err}"
            );
            let (frames, failed, completed) = counts();
            assert!(frames > 100 && frames < 795, "{frames} frames committed");
            assert_eq!(
                (failed, completed),
                (attempt, 0),
                "the run stays incomplete"
            );
            if attempt == 1 {
                first_frames = frames;
            } else {
                assert_eq!(frames, first_frames, "the second attempt adds no duplicate");
            }
        }
    }
}
