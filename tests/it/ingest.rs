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
    Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("examples/pets2009/view001.toml")
}

fn ingest_args(max_frames: &str) -> Vec<String> {
    ingest_args_batched(max_frames, "5")
}

fn ingest_args_batched(max_frames: &str, batch_frames: &str) -> Vec<String> {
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
        batch_frames,
        "--json",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

pub(crate) fn summary(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_str(ok(out).trim()).expect("a JSON summary")
}

pub(crate) fn digest(v: &serde_json::Value) -> (i64, i64, i64, i64, String) {
    (
        v["frames"].as_i64().unwrap(),
        v["detections"].as_i64().unwrap(),
        v["track_points"].as_i64().unwrap(),
        v["world_points"].as_i64().unwrap(),
        v["events_sha256"].as_str().unwrap().to_owned(),
    )
}

/// A read-only look at a store's log while another process may be writing it (WAL);
/// `None` while the log does not exist yet or is busy.
fn read_log<T>(
    store: &Path,
    f: impl FnOnce(&rusqlite::Connection) -> rusqlite::Result<T>,
) -> Option<T> {
    let log = store.join("log.sqlite");
    if !log.is_file() {
        return None;
    }
    let conn =
        rusqlite::Connection::open_with_flags(&log, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .ok()?;
    f(&conn).ok()
}

/// The log has every frame of `0..frames` exactly once, and the checkpoints cover them
/// in order without gap or overlap, their counts adding up to the run's rows.
pub(crate) fn assert_no_duplicate_and_no_gap(
    store: &Path,
    frames: i64,
    digest: &(i64, i64, i64, i64, String),
) {
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    let (n, distinct, min, max): (i64, i64, i64, i64) = conn
        .query_row(
            "SELECT count(*), count(DISTINCT frame_index), min(frame_index), max(frame_index) FROM frames",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
        )
        .unwrap();
    assert_eq!(
        (n, distinct, min, max),
        (frames, frames, 0, frames - 1),
        "frames: count, distinct, min, max"
    );
    let mut stmt = conn
        .prepare(
            "SELECT batch_index, first_frame_index, last_frame_index, frames, detections, track_points, world_points \
             FROM run_checkpoints ORDER BY batch_index",
        )
        .unwrap();
    let checkpoints: Vec<[i64; 7]> = stmt
        .query_map([], |r| {
            Ok([
                r.get(0)?,
                r.get(1)?,
                r.get(2)?,
                r.get(3)?,
                r.get(4)?,
                r.get(5)?,
                r.get(6)?,
            ])
        })
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let mut next_frame = 0;
    let mut sums = [0i64; 4];
    for (i, c) in checkpoints.iter().enumerate() {
        assert_eq!(
            c[0], i as i64,
            "checkpoint batch indices are contiguous: {checkpoints:?}"
        );
        assert_eq!(
            c[1], next_frame,
            "checkpoint {i} starts where the previous ended: {checkpoints:?}"
        );
        assert_eq!(
            c[3],
            c[2] - c[1] + 1,
            "checkpoint {i} holds its whole frame range"
        );
        next_frame = c[2] + 1;
        for (sum, v) in sums.iter_mut().zip(&c[3..]) {
            *sum += v;
        }
    }
    assert_eq!(next_frame, frames, "the checkpoints cover every frame");
    assert_eq!(
        sums,
        [digest.0, digest.1, digest.2, digest.3],
        "checkpoint counts add up to the run's rows"
    );
}

/// No temporary or unlisted Parquet file is left under the store's segment folders.
pub(crate) fn assert_only_listed_segments(store: &Path) {
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    let mut stmt = conn.prepare("SELECT path FROM segments").unwrap();
    let listed: std::collections::HashSet<PathBuf> = stmt
        .query_map([], |r| r.get::<_, String>(0))
        .unwrap()
        .map(|p| store.join("segments").join(p.unwrap()))
        .collect();
    let mut stack = vec![store.join("segments")];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries {
            let path = e.unwrap().path();
            if path.is_dir() {
                // The dataset's `_manifest/` files name segments; they are not segments.
                if path.file_name() != Some(std::ffi::OsStr::new("_manifest")) {
                    stack.push(path);
                }
            } else {
                assert!(
                    listed.contains(&path),
                    "{} is not in the manifest",
                    path.display()
                );
            }
        }
    }
}

/// SIGKILL at ≥ 20 seeded points of repeated attempts, then resume: the final event set is
/// that of an uninterrupted run (counts, content digest, the sealed positions), with every
/// frame once and contiguous checkpoints.
///
/// The clip is vtest.avi's first 60 frames with the CNN (YOLOX-nano) in batches of 3
/// frames: 20 checkpoints. The CNN rather than the motion detector because a resume
/// depends on ONNX Runtime giving the same detections in a new process. Each attempt is
/// killed in one of three ways, chosen by the seed: (a) at a seeded fraction of the
/// uninterrupted run's measured wall time, which spreads kills over start-up, model
/// loading, the replay of committed frames and new batches; (b) once a seeded number of
/// further batches is committed, plus a seeded delay shorter than a batch, so kills land
/// inside a batch; (c) once per round, when the log is nearly full, after every batch is
/// committed plus a seeded delay: inside the completion record or the seal; later attempts
/// of that round are not killed. Attempts go on until the run
/// completes (an attempt outlived its kill time); then the store is resumed and compared
/// with the reference, and a new round starts on a fresh store until the kills add up.
#[test]
fn killed_ingests_resume_to_the_uninterrupted_event_set() {
    const FRAMES: i64 = 60;
    const BATCH_FRAMES: i64 = 3;
    const KILLS: usize = 20;
    let dir = tempfile::tempdir().unwrap();
    let args = ingest_args_batched(&FRAMES.to_string(), &BATCH_FRAMES.to_string());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let positions_sql =
        "SELECT object_id, class, t_s, x_m, y_m FROM positions ORDER BY object_id, t_s";

    let reference_store = dir.path().join("reference");
    let t0 = Instant::now();
    let reference = summary(&crosswatch(&reference_store, &args));
    let full_run = t0.elapsed();
    assert_eq!(reference["frames"], FRAMES);
    assert!(
        reference["track_points"].as_i64().unwrap() > FRAMES,
        "{reference}"
    );
    assert_eq!(reference["track_points"], reference["world_points"]);
    let again = summary(&crosswatch(&reference_store, &args));
    assert!(
        again["status"].as_str().unwrap().contains("nothing added"),
        "{again}"
    );
    assert_eq!(digest(&again), digest(&reference), "re-ingest adds nothing");
    let reference_positions = query_json(&reference_store, positions_sql);
    assert_eq!(
        reference_positions.len() as i64,
        reference["world_points"].as_i64().unwrap()
    );

    let total_batches = FRAMES / BATCH_FRAMES;
    let batch_ms = (full_run.as_millis() as u64 / total_batches as u64).max(5);
    let mut seed: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    // (round, mode, ms after spawn, checkpoints before, checkpoints at the kill)
    let mut kills: Vec<(u32, char, u128, i64, i64)> = Vec::new();
    let (mut attempts, mut rounds) = (0, 0u32);
    while kills.len() < KILLS && rounds < 8 {
        rounds += 1;
        let store = dir.path().join(format!("killed-{rounds}"));
        let checkpoints = || -> i64 {
            read_log(&store, |c| {
                c.query_row("SELECT count(*) FROM run_checkpoints", [], |r| r.get(0))
            })
            .unwrap_or(0)
        };
        let completed = || -> bool {
            read_log(&store, |c| {
                c.query_row(
                    "SELECT count(*) > 0 FROM run_outcomes WHERE outcome = 'completed'",
                    [],
                    |r| r.get(0),
                )
            })
            .unwrap_or(false)
        };
        let mut end_phase_killed = false;
        while kills.len() < KILLS + 2 && attempts < 6 * KILLS && !completed() {
            attempts += 1;
            let before = checkpoints();
            // The end phase once per round, when the log is nearly full; after that the
            // attempt runs to its end, so a round cannot spin on kills at start-up.
            let mode = if before >= total_batches - 2 {
                if end_phase_killed {
                    'r'
                } else {
                    end_phase_killed = true;
                    'c'
                }
            } else if next() % 2 == 0 {
                'a'
            } else {
                'b'
            };
            let spawned = Instant::now();
            let mut child = Command::new(env!("CARGO_BIN_EXE_crosswatch"))
                .arg("--store")
                .arg(&store)
                .args(&args)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            let deadline = spawned + full_run * 20;
            let running = |child: &mut std::process::Child| child.try_wait().unwrap().is_none();
            match mode {
                'a' => {
                    let fraction = 0.02 + 0.88 * (next() % 1000) as f64 / 1000.0;
                    let at = spawned + full_run.mul_f64(fraction);
                    while running(&mut child) && Instant::now() < at {
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
                'b' => {
                    let target = (before + 1 + (next() % 3) as i64).min(total_batches - 1);
                    while running(&mut child) && checkpoints() < target && Instant::now() < deadline
                    {
                        std::thread::sleep(Duration::from_millis(2));
                    }
                    std::thread::sleep(Duration::from_millis(next() % batch_ms));
                }
                'r' => {
                    while running(&mut child) && Instant::now() < deadline {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    assert!(!running(&mut child), "an unkilled attempt outlived 20 runs");
                }
                _ => {
                    while running(&mut child)
                        && checkpoints() < total_batches
                        && Instant::now() < deadline
                    {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                    std::thread::sleep(Duration::from_millis(next() % 40));
                }
            }
            if running(&mut child) {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
                kills.push((
                    rounds,
                    mode,
                    spawned.elapsed().as_millis(),
                    before,
                    checkpoints(),
                ));
            } else {
                assert!(
                    child.wait().unwrap().success(),
                    "an unkilled attempt failed"
                );
            }
        }
        // Resume to the end; the result is the uninterrupted run's.
        let resumed = summary(&crosswatch(&store, &args));
        let landed = kills.iter().filter(|k| k.0 == rounds).count();
        assert_eq!(
            digest(&resumed),
            digest(&reference),
            "round {rounds}, after {landed} kills"
        );
        assert_no_duplicate_and_no_gap(&store, FRAMES, &digest(&reference));
        assert_eq!(
            query_json(&store, positions_sql),
            reference_positions,
            "round {rounds}: sealed positions"
        );
        assert_only_listed_segments(&store);
        let check = ok(&crosswatch(&store, &["check"]));
        assert!(check.contains("consistent"), "{check}");
    }
    eprintln!(
        "{} kills in {attempts} attempts and {rounds} rounds (uninterrupted run {:.2} s); \
         (round, mode, ms, checkpoints before → at the kill): {kills:?}",
        kills.len(),
        full_run.as_secs_f64()
    );
    assert!(
        kills.len() >= KILLS,
        "only {} kills landed while an ingest was running: {kills:?}",
        kills.len()
    );
    let progressed = kills.iter().filter(|k| k.4 > k.3).count();
    let in_replay = kills.iter().filter(|k| k.4 == k.3).count();
    assert!(
        progressed >= 3 && in_replay >= 2,
        "kills should land both after new batches ({progressed}) and before any ({in_replay}): {kills:?}"
    );
}

#[test]
fn ingested_tracks_export_to_mot_and_map_to_walking_speeds() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let args = ingest_args("120");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let s = summary(&crosswatch(&store, &args));
    let run = s["run_id"].as_i64().unwrap().to_string();
    // The run is listed with its frames, objects and outcome, and its calibration is
    // a table a result can be joined to.
    let runs = ok(&crosswatch(&store, &["runs", "--format", "json"]));
    let runs: Vec<serde_json::Value> = runs
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    assert_eq!(runs[0]["run_id"], s["run_id"]);
    assert_eq!(runs[0]["kind"], "ingest_video");
    assert_eq!(runs[0]["frames"], 120);
    assert_eq!(runs[0]["status"], "completed");
    assert!(runs[0]["objects"].as_i64().unwrap() > 0);
    assert!(
        runs[0]["source_path"]
            .as_str()
            .unwrap()
            .ends_with("vtest.avi")
    );
    let joined = query_json(
        &store,
        "SELECT c.camera, count(*) AS n FROM world_points w \
         JOIN calibrations c ON c.calibration_id = w.calibration_id GROUP BY c.camera",
    );
    assert_eq!(joined.len(), 1, "{joined:?}");
    assert_eq!(joined[0]["n"], s["world_points"]);
    let table = ok(&crosswatch(&store, &["runs"]));
    assert!(
        table.contains("ingest_video") && table.contains("completed"),
        "{table}"
    );
    assert!(!table.contains("params_json"), "{table}");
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

/// Every logged world point means the road user's footprint centre: its track point's
/// decision point mapped through the calibration and moved the class's half depth along the
/// view, when ingested and again when a calibration of another scale re-projects it.
#[test]
fn world_points_are_footprint_centres_at_ingest_and_after_re_projection() {
    use crosswatch_geometry::CameraFile;
    use crosswatch_schema::RoadUserClass;

    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let write_camera = |name: &str, scale: f64| {
        let path = dir.path().join(name);
        std::fs::write(
            &path,
            format!(
                "id = \"view001\"\nsite = \"pets-f\"\nwidth_px = 768\nheight_px = 576\nfps = 7.0\n\
                 homography = [[{scale:?}, 0.0, 0.0], [0.0, {:?}, 28.8], [0.0, 0.0, 1.0]]\n",
                -scale
            ),
        )
        .unwrap();
        path
    };
    let (first, second) = (write_camera("f1.toml", 0.05), write_camera("f2.toml", 0.04));
    let video = shared_data("video/vtest.avi");
    ok(&crosswatch(
        &store,
        &[
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            first.to_str().unwrap(),
            "--motion-only",
            "--max-frames",
            "30",
        ],
    ));
    ok(&crosswatch(
        &store,
        &["calibrate", "add", "--camera", second.to_str().unwrap()],
    ));
    ok(&crosswatch(&store, &["derive"]));
    let log = rusqlite::Connection::open_with_flags(
        store.join("log.sqlite"),
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
    )
    .unwrap();
    let mut rows = log
        .prepare(
            "SELECT w.calibration_id, o.class, p.foot_u_px, p.foot_v_px, w.x_m, w.y_m \
             FROM world_points w JOIN objects o ON o.object_id = w.object_id \
             JOIN track_points p ON p.object_id = w.object_id AND p.t_s = w.t_s \
             ORDER BY w.calibration_id",
        )
        .unwrap();
    let points: Vec<(i64, String, [f64; 2], [f64; 2])> = rows
        .query_map([], |r| {
            Ok((
                r.get(0)?,
                r.get(1)?,
                [r.get(2)?, r.get(3)?],
                [r.get(4)?, r.get(5)?],
            ))
        })
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let calibrations: Vec<i64> = {
        let mut ids: Vec<i64> = points.iter().map(|p| p.0).collect();
        ids.dedup();
        ids
    };
    assert_eq!(calibrations.len(), 2, "ingested and re-projected points");
    let mappers = [first, second].map(|f| CameraFile::load(&f).unwrap().mapper);
    let mut moved = 0;
    for (calibration, class, foot_px, logged_m) in &points {
        let mapper = &mappers[usize::from(*calibration != calibrations[0])];
        let half_depth_m = class
            .parse::<RoadUserClass>()
            .unwrap()
            .footprint_half_depth_m();
        let expected = mapper.footprint_centre_m(*foot_px, half_depth_m).unwrap();
        let near = mapper.pixel_to_ground(*foot_px).unwrap();
        let error = (expected[0] - logged_m[0]).hypot(expected[1] - logged_m[1]);
        assert!(
            error < 1e-9,
            "{class} at {foot_px:?}: logged {logged_m:?}, expected {expected:?}"
        );
        let beyond = (near[0] - logged_m[0]).hypot(near[1] - logged_m[1]);
        assert!(
            (beyond - half_depth_m).abs() < 1e-9,
            "{beyond} m beyond the decision point"
        );
        moved += 1;
    }
    assert!(moved > 20, "{moved} points checked");
}

/// A new calibration under which some decision points lie above the horizon: those are
/// left out and counted, the rest re-projected, and the next derive does not re-project
/// the run again.
#[test]
fn a_calibration_with_points_above_its_horizon_reprojects_the_rest_once() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let camera = |name: &str, calibration: &str| {
        let path = dir.path().join(name);
        std::fs::write(
            &path,
            format!(
                "id = \"view001\"\nsite = \"pets-h\"\nwidth_px = 768\nheight_px = 576\nfps = 7.0\n{calibration}"
            ),
        )
        .unwrap();
        path
    };
    let first = camera(
        "h.toml",
        "homography = [[0.05, 0.0, 0.0], [0.0, -0.05, 28.8], [0.0, 0.0, 1.0]]\n",
    );
    // 10 m up, looking level along +y: the horizon is the image's middle row (v = 288).
    let level = camera(
        "level.toml",
        "[pinhole]\nfx = 800.0\nfy = 800.0\ncx = 384.0\ncy = 288.0\n\
         rvec = [1.5707963267948966, 0.0, 0.0]\ntvec_m = [0.0, 10.0, 0.0]\n",
    );
    let video = shared_data("video/vtest.avi");
    ok(&crosswatch(
        &store,
        &[
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            first.to_str().unwrap(),
            "--motion-only",
            "--max-frames",
            "40",
        ],
    ));
    let count = |sql: &str| -> u64 {
        let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
        conn.query_row(sql, [], |r| r.get::<_, i64>(0)).unwrap() as u64
    };
    let tracked = count("SELECT count(*) FROM track_points");
    let above = count("SELECT count(*) FROM track_points WHERE foot_v_px <= 288");
    assert!(above > 0 && above < tracked, "{above} of {tracked}");
    ok(&crosswatch(
        &store,
        &["calibrate", "add", "--camera", level.to_str().unwrap()],
    ));
    let derived = ok(&crosswatch(&store, &["derive"]));
    let expected = format!(
        "re-projected run 1 with calibration version 2: {} world points; {above} track points left out",
        tracked - above
    );
    assert!(
        derived.contains(&expected),
        "{derived}\n(expected {expected})"
    );
    let again = ok(&crosswatch(&store, &["derive"]));
    assert!(!again.contains("re-projected"), "{again}");
    assert_eq!(
        count("SELECT count(*) FROM world_points WHERE calibration_id = 2"),
        tracked - above
    );
    assert_eq!(
        count("SELECT unmappable_points FROM reprojections WHERE calibration_id = 2"),
        above
    );
    ok(&crosswatch(&store, &["check"]));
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

#[test]
fn a_camera_id_that_cannot_name_a_partition_is_refused_before_anything_is_logged() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    // The example camera with the id "north 1" (and its Tsai file by absolute path).
    let text = std::fs::read_to_string(camera_file()).unwrap();
    assert!(text.contains("id = \"view001\"") && text.contains("tsai = "));
    let text: String = text
        .lines()
        .map(|l| {
            if l.starts_with("id = ") {
                "id = \"north 1\"".to_owned()
            } else if l.starts_with("tsai = ") {
                format!("tsai = {:?}", shared_data("pets2009/View_001.xml"))
            } else {
                l.to_owned()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let bad = dir.path().join("north1.toml");
    std::fs::write(&bad, text).unwrap();
    let video = shared_data("video/vtest.avi");
    for args in [
        vec![
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            bad.to_str().unwrap(),
            "--motion-only",
            "--max-frames",
            "20",
        ],
        vec!["calibrate", "add", "--camera", bad.to_str().unwrap()],
    ] {
        let out = crosswatch(&store, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("north1.toml") && err.contains("\"north 1\""),
            "{args:?}: {err}"
        );
    }
    // Nothing was logged, so the store is not wedged: an import seals as usual.
    if store.join("log.sqlite").is_file() {
        let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
        for table in ["runs", "calibrations"] {
            let n: i64 = conn
                .query_row(&format!("SELECT count(*) FROM {table}"), [], |r| r.get(0))
                .unwrap();
            assert_eq!(n, 0, "{table}");
        }
    }
    import_pets(&store, "0");
    ok(&crosswatch(&store, &["check"]));
}

/// An MP4 cut with `-c copy` carries an edit list: its header announces the packets of
/// the whole group of pictures it starts inside, but the decoder shows only the frames
/// after the cut point. That is a healthy file, not a truncated one: the run completes,
/// and the log records what the header said, what was decoded and what the container
/// holds (`decode_health`, verdict `header_estimate`).
#[test]
fn an_mp4_whose_header_overcounts_its_frames_ingests_and_records_the_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("source.mp4");
    let cut = dir.path().join("cut.mp4");
    let ffmpeg = |args: &[&str]| {
        let out = Command::new("ffmpeg")
            .args(["-loglevel", "error", "-y"])
            .args(args)
            .output()
            .expect("ffmpeg runs (scripts/setup.sh installs it)");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=320x240:rate=25",
        "-t",
        "8",
        "-c:v",
        "libx264",
        "-g",
        "50",
        "-bf",
        "2",
        "-pix_fmt",
        "yuv420p",
        source.to_str().unwrap(),
    ]);
    ffmpeg(&[
        "-ss",
        "1.0",
        "-i",
        source.to_str().unwrap(),
        "-c",
        "copy",
        "-t",
        "5",
        cut.to_str().unwrap(),
    ]);
    let camera = dir.path().join("cut.toml");
    std::fs::write(
        &camera,
        "id = \"cut\"\nsite = \"synthetic\"\nwidth_px = 320\nheight_px = 240\n\
         homography = [[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 1.0]]\n",
    )
    .unwrap();
    let store = dir.path().join("store");
    let out = ok(&crosswatch(
        &store,
        &[
            "ingest",
            cut.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
            "--motion-only",
        ],
    ));
    assert!(out.contains("overcounts"), "the summary says so: {out}");
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    let (announced, decoded, packets, verdict): (i64, i64, i64, String) = conn
        .query_row(
            "SELECT frames_announced, frames_decoded, packets_demuxed, verdict FROM decode_health",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
        )
        .unwrap();
    assert_eq!(verdict, "header_estimate");
    assert!(
        decoded > 100 && decoded < announced,
        "{decoded} of {announced}"
    );
    assert!(packets >= announced - 1, "the container holds {packets}");
    let frames: i64 = conn
        .query_row("SELECT count(*) FROM frames", [], |r| r.get(0))
        .unwrap();
    assert_eq!(frames, decoded, "every decoded frame is logged");
    let completed: i64 = conn
        .query_row(
            "SELECT count(*) FROM run_outcomes WHERE outcome = 'completed'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(completed, 1);
}

/// `--max-frames` larger than what a truncated file holds does not hide the truncation,
/// and a run stopped by `--max-frames` records the verdict `stopped`, not `whole`.
#[test]
fn max_frames_neither_hides_a_truncation_nor_passes_for_a_whole_file() {
    let dir = tempfile::tempdir().unwrap();
    let original = std::fs::read(shared_data("video/vtest.avi")).unwrap();
    let truncated = dir.path().join("truncated.avi");
    std::fs::write(&truncated, &original[..original.len() * 2 / 5]).unwrap();
    let camera = camera_file();
    let store = dir.path().join("store");
    let ingest = |video: &Path, max_frames: &str| {
        crosswatch(
            &store,
            &[
                "ingest",
                video.to_str().unwrap(),
                "--camera",
                camera.to_str().unwrap(),
                "--motion-only",
                "--max-frames",
                max_frames,
            ],
        )
    };
    let out = ingest(&truncated, "700");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains(truncated.to_str().unwrap())
            && err.contains("truncated or corrupt"),
        "{err}"
    );
    ok(&ingest(&shared_data("video/vtest.avi"), "12"));
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    let verdicts: Vec<(String, i64)> = conn
        .prepare("SELECT verdict, frames_decoded FROM decode_health ORDER BY decode_health_id")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(verdicts.len(), 2, "{verdicts:?}");
    assert_eq!(verdicts[0].0, "truncated");
    assert!(verdicts[0].1 > 100 && verdicts[0].1 < 795, "{verdicts:?}");
    assert_eq!(verdicts[1].0, "stopped");
}
