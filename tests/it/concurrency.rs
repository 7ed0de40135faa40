//! Readers while an ingest writes (SQLite WAL, Parquet segments sealed as it goes):
//! queries and exports in parallel processes always succeed, see row counts that never
//! decrease, and every file they list or write is a complete Parquet file; the final
//! store equals the one of the same steps run one after the other.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::ingest::{digest, summary};
use crate::*;

const FRAMES: &str = "150";

fn import_args(csv: &Path) -> Vec<String> {
    [
        "import",
        "trajectories",
        csv.to_str().unwrap(),
        "--site",
        "pets2009",
        "--start",
        "2009-03-31T12:00:00Z",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn ingest_args(seal_every_batches: &str) -> Vec<String> {
    let ort_lib = std::env::var("CROSSWATCH_ORT_LIB")
        .expect("CROSSWATCH_ORT_LIB is not set: run the tests through scripts/test.sh");
    [
        "ingest",
        shared_data("video/vtest.avi").to_str().unwrap(),
        "--camera",
        Path::new(
            &std::env::var_os("CARGO_MANIFEST_DIR")
                .expect("cargo and nextest set CARGO_MANIFEST_DIR"),
        )
        .join("examples/pets2009/view001.toml")
        .to_str()
        .unwrap(),
        "--model",
        shared_data("models/yolox_nano_416.onnx").to_str().unwrap(),
        "--ort-lib",
        &ort_lib,
        "--max-frames",
        FRAMES,
        "--batch-frames",
        "5",
        "--seal-every-batches",
        seal_every_batches,
        "--start",
        "2009-03-31T12:00:00Z",
        "--json",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

pub fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Runs the binary; a failure is retried only if it is SQLite's busy error (the log is
/// locked by a writer for longer than the busy timeout), which is counted.
fn crosswatch_retrying(store: &Path, args: &[&str], busy: &mut u32) -> String {
    for _ in 0..20 {
        let out = crosswatch(store, args);
        if out.status.success() {
            return String::from_utf8_lossy(&out.stdout).into_owned();
        }
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("database is locked") || err.contains("database is busy"),
            "crosswatch {args:?} failed while an ingest was writing:\n{err}"
        );
        *busy += 1;
    }
    panic!("crosswatch {args:?}: still busy after 20 attempts");
}

/// Every row of a Parquet file, read through DataFusion (all pages decoded).
fn parquet_rows(path: &Path) -> u64 {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let schema = crosswatch_query::session::parquet_schema(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let ctx = crosswatch_query::session::new_context();
        let files = [path.to_string_lossy().into_owned()];
        crosswatch_query::session::register_files(&ctx, "t", &files, schema)
            .await
            .unwrap();
        let batches = crosswatch_query::run_sql(&ctx, "SELECT * FROM t")
            .await
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        batches.iter().map(|b| b.num_rows() as u64).sum()
    })
}

/// The segments the manifest lists, (path, rows), read from the log without a store.
fn listed_segments(store: &Path) -> Vec<(PathBuf, u64)> {
    let Ok(conn) = rusqlite::Connection::open_with_flags(
        store.join("log.sqlite"),
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
    ) else {
        return Vec::new();
    };
    let Ok(mut stmt) = conn.prepare("SELECT path, rows FROM segments ORDER BY segment_id") else {
        return Vec::new();
    };
    stmt.query_map([], |r| {
        Ok((
            store.join("segments").join(r.get::<_, String>(0)?),
            r.get::<_, i64>(1)? as u64,
        ))
    })
    .map(|rows| rows.filter_map(|r| r.ok()).collect())
    .unwrap_or_default()
}

/// What the final stores are compared on.
const FINAL_QUERIES: [&str; 5] = [
    "SELECT object_id, class, t_s, x_m, y_m, source FROM positions ORDER BY source, object_id, t_s",
    "SELECT object_id, t_s, round(speed_mps, 9) AS v FROM speeds ORDER BY object_id, t_s",
    "SELECT site, class, interval_start_s, users, observations FROM counts ORDER BY site, class, interval_start_s",
    "SELECT object_a, object_b, t_s, round(distance_m, 9) AS d FROM interactions ORDER BY object_a, object_b, t_s",
    "SELECT object_id, t_s, level FROM risk ORDER BY object_id, t_s",
];

#[test]
fn queries_and_exports_run_while_an_ingest_writes_and_seals() {
    let dir = tempfile::tempdir().unwrap();
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    let import = import_args(&csv);

    // The same steps one after the other.
    let sequential = dir.path().join("sequential");
    ok(&crosswatch(&sequential, &strs(&import)));
    ok(&crosswatch(&sequential, &["derive"]));
    let expected = summary(&crosswatch(&sequential, &strs(&ingest_args("0"))));
    ok(&crosswatch(&sequential, &["derive"]));

    // An ingest that seals every 2 batches (10 frames), with readers in parallel.
    let store = dir.path().join("concurrent");
    ok(&crosswatch(&store, &strs(&import)));
    ok(&crosswatch(&store, &["derive"]));
    let imported_rows = query_json(&store, "SELECT count(*) AS n FROM positions")[0]["n"]
        .as_u64()
        .unwrap();
    let mut writer = Command::new(env!("CARGO_BIN_EXE_crosswatch"))
        .arg("--store")
        .arg(&store)
        .args(ingest_args("2"))
        .env_remove("CROSSWATCH_STORE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let done = AtomicBool::new(false);
    let started = Instant::now();
    let (queries, exports, segment_reads) = std::thread::scope(|scope| {
        let (store, done) = (&store, &done);
        let queries = scope.spawn(move || {
            let (mut seen, mut busy, mut last) = (Vec::new(), 0, (0u64, 0u64));
            while !done.load(Ordering::SeqCst) {
                let out = crosswatch_retrying(
                    store,
                    &[
                        "query",
                        "--format",
                        "json",
                        "SELECT (SELECT count(*) FROM world_points) AS w, (SELECT count(*) FROM positions) AS p",
                    ],
                    &mut busy,
                );
                let row: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
                let now = (row["w"].as_u64().unwrap(), row["p"].as_u64().unwrap());
                assert!(
                    now.0 >= last.0 && now.1 >= last.1,
                    "row counts went back from {last:?} to {now:?}"
                );
                assert!(now.1 >= imported_rows, "{now:?}");
                last = now;
                seen.push(now);
            }
            (seen, busy)
        });
        let exports = scope.spawn(move || {
            let (mut rounds, mut busy, mut last_positions) = (0u32, 0, 0u64);
            let out_dir = store.with_file_name("export");
            while !done.load(Ordering::SeqCst) {
                let listing = crosswatch_retrying(
                    store,
                    &["export", "parquet", "--out", out_dir.to_str().unwrap()],
                    &mut busy,
                );
                // "PATH  N rows  B bytes" per file: each reads back whole, with N rows.
                for line in listing.lines() {
                    let parts: Vec<&str> = line.split("  ").collect();
                    assert_eq!(parts.len(), 3, "{line}");
                    let rows: u64 = parts[1].trim_end_matches(" rows").parse().unwrap();
                    let path = Path::new(parts[0]);
                    assert_eq!(parquet_rows(path), rows, "{}", path.display());
                    if path.ends_with("positions.parquet") {
                        assert!(rows >= last_positions, "exported positions went back");
                        last_positions = rows;
                    }
                }
                rounds += 1;
            }
            (rounds, busy)
        });
        let segments = scope.spawn(move || {
            let mut reads = 0u32;
            while !done.load(Ordering::SeqCst) {
                for (path, rows) in listed_segments(store) {
                    assert_eq!(parquet_rows(&path), rows, "{}", path.display());
                    reads += 1;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            reads
        });
        let status = writer.wait().unwrap();
        done.store(true, Ordering::SeqCst);
        assert!(status.success(), "the ingest failed");
        (
            queries.join().unwrap(),
            exports.join().unwrap(),
            segments.join().unwrap(),
        )
    });
    let ingest_s = started.elapsed().as_secs_f64();
    let mut stdout = String::new();
    std::io::Read::read_to_string(writer.stdout.as_mut().unwrap(), &mut stdout).unwrap();
    let concurrent: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let distinct: std::collections::BTreeSet<u64> = queries.0.iter().map(|q| q.0).collect();
    eprintln!(
        "ingest {ingest_s:.1} s: {} queries ({} busy retries), world point counts seen {distinct:?}; \
         {} exports ({} busy retries); {segment_reads} segment reads",
        queries.0.len(),
        queries.1,
        exports.0,
        exports.1
    );
    assert!(
        queries.0.len() >= 3 && exports.0 >= 2,
        "too few reads while the ingest ran"
    );
    assert!(
        distinct.len() >= 2,
        "the queries never saw the ingest's segments grow: {distinct:?}"
    );

    // The same final state as the sequential run.
    assert_eq!(digest(&concurrent), digest(&expected));
    ok(&crosswatch(&store, &["derive"]));
    let check = ok(&crosswatch(&store, &["check"]));
    assert!(check.contains("consistent"), "{check}");
    crate::ingest::assert_only_listed_segments(&store);
    for sql in FINAL_QUERIES {
        let (got, want) = (query_json(&store, sql), query_json(&sequential, sql));
        assert!(!want.is_empty(), "{sql}: empty");
        assert_eq!(got.len(), want.len(), "{sql}");
        assert!(
            got == want,
            "{sql}: the concurrent store differs:\n{got:?}\nvs\n{want:?}"
        );
    }
}

/// `n` derives of `store` started together; each must succeed.
fn derives_at_once(store: &Path, n: usize) {
    let children: Vec<_> = (0..n)
        .map(|_| {
            Command::new(env!("CARGO_BIN_EXE_crosswatch"))
                .arg("--store")
                .arg(store)
                .arg("derive")
                .env_remove("CROSSWATCH_DATASET_URL")
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("crosswatch starts")
        })
        .collect();
    for child in children {
        ok(&child.wait_with_output().unwrap());
    }
}

#[test]
fn derives_at_once_all_succeed_and_list_each_view_once() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    ok(&crosswatch(&store, &strs(&import_args(&csv))));
    ok(&crosswatch(&store, &["init"]));
    // Four derives of the same formula set and input, started together: each either
    // derives or finds the views listed; none fails with a raw SQLite error.
    derives_at_once(&store, 4);
    // One day: its partition lists each formula view once, and the day index.
    let partitions = crosswatch_store::derived_partitions(&store).unwrap();
    let views: Vec<Vec<&str>> = partitions
        .iter()
        .map(|p| p.files.iter().map(|f| f.view.as_str()).collect())
        .collect();
    assert_eq!(
        views,
        [
            vec![
                "speeds",
                "interactions",
                "pet",
                "risk",
                "risk_levels",
                "encounters",
                "occupancy_grid",
                "counts"
            ],
            vec!["track_days"]
        ],
        "each view listed once"
    );
    ok(&crosswatch(&store, &["check"]));
    let out = ok(&crosswatch(
        &store,
        &[
            "query",
            "--format",
            "csv",
            "SELECT count(*) AS n FROM speeds",
        ],
    ));
    assert!(out.contains("4650"), "{out}");
}

/// Three derives at once after a calibration change: each re-projects or finds the
/// re-projection done (the check for existing points runs under the write lock), so the
/// new calibration's world points are added once, not once per derive.
#[test]
fn derives_at_once_after_a_calibration_change_re_project_once() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let first = crate::crash::write_camera(dir.path(), "h1.toml", 0.0);
    let corrected = crate::crash::write_camera(dir.path(), "h2.toml", 2.0);
    ok(&crosswatch(
        &store,
        &strs(&crate::crash::ingest_args(&first, 20, 10)),
    ));
    ok(&crosswatch(
        &store,
        &["calibrate", "add", "--camera", corrected.to_str().unwrap()],
    ));
    derives_at_once(&store, 3);
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    let per_calibration: Vec<(i64, i64)> = conn
        .prepare(
            "SELECT calibration_id, count(*) FROM world_points GROUP BY calibration_id ORDER BY 1",
        )
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(per_calibration.len(), 2, "{per_calibration:?}");
    assert!(per_calibration[0].1 > 0, "{per_calibration:?}");
    assert_eq!(
        per_calibration[0].1, per_calibration[1].1,
        "the new calibration's points are added once: {per_calibration:?}"
    );
    ok(&crosswatch(&store, &["check"]));
}

/// Several processes opening one store that does not exist yet all succeed: the switch to
/// WAL is retried while another process holds the new file, and the migrations re-read the
/// schema version under the write lock. The race is short: many rounds, every eighth and
/// the last also imported into and checked.
#[test]
fn processes_creating_one_new_store_at_once_all_succeed() {
    const ROUNDS: usize = 25;
    for round in 0..ROUNDS {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join(format!("new-{round}"));
        let children: Vec<_> = (0..6)
            .map(|_| {
                std::process::Command::new(env!("CARGO_BIN_EXE_crosswatch"))
                    .arg("--store")
                    .arg(&store)
                    .arg("init")
                    .env_remove("CROSSWATCH_STORE")
                    .stdout(std::process::Stdio::piped())
                    .stderr(std::process::Stdio::piped())
                    .spawn()
                    .unwrap()
            })
            .collect();
        for child in children {
            let out = child.wait_with_output().unwrap();
            ok(&out);
        }
        let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
        let version: u32 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(version, crosswatch_store::latest_version());
        let ids: i64 = conn
            .query_row("SELECT count(*) FROM store_identity", [], |r| r.get(0))
            .unwrap();
        assert_eq!(ids, 1, "one store identity");
        drop(conn);
        if round % 8 == 0 || round + 1 == ROUNDS {
            import_pets(&store, "2009-03-31T12:00:00Z");
            ok(&crosswatch(&store, &["check"]));
        }
    }
}

/// Jobs sealing at the same time into one shared dataset, each from a scratch log of
/// its own: two of them import the same input (the same run), a third another. A
/// reader of the dataset counts every run once; every job's `check` passes.
#[test]
fn jobs_sealing_the_same_and_different_runs_into_one_dataset_count_each_run_once() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("dataset");
    let url = format!("file://{}", dataset.display());
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    let starts = [
        "2009-03-31T12:00:00Z",
        "2009-03-31T12:00:00Z",
        "2009-04-01T12:00:00Z",
    ];
    let children: Vec<_> = starts
        .iter()
        .enumerate()
        .map(|(i, start)| {
            std::process::Command::new(env!("CARGO_BIN_EXE_crosswatch"))
                .arg("--store")
                .arg(dir.path().join(format!("scratch-{i}")))
                .args(["--dataset-url", &url])
                .args(["import", "trajectories", csv.to_str().unwrap()])
                .args(["--site", "pets2009", "--start", start])
                .env_remove("CROSSWATCH_STORE")
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for child in children {
        ok(&child.wait_with_output().unwrap());
    }
    let rows_per_run = std::fs::read_to_string(&csv).unwrap().lines().count() as i64 - 1;
    for i in 0..3 {
        let scratch = dir.path().join(format!("scratch-{i}"));
        let check = ok(&crosswatch(&scratch, &["--dataset-url", &url, "check"]));
        assert!(check.contains("is consistent"), "{check}");
    }
    // A reader with a log of its own that wrote nothing.
    let reader = dir.path().join("reader");
    let out = ok(&crosswatch(
        &reader,
        &[
            "--dataset-url",
            &url,
            "query",
            "--format",
            "json",
            "SELECT run_key, count(*) AS n FROM trajectory_points GROUP BY run_key ORDER BY run_key",
        ],
    ));
    let counts: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(counts.len(), 2, "two runs: {counts:?}");
    for c in &counts {
        assert_eq!(c["n"].as_i64().unwrap(), rows_per_run, "{counts:?}");
    }
}
