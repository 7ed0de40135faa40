//! Folder ingest: four consecutive clips of vtest.avi whose names carry their start times
//! make one timeline, whose counts equal those of one ingest of the concatenated video
//! within the road users present at the three boundaries; gaps and overlaps are reported;
//! bad time sources are refused naming the file.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::*;

fn camera_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/pets2009/view001.toml")
}

fn ffmpeg(args: &[&str]) {
    let status = Command::new("ffmpeg")
        .args(["-v", "error", "-y"])
        .args(args)
        .status()
        .expect("ffmpeg runs (scripts/setup.sh installs it)");
    assert!(status.success(), "ffmpeg {args:?}");
}

/// 784 frames of vtest.avi as MJPEG (every frame a key frame, so cuts are frame-exact),
/// four clips of 196 frames (28 s at the camera's 7 fps) named by their start times, and
/// the four concatenated again (the same frames as one file).
fn clips(dir: &Path) -> (Vec<PathBuf>, PathBuf) {
    let full = dir.join("full.avi");
    let vtest = shared_data("video/vtest.avi");
    ffmpeg(&[
        "-i",
        vtest.to_str().unwrap(),
        "-frames:v",
        "784",
        "-c:v",
        "mjpeg",
        "-q:v",
        "3",
        full.to_str().unwrap(),
    ]);
    let mut clips = Vec::new();
    for (i, name) in ["120000", "120028", "120056", "120124"].iter().enumerate() {
        let clip = dir.join(format!("view001_20090331_{name}.avi"));
        ffmpeg(&[
            "-ss",
            &format!("{:.1}", i as f64 * 19.6), // the AVI's 10 fps header
            "-i",
            full.to_str().unwrap(),
            "-frames:v",
            "196",
            "-c",
            "copy",
            clip.to_str().unwrap(),
        ]);
        clips.push(clip);
    }
    let list = dir.join("list.txt");
    let text: String = clips
        .iter()
        .map(|c| format!("file '{}'\n", c.display()))
        .collect();
    std::fs::write(&list, text).unwrap();
    let concat = dir.join("concat.avi");
    ffmpeg(&[
        "-f",
        "concat",
        "-safe",
        "0",
        "-i",
        list.to_str().unwrap(),
        "-c",
        "copy",
        concat.to_str().unwrap(),
    ]);
    (clips, concat)
}

fn one(store: &Path, sql: &str) -> f64 {
    let rows = query_json(store, sql);
    rows[0]
        .as_object()
        .unwrap()
        .values()
        .next()
        .unwrap()
        .as_f64()
        .unwrap_or(0.0)
}

#[test]
fn consecutive_clips_make_one_timeline_with_the_counts_of_the_whole_video() {
    let dir = tempfile::tempdir().unwrap();
    let (clips, concat) = clips(dir.path());
    assert_eq!(clips.len(), 4);
    let camera = camera_file();
    let model = shared_data("models/yolox_nano_416.onnx");
    let ort_lib = std::env::var("CROSSWATCH_ORT_LIB")
        .expect("CROSSWATCH_ORT_LIB is set: run the tests through scripts/test.sh");
    let detector = [
        "--model",
        model.to_str().unwrap(),
        "--ort-lib",
        ort_lib.as_str(),
    ];
    let split = dir.path().join("split");
    let glob = dir.path().join("view001_*.avi");
    let mut args = vec![
        "ingest",
        glob.to_str().unwrap(),
        "--camera",
        camera.to_str().unwrap(),
        "--time-from-name",
        "%Y%m%d_%H%M%S",
    ];
    args.extend(detector);
    let out = ok(&crosswatch(&split, &args));
    assert!(
        out.contains("4 files, 784 frames, 0 gaps, 0 overlaps"),
        "{out}"
    );
    // Again: every file is already logged.
    let again = ok(&crosswatch(&split, &args));
    assert_eq!(again.matches("nothing added").count(), 4, "{again}");

    let whole = dir.path().join("whole");
    let mut args = vec![
        "ingest",
        concat.to_str().unwrap(),
        "--camera",
        camera.to_str().unwrap(),
        "--start",
        "2009-03-31T12:00:00Z",
    ];
    args.extend(detector);
    ok(&crosswatch(&whole, &args));

    // One timeline: the same frames at the same instants.
    let log = |store: &Path| {
        rusqlite::Connection::open_with_flags(
            store.join("log.sqlite"),
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
        )
        .unwrap()
    };
    let times = |store: &Path| -> Vec<i64> {
        let log = log(store);
        let mut stmt = log.prepare("SELECT t_s FROM frames ORDER BY t_s").unwrap();
        stmt.query_map([], |r| r.get::<_, f64>(0))
            .unwrap()
            .map(|t| (t.unwrap() * 1000.0).round() as i64)
            .collect()
    };
    assert_eq!(
        times(&split),
        times(&whole),
        "the clips' frames are the video's, at its times"
    );
    let detections = |store: &Path| -> i64 {
        log(store)
            .query_row("SELECT count(*) FROM detections", [], |r| r.get(0))
            .unwrap()
    };
    assert_eq!(
        detections(&split),
        detections(&whole),
        "the detector sees the same frames"
    );

    // The counts, within the road users present at the boundaries: each of them is two
    // users in the clips (one per file), and loses the frames its new track needs to be
    // confirmed.
    let spanning: i64 = [28.0, 56.0, 84.0]
        .iter()
        .map(|b| {
            log(&whole)
                .query_row(
                    "SELECT count(*) FROM (SELECT min(t_s) AS a, max(t_s) AS z FROM track_points \
                     GROUP BY object_id) WHERE a < ?1 AND z >= ?1",
                    [1_238_500_800.0 + b - 0.01],
                    |r| r.get::<_, i64>(0),
                )
                .unwrap()
        })
        .sum();
    assert!(spanning > 0, "people walk through the boundaries");
    for store in [&split, &whole] {
        ok(&crosswatch(store, &["derive"]));
    }
    let users = |s: &Path| one(s, "SELECT sum(users) FROM counts");
    let observations = |s: &Path| one(s, "SELECT sum(observations) FROM counts");
    let (split_users, whole_users) = (users(&split), users(&whole));
    assert!(whole_users > 10.0, "{whole_users}");
    assert!(
        (split_users - whole_users).abs() <= spanning as f64,
        "users: clips {split_users}, whole {whole_users}, {spanning} present at a boundary"
    );
    let (split_obs, whole_obs) = (observations(&split), observations(&whole));
    // A new track is confirmed within a few detection frames (k = 4): 5 of them.
    let per_boundary_user = 5.0 * 4.0;
    assert!(
        (split_obs - whole_obs).abs() <= spanning as f64 * per_boundary_user,
        "observations: clips {split_obs}, whole {whole_obs}, {spanning} present at a boundary"
    );
}

#[test]
fn gaps_overlaps_and_bad_time_sources_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    // Three short clips: 21 frames = 3 s at the camera's 7 fps.
    let vtest = shared_data("video/vtest.avi");
    let mut clips = Vec::new();
    for i in 0..3 {
        let clip = dir.path().join(format!("c{i}.avi"));
        ffmpeg(&[
            "-ss",
            &format!("{}", i * 3),
            "-i",
            vtest.to_str().unwrap(),
            "-frames:v",
            "21",
            "-c:v",
            "mjpeg",
            clip.to_str().unwrap(),
        ]);
        clips.push(clip);
    }
    // c1 follows c0 after a 10 s gap; c2 starts 1.5 s before c1 ends.
    let csv = dir.path().join("times.csv");
    std::fs::write(
        &csv,
        "file,start\nc0.avi,2009-03-31T12:00:00Z\nc1.avi,1238500813\nc2.avi,1238500814.5\n",
    )
    .unwrap();
    let store = dir.path().join("store");
    let glob = dir.path().join("c*.avi");
    let camera = camera_file();
    let base = [
        "ingest",
        glob.to_str().unwrap(),
        "--camera",
        camera.to_str().unwrap(),
        "--motion-only",
    ];
    let with = |extra: &[&str]| {
        let mut args: Vec<&str> = base.to_vec();
        args.extend(extra);
        crosswatch(&store, &args)
    };
    let out = ok(&with(&["--times", csv.to_str().unwrap()]));
    assert!(out.contains("gap of 10.00 s between"), "{out}");
    assert!(out.contains("overlap of 1.50 s"), "{out}");
    assert!(
        out.contains("3 files, 63 frames, 1 gaps, 1 overlaps"),
        "{out}"
    );

    // Refused before anything is logged, naming the file or flag.
    let fresh = dir.path().join("fresh");
    let refuse = |args: &[&str], says: &str| {
        let mut all: Vec<&str> = base.to_vec();
        all.extend(args);
        let out = crosswatch(&fresh, &all);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(err.contains(says), "{args:?}: {err}");
    };
    refuse(&["--time-from-name", "%Y%m%d_%H%M%S"], "c0.avi");
    refuse(&["--time-from-name", "%H%M%S"], "--time-from-name");
    refuse(&["--time-from-metadata"], "creation_time");
    refuse(&[], "--time-from-name, --time-from-metadata or --times");
    std::fs::write(&csv, "file,start\nc0.avi,0\nc1.avi,1\n").unwrap();
    refuse(&["--times", csv.to_str().unwrap()], "c2.avi: not listed in");
    assert!(
        !fresh.join("log.sqlite").exists() || one(&fresh, "SELECT count(*) AS n FROM runs") == 0.0,
        "nothing logged"
    );
}
