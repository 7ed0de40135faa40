//! Store tests: migrations, append-only enforcement, idempotent and atomic appends,
//! sealing into Parquet segments and recovery from a crashed seal.

use std::path::Path;

use crosswatch_schema::{GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind};
use crosswatch_store::{AppendOutcome, MIGRATIONS, Store, latest_version};

fn run(site: &str, content: &str) -> NewRun {
    NewRun {
        kind: RunKind::ImportTrajectories,
        site: site.into(),
        camera: None,
        source_path: "mem.csv".into(),
        content_sha256: content.into(),
        params_json: "{}".into(),
        software_version: "test".into(),
    }
}

fn track(id: &str, t0_s: f64, n: usize) -> ImportedTrack {
    ImportedTrack {
        source_track_id: id.into(),
        class: RoadUserClass::Pedestrian,
        points: (0..n)
            .map(|i| GroundSample {
                t_s: t0_s + i as f64 * 0.1,
                x_m: i as f64,
                y_m: 1.0,
            })
            .collect(),
    }
}

#[test]
fn migrations_folder_matches_the_embedded_list() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../migrations");
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".sql"))
        .collect();
    files.sort();
    let embedded: Vec<&str> = MIGRATIONS.iter().map(|m| m.1).collect();
    assert_eq!(
        files, embedded,
        "every file in migrations/ is embedded, in order"
    );
    for (i, (version, name, sql)) in MIGRATIONS.iter().enumerate() {
        assert_eq!(*version as usize, i + 1, "versions are 1, 2, 3, …");
        assert!(
            name.starts_with(&format!("{version:04}_")),
            "{name} is numbered {version}"
        );
        let on_disk = std::fs::read_to_string(dir.join(name)).unwrap();
        assert_eq!(&on_disk, sql);
        assert!(
            !sql.to_uppercase().contains("PRAGMA"),
            "{name}: PRAGMAs belong to the connection"
        );
    }
}

#[test]
fn open_applies_migrations_once_and_refuses_newer_stores() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    assert_eq!(store.schema_version().unwrap(), latest_version());
    drop(store);
    let store = Store::open(dir.path()).unwrap();
    assert_eq!(store.schema_version().unwrap(), latest_version());
    let journal: String = rusqlite::Connection::open(store.log_path())
        .unwrap()
        .query_row("PRAGMA journal_mode", [], |r| r.get(0))
        .unwrap();
    assert_eq!(journal, "wal");
    drop(store);

    let conn = rusqlite::Connection::open(dir.path().join("log.sqlite")).unwrap();
    conn.pragma_update(None, "user_version", latest_version() + 1)
        .unwrap();
    drop(conn);
    let err = Store::open(dir.path())
        .err()
        .expect("a newer store is refused")
        .to_string();
    assert!(err.contains("log.sqlite") && err.contains("newer"), "{err}");
}

#[test]
fn facts_reject_update_and_delete() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    store
        .append_trajectory_import(&run("s", "h1"), &[track("1", 0.0, 3)])
        .unwrap();
    store.seal().unwrap();
    let conn = rusqlite::Connection::open(store.log_path()).unwrap();
    for sql in [
        "UPDATE trajectory_points SET x_m = 0",
        "DELETE FROM trajectory_points",
        "UPDATE runs SET site = 'x'",
        "DELETE FROM runs",
        "DELETE FROM objects",
        "UPDATE segments SET rows = 0",
        "DELETE FROM segments",
    ] {
        let err = conn.execute(sql, []).expect_err(sql).to_string();
        assert!(err.contains("append-only"), "{sql}: {err}");
    }
    assert_eq!(store.count_rows("trajectory_points").unwrap(), 3);
}

#[test]
fn same_input_twice_adds_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    let first = store
        .append_trajectory_import(&run("s", "h1"), &[track("1", 0.0, 5)])
        .unwrap();
    let AppendOutcome::Added {
        run_id,
        objects: 1,
        points: 5,
    } = first
    else {
        panic!("{first:?}")
    };
    let again = store
        .append_trajectory_import(&run("s", "h1"), &[track("1", 0.0, 5)])
        .unwrap();
    assert_eq!(again, AppendOutcome::AlreadyPresent { run_id });
    assert_eq!(store.count_rows("trajectory_points").unwrap(), 5);
    // Other parameters (here: another site) are another run.
    let other = store
        .append_trajectory_import(&run("t", "h1"), &[track("1", 0.0, 5)])
        .unwrap();
    assert!(matches!(other, AppendOutcome::Added { .. }));
    assert_eq!(store.count_rows("runs").unwrap(), 2);
}

#[test]
fn a_failed_append_commits_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    let bad = track("1", 0.0, 3);
    let mut dup = vec![bad.clone(), bad]; // the same track id twice violates UNIQUE
    dup[1].points.truncate(1);
    assert!(
        store
            .append_trajectory_import(&run("s", "h1"), &dup)
            .is_err()
    );
    for table in ["runs", "objects", "trajectory_points"] {
        assert_eq!(store.count_rows(table).unwrap(), 0, "{table}");
    }
    assert!(
        store
            .append_trajectory_import(&run("bad site/", "h2"), &[track("1", 0.0, 1)])
            .is_err()
    );
}

#[test]
fn seal_partitions_by_site_and_date_and_is_incremental() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    // Two days at one site.
    store
        .append_trajectory_import(
            &run("a", "h1"),
            &[track("1", 86_399.95, 3), track("2", 10.0, 2)],
        )
        .unwrap();
    let sealed = store.seal().unwrap();
    let mut parts: Vec<(String, String, u64)> = sealed
        .iter()
        .map(|s| (s.site.clone(), s.date.clone(), s.rows))
        .collect();
    parts.sort();
    assert_eq!(
        parts,
        vec![
            ("a".into(), "1970-01-01".into(), 3), // 86399.95 and 10.0, 10.1
            ("a".into(), "1970-01-02".into(), 2), // 86400.05, 86400.15
        ]
    );
    for s in &sealed {
        assert!(s.path.starts_with(&format!(
            "segments/trajectory_points/site=a/date={}/",
            s.date
        )));
        let file = dir.path().join(&s.path);
        let (bytes, sha) = crosswatch_store::parquet_file::hash_file(&file).unwrap();
        assert_eq!((bytes, sha), (s.bytes, s.sha256.clone()));
        let reader =
            parquet::file::reader::SerializedFileReader::new(std::fs::File::open(&file).unwrap())
                .unwrap();
        use parquet::file::reader::FileReader;
        let meta = reader.metadata();
        assert_eq!(meta.file_metadata().num_rows() as u64, s.rows);
        assert_eq!(
            meta.row_group(0).column(0).compression(),
            parquet::basic::Compression::ZSTD(Default::default())
        );
    }
    assert!(store.seal().unwrap().is_empty(), "nothing new to seal");
    store
        .append_trajectory_import(&run("b", "h2"), &[track("9", 100.0, 4)])
        .unwrap();
    let next = store.seal().unwrap();
    assert_eq!(next.len(), 1);
    assert_eq!((next[0].site.as_str(), next[0].rows), ("b", 4));
    assert_eq!(store.segments("trajectory_points").unwrap().len(), 3);
}

#[test]
fn a_seal_that_crashed_before_its_commit_is_redone_without_duplicates() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    store
        .append_trajectory_import(&run("a", "h1"), &[track("1", 0.0, 3)])
        .unwrap();
    // A file the manifest does not list: what a seal leaves when killed after its
    // rename and before its commit, covering rows that will be sealed again.
    let orphan = dir.path().join(
        "segments/trajectory_points/site=a/date=1970-01-01/part-000000000001-000000000002.parquet",
    );
    std::fs::create_dir_all(orphan.parent().unwrap()).unwrap();
    std::fs::write(&orphan, b"partial").unwrap();
    let tmp = orphan.with_file_name(".part-x.parquet.123.tmp");
    std::fs::write(&tmp, b"partial").unwrap();
    let sealed = store.seal().unwrap();
    assert_eq!(sealed.len(), 1);
    assert!(
        !orphan.exists() && !tmp.exists(),
        "unlisted files are removed"
    );
    let on_disk: Vec<_> = std::fs::read_dir(orphan.parent().unwrap())
        .unwrap()
        .collect();
    assert_eq!(on_disk.len(), 1, "exactly the listed segment remains");
}
