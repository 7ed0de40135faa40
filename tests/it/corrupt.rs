//! Corrupt inputs through the binary: each case exits non-zero with a message that
//! names the file and the problem, and leaves the store as it was.

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::*;

fn ort_lib() -> String {
    std::env::var("CROSSWATCH_ORT_LIB").unwrap_or_else(|_| {
        panic!("CROSSWATCH_ORT_LIB is not set: run the tests through scripts/test.sh")
    })
}

fn example_camera() -> PathBuf {
    Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("examples/pets2009/view001.toml")
}

/// Asserts the run failed and its stderr names `file` and mentions `problem`
/// (case-insensitive); returns stderr.
#[track_caller]
fn fails_naming(out: &Output, file: &str, problem: &str) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "expected a failure naming {file}; stdout: {}\nstderr: {stderr}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        stderr.contains(file),
        "stderr does not name {file}: {stderr}"
    );
    assert!(
        stderr.to_lowercase().contains(&problem.to_lowercase()),
        "stderr does not say {problem:?}: {stderr}"
    );
    stderr
}

fn ingest(store: &Path, video: &Path, camera: &Path, model: &Path) -> Output {
    crosswatch(
        store,
        &[
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
            "--ort-lib",
            &ort_lib(),
            "--max-frames",
            "5",
            "--json",
        ],
    )
}

/// The number of runs in the store's log (0 when there is no log).
fn runs(store: &Path) -> i64 {
    let log = store.join("log.sqlite");
    if !log.exists() {
        return 0;
    }
    let conn = rusqlite::Connection::open(&log).unwrap();
    conn.query_row("SELECT count(*) FROM runs", [], |r| r.get(0))
        .unwrap()
}

#[test]
fn a_zero_length_video_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let video = dir.path().join("empty.avi");
    std::fs::write(&video, b"").unwrap();
    let model = shared_data("models/yolox_nano_416.onnx");
    let out = ingest(&store, &video, &example_camera(), &model);
    fails_naming(&out, "empty.avi", "file is empty");
    assert_eq!(runs(&store), 0, "nothing is logged for an unreadable video");
}

#[test]
fn a_csv_renamed_to_avi_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let video = dir.path().join("not_a_video.avi");
    std::fs::copy(shared_data("pets2009/s2l1_world_gt.csv"), &video).unwrap();
    let model = shared_data("models/yolox_nano_416.onnx");
    let out = ingest(&store, &video, &example_camera(), &model);
    fails_naming(&out, "not_a_video.avi", "cannot open it");
    assert_eq!(runs(&store), 0, "nothing is logged for an unreadable video");
}

#[test]
fn a_model_that_is_not_onnx_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let model = dir.path().join("model.onnx");
    std::fs::write(&model, "this is not an ONNX model\n").unwrap();
    let out = ingest(
        &store,
        &shared_data("video/vtest.avi"),
        &example_camera(),
        &model,
    );
    fails_naming(&out, "model.onnx", "not a loadable ONNX model");
    assert_eq!(runs(&store), 0, "nothing is logged without a model");
}

#[test]
fn a_malformed_camera_file_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let model = shared_data("models/yolox_nano_416.onnx");
    let video = shared_data("video/vtest.avi");
    let cases: [(&str, &str, &str); 3] = [
        (
            "syntax.toml",
            "id = \"c\"\nsite = \"s\"\nwidth_px = 768\nheight_px = = 576\n",
            "invalid camera file",
        ),
        (
            "no_calibration.toml",
            "id = \"c\"\nsite = \"s\"\nwidth_px = 768\nheight_px = 576\n",
            "exactly one calibration",
        ),
        (
            "zero_width.toml",
            "id = \"c\"\nsite = \"s\"\nwidth_px = 0\nheight_px = 576\nhomography = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
            "width_px",
        ),
    ];
    for (name, text, problem) in cases {
        let store = dir.path().join(format!("store-{name}"));
        let camera = dir.path().join(name);
        std::fs::write(&camera, text).unwrap();
        let out = ingest(&store, &video, &camera, &model);
        fails_naming(&out, name, problem);
        assert_eq!(runs(&store), 0, "{name}: nothing is logged");
    }
}

#[test]
fn a_tsai_file_with_a_missing_attribute_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let xml = std::fs::read_to_string(shared_data("pets2009/View_001.xml")).unwrap();
    let focal = xml
        .find(" focal=\"")
        .expect("View_001.xml has a focal length");
    let end = focal + 1 + xml[focal + 1..].find(' ').unwrap();
    let broken = format!("{}{}", &xml[..focal], &xml[end..]);
    assert!(!broken.contains("focal="));
    std::fs::write(dir.path().join("no_focal.xml"), broken).unwrap();
    let camera = dir.path().join("camera.toml");
    std::fs::write(
        &camera,
        "id = \"view001\"\nsite = \"pets2009-s2l1\"\nwidth_px = 768\nheight_px = 576\ntsai = \"no_focal.xml\"\n",
    )
    .unwrap();
    let out = ingest(
        &store,
        &shared_data("video/vtest.avi"),
        &camera,
        &shared_data("models/yolox_nano_416.onnx"),
    );
    fails_naming(&out, "no_focal.xml", "missing attribute Intrinsic@focal");
    assert_eq!(runs(&store), 0, "nothing is logged");
}

#[test]
fn malformed_mot_files_are_refused_with_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let gt = shared_data("pets2009/gt.txt");
    let cases = [
        (
            "text.txt",
            "1,1,10,10,5,5\n2,1,ten,10,5,5\n",
            "text.txt:2",
            "not a number",
        ),
        (
            "negative.txt",
            "1,1,10,10,-5,5\n",
            "negative.txt:1",
            "negative width",
        ),
        (
            "nan.txt",
            "\n\n1,1,10,NaN,5,5\n",
            "nan.txt:3",
            "not a finite number",
        ),
        (
            "frame.txt",
            "1.5,1,10,10,5,5\n",
            "frame.txt:1",
            "not an integer",
        ),
        (
            "binary.txt",
            "1,1,10,10,5,5\n\u{0}\u{1}\u{2}\n",
            "binary.txt:2",
            "expected at least 6",
        ),
    ];
    for (name, text, at, problem) in cases {
        let bad = dir.path().join(name);
        std::fs::write(&bad, text).unwrap();
        // As the prediction and as the ground truth.
        for (g, p) in [(&gt, &bad), (&bad, &gt)] {
            let out = crosswatch(
                dir.path(),
                &[
                    "eval",
                    "mot",
                    "--gt",
                    g.to_str().unwrap(),
                    "--pred",
                    p.to_str().unwrap(),
                ],
            );
            fails_naming(&out, at, problem);
        }
    }
    // Bytes that are not UTF-8.
    let bad = dir.path().join("latin1.txt");
    std::fs::write(&bad, b"1,1,10,10,5,5\n1,2,\xe9,10,5,5\n").unwrap();
    let out = crosswatch(
        dir.path(),
        &[
            "eval",
            "mot",
            "--gt",
            gt.to_str().unwrap(),
            "--pred",
            bad.to_str().unwrap(),
        ],
    );
    fails_naming(&out, "latin1.txt:2", "valid UTF-8");
}

/// A store with the PETS ground truth imported and sealed; returns the segment files.
fn imported_store(store: &Path) -> Vec<PathBuf> {
    import_pets(store, "2009-03-31T12:00:00Z");
    let pattern = format!("{}/**/*.parquet", store.display());
    let files: Vec<PathBuf> = glob::glob(&pattern).unwrap().map(Result::unwrap).collect();
    assert!(!files.is_empty(), "the import sealed segments");
    files
}

/// The segment's path relative to the store, as the manifest and messages name it.
fn relative(store: &Path, file: &Path) -> String {
    file.strip_prefix(store)
        .unwrap()
        .to_string_lossy()
        .into_owned()
}

#[test]
fn a_deleted_segment_is_named_by_check_query_and_derive() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let files = imported_store(&store);
    ok(&crosswatch(&store, &["check"]));
    let victim = &files[0];
    let name = relative(&store, victim);
    std::fs::remove_file(victim).unwrap();

    fails_naming(&crosswatch(&store, &["check"]), &name, "missing");
    fails_naming(
        &crosswatch(&store, &["query", "SELECT count(*) FROM positions"]),
        &name,
        "missing",
    );
    fails_naming(&crosswatch(&store, &["derive"]), &name, "missing");
}

#[test]
fn a_truncated_segment_is_named_by_check_query_and_derive() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let files = imported_store(&store);
    let victim = &files[0];
    let name = relative(&store, victim);
    let bytes = std::fs::read(victim).unwrap();
    std::fs::write(victim, &bytes[..bytes.len() / 2]).unwrap();

    fails_naming(&crosswatch(&store, &["check"]), &name, "truncated");
    fails_naming(
        &crosswatch(&store, &["query", "SELECT count(*) FROM positions"]),
        &name,
        "truncated",
    );
    fails_naming(&crosswatch(&store, &["derive"]), &name, "truncated");
    // Nothing was derived from the damaged store.
    std::fs::write(victim, &bytes).unwrap();
    ok(&crosswatch(&store, &["check"]));
    let out = ok(&crosswatch(&store, &["derive"]));
    assert!(out.contains("derived formula version 1"), "{out}");
}

#[test]
fn a_log_locked_by_another_writer_fails_cleanly_after_the_busy_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    // Create the store (and its schema) first.
    ok(&crosswatch(&store, &["init"]));
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    conn.execute_batch("BEGIN EXCLUSIVE").unwrap();

    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    let t0 = std::time::Instant::now();
    let out = crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            csv.to_str().unwrap(),
            "--site",
            "pets2009",
            "--start",
            "2009-03-31T12:00:00Z",
            "--lock-wait-s",
            "5",
        ],
    );
    let waited = t0.elapsed();
    fails_naming(&out, "log.sqlite", "kept the log's write lock");
    assert!(
        waited >= std::time::Duration::from_secs(4),
        "it waited for the busy timeout ({waited:?})"
    );
    conn.execute_batch("ROLLBACK").unwrap();
    drop(conn);

    // Nothing half-written: no run, no segment; the same import now succeeds.
    assert_eq!(runs(&store), 0);
    let pattern = format!("{}/**/*.parquet", store.display());
    assert_eq!(glob::glob(&pattern).unwrap().count(), 0, "no segment");
    ok(&crosswatch(&store, &["check"]));
    let out = ok(&crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            csv.to_str().unwrap(),
            "--site",
            "pets2009",
            "--start",
            "2009-03-31T12:00:00Z",
        ],
    ));
    assert!(out.contains("19 tracks"), "{out}");
}
