//! Store tests: migrations, append-only enforcement, idempotent and atomic appends,
//! sealing into Parquet segments and recovery from a crashed seal.

use std::path::Path;

use crosswatch_schema::{GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind};
use crosswatch_store::{AppendOutcome, MIGRATIONS, Store, latest_version};

mod dataset;
mod sim;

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
    let dir = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../migrations");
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
            "table=trajectory_points/site=a/date={}/camera=_none/part-",
            s.date
        )));
        let file = dir.path().join("segments").join(&s.path);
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
    let key = &store.runs().unwrap()[0].run_key[..16];
    let me = store.store_id().to_owned();
    let orphan = dir.path().join(format!(
        "segments/table=trajectory_points/site=a/date=1970-01-01/camera=_none/part-{key}-w{me}-000000000001-000000000002.parquet"
    ));
    std::fs::create_dir_all(orphan.parent().unwrap()).unwrap();
    std::fs::write(&orphan, b"partial").unwrap();
    // Another writer's file in the same partition, of the same run (a job sealing the
    // same input from a scratch log of its own), not (yet) in a manifest: kept.
    let other = orphan.with_file_name(format!(
        "part-{key}-wffffffffffffffff-000000000001-000000000002.parquet"
    ));
    std::fs::write(&other, b"in flight").unwrap();
    let tmp = orphan.with_file_name(format!(".part-{key}-w{me}-x.parquet.123.tmp"));
    std::fs::write(&tmp, b"partial").unwrap();
    let sealed = store.seal().unwrap();
    assert_eq!(sealed.len(), 1);
    assert!(
        !orphan.exists() && !tmp.exists(),
        "unlisted files are removed"
    );
    assert!(other.exists(), "another writer's file is never touched");
    let on_disk: Vec<_> = std::fs::read_dir(orphan.parent().unwrap())
        .unwrap()
        .collect();
    assert_eq!(
        on_disk.len(),
        2,
        "the listed segment and the other writer's file remain"
    );
}

mod video_runs {
    use crosswatch_schema::{
        DetectionEvent, DetectionStage, FrameEvent, NewRun, PixelBox, PointSource, RoadUserClass,
        RunKind, TrackPointEvent, VideoBatch, WorldPointEvent,
    };
    use crosswatch_store::{RunOutcome, RunState, Store};

    fn video_run() -> NewRun {
        NewRun {
            kind: RunKind::IngestVideo,
            site: "s".into(),
            camera: Some("cam1".into()),
            source_path: "v.avi".into(),
            content_sha256: "abc".into(),
            params_json: "{\"detect_every\":4}".into(),
            software_version: "test".into(),
        }
    }

    fn batch(frames: std::ops::Range<u64>) -> VideoBatch {
        let bbox = PixelBox {
            left_px: 10.0,
            top_px: 20.0,
            width_px: 5.0,
            height_px: 15.0,
        };
        let mut b = VideoBatch::default();
        for f in frames {
            b.frames.push(FrameEvent {
                frame_index: f,
                t_s: f as f64 / 7.0,
            });
            for stage in [DetectionStage::Raw, DetectionStage::Refined] {
                b.detections.push(DetectionEvent {
                    frame_index: f,
                    stage,
                    class: RoadUserClass::Pedestrian,
                    score: 0.9,
                    bbox,
                });
            }
            b.track_points.push(TrackPointEvent {
                track_id: "1".into(),
                class: RoadUserClass::Pedestrian,
                frame_index: f,
                t_s: f as f64 / 7.0,
                bbox,
                foot_u_px: 12.5,
                foot_v_px: 35.0,
                source: if f % 4 == 0 {
                    PointSource::Cnn
                } else {
                    PointSource::Klt
                },
            });
            b.world_points.push(WorldPointEvent {
                track_id: "1".into(),
                t_s: f as f64 / 7.0,
                x_m: f as f64,
                y_m: 0.0,
                sigma: 0.0,
                cameras: "cam1".into(),
                calibration_id: None,
            });
        }
        b
    }

    /// An incomplete run is resumed only by the build that began it; a complete
    /// one is found complete by any build (nothing is added).
    #[test]
    fn a_resume_under_another_build_is_refused_and_logs_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = Store::open(dir.path()).unwrap();
        let began = r#"{"crosswatch":"crosswatch 0.1.0","opencv":"4.6.0"}"#;
        let RunState::New { run_id } = store.begin_run(&video_run(), began).unwrap() else {
            panic!()
        };
        store.append_video_batch(run_id, &batch(0..10)).unwrap();
        let upgraded = r#"{"crosswatch":"crosswatch 0.2.0","opencv":"4.6.0"}"#;
        let err = store
            .begin_run(&video_run(), upgraded)
            .unwrap_err()
            .to_string();
        for needle in ["0.1.0", "0.2.0", "mix two pipelines", "--store"] {
            assert!(err.contains(needle), "{needle}: {err}");
        }
        assert_eq!(store.count_rows("frames").unwrap(), 10, "nothing logged");
        assert!(matches!(
            store.begin_run(&video_run(), began).unwrap(),
            RunState::Incomplete { .. }
        ));
        store.append_video_batch(run_id, &batch(10..20)).unwrap();
        store
            .finish_run(run_id, RunOutcome::Completed, "20 frames")
            .unwrap();
        assert_eq!(
            store.begin_run(&video_run(), upgraded).unwrap(),
            RunState::Completed { run_id }
        );
    }

    #[test]
    fn batches_are_checkpoints_and_a_resume_cannot_duplicate() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = Store::open(dir.path()).unwrap();
        let RunState::New { run_id } = store.begin_run(&video_run(), "test-build").unwrap() else {
            panic!()
        };
        let counts = store.append_video_batch(run_id, &batch(0..10)).unwrap();
        assert_eq!(
            (
                counts.frames,
                counts.detections,
                counts.track_points,
                counts.world_points
            ),
            (10, 20, 10, 10)
        );
        store.append_video_batch(run_id, &batch(10..20)).unwrap();
        // Killed here: the same input again is an incomplete run to resume after frame 19.
        assert_eq!(
            store.begin_run(&video_run(), "test-build").unwrap(),
            RunState::Incomplete {
                run_id,
                last_frame_index: Some(19),
                batches: 2
            }
        );
        let err = store
            .append_video_batch(run_id, &batch(15..25))
            .unwrap_err()
            .to_string();
        assert!(err.contains("already committed"), "{err}");
        store.append_video_batch(run_id, &batch(20..25)).unwrap();
        store
            .finish_run(run_id, RunOutcome::Completed, "25 frames")
            .unwrap();
        assert_eq!(
            store.begin_run(&video_run(), "test-build").unwrap(),
            RunState::Completed { run_id }
        );
        assert_eq!(store.count_rows("frames").unwrap(), 25);
        assert_eq!(store.count_rows("track_points").unwrap(), 25);
        assert_eq!(
            store.count_rows("objects").unwrap(),
            1,
            "one object per track across batches"
        );
        assert_eq!(store.count_rows("run_checkpoints").unwrap(), 3);
        let sealed = store.seal().unwrap();
        assert_eq!(
            sealed
                .iter()
                .filter(|s| s.table_name == "world_points")
                .map(|s| s.rows)
                .sum::<u64>(),
            25
        );
    }

    #[test]
    fn a_world_point_needs_its_track() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = Store::open(dir.path()).unwrap();
        let RunState::New { run_id } = store.begin_run(&video_run(), "test-build").unwrap() else {
            panic!()
        };
        let mut b = batch(0..3);
        b.world_points[1].track_id = "ghost".into();
        assert!(store.append_video_batch(run_id, &b).is_err());
        assert_eq!(
            store.count_rows("frames").unwrap(),
            0,
            "a failed batch commits nothing"
        );
        assert_eq!(store.count_rows("run_checkpoints").unwrap(), 0);
    }
}

#[test]
fn a_version_1_store_is_migrated_with_its_data() {
    let dir = tempfile::tempdir().unwrap();
    let conn = rusqlite::Connection::open(dir.path().join("log.sqlite")).unwrap();
    conn.execute_batch(MIGRATIONS[0].2).unwrap();
    conn.pragma_update(None, "user_version", 1).unwrap();
    conn.execute(
        "INSERT INTO runs (run_key, kind, site, source_path, content_sha256, params_json, software_version, created_at) \
         VALUES ('k', 'ingest_video', 's', 'v.avi', 'h', '{}', 'old', 'then')",
        [],
    )
    .unwrap();
    conn.execute(
        "INSERT INTO detections (run_id, frame_index, class, score, left_px, top_px, width_px, height_px) \
         VALUES (1, 0, 'pedestrian', 0.5, 0, 0, 1, 1)",
        [],
    )
    .unwrap();
    drop(conn);
    let store = Store::open(dir.path()).unwrap();
    assert_eq!(store.schema_version().unwrap(), latest_version());
    assert_eq!(store.runs().unwrap().len(), 1);
    let stage: String = rusqlite::Connection::open(store.log_path())
        .unwrap()
        .query_row("SELECT stage FROM detections", [], |r| r.get(0))
        .unwrap();
    assert_eq!(stage, "raw", "old detections are raw");
}

#[test]
fn check_finds_missing_truncated_and_altered_segments() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    store
        .append_trajectory_import(&run("a", "h1"), &[track("1", 0.0, 3)])
        .unwrap();
    store
        .append_trajectory_import(&run("b", "h2"), &[track("1", 0.0, 3)])
        .unwrap();
    store
        .append_trajectory_import(&run("c", "h3"), &[track("1", 0.0, 3)])
        .unwrap();
    let sealed = store.seal().unwrap();
    assert_eq!(sealed.len(), 3);
    let clean = store.check().unwrap();
    assert_eq!((clean.segments, clean.problems.len()), (3, 0));

    std::fs::remove_file(dir.path().join("segments").join(&sealed[0].path)).unwrap();
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(dir.path().join("segments").join(&sealed[1].path))
        .unwrap();
    f.set_len(sealed[1].bytes / 2).unwrap();
    let mut bytes = std::fs::read(dir.path().join("segments").join(&sealed[2].path)).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(dir.path().join("segments").join(&sealed[2].path), bytes).unwrap();

    let report = store.check().unwrap();
    let what: Vec<(&str, &str)> = report
        .problems
        .iter()
        .map(|p| (p.path.as_str(), p.what.as_str()))
        .collect();
    assert_eq!(what.len(), 3, "{what:?}");
    assert!(what[0].0 == sealed[0].path && what[0].1.contains("missing"));
    assert!(what[1].0 == sealed[1].path && what[1].1.contains("truncated"));
    assert!(what[2].0 == sealed[2].path && what[2].1.contains("sha256"));
}

#[test]
fn calibrations_are_versions_never_overwrites() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    let (v1, new1) = store.append_calibration("s", "cam1", "{\"h\":1}").unwrap();
    let (same, new_same) = store.append_calibration("s", "cam1", "{\"h\":1}").unwrap();
    let (v2, new2) = store.append_calibration("s", "cam1", "{\"h\":2}").unwrap();
    let (other, _) = store.append_calibration("s", "cam2", "{\"h\":2}").unwrap();
    assert!(new1 && !new_same && new2);
    assert_eq!(
        (v1.version, same.calibration_id, v2.version, other.version),
        (1, v1.calibration_id, 2, 1)
    );
    let all = store.calibrations("s", "cam1").unwrap();
    assert_eq!(
        all.iter()
            .map(|c| c.model_json.as_str())
            .collect::<Vec<_>>(),
        ["{\"h\":1}", "{\"h\":2}"]
    );
}

#[test]
fn a_derivation_listed_twice_is_kept_once_and_a_different_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    let (version, _) = store
        .append_formula_set(&crosswatch_schema::FormulaParams::default())
        .unwrap();
    let record = |sha256: &str| crosswatch_store::DerivationRecord {
        formula_version: version,
        view_name: "speeds".into(),
        input_watermark: 3,
        path: "derived/speeds/formula_version=1/part-000000000003.parquet".into(),
        rows: 10,
        bytes: 100,
        sha256: sha256.into(),
        input_rows: 10,
    };
    assert_eq!(store.append_derivations(&[record("aa")]).unwrap(), 1);
    // A concurrent derive of the same input that finished second: same file, same
    // content. Before, it failed with a raw `UNIQUE constraint failed: derivations…`.
    assert_eq!(store.append_derivations(&[record("aa")]).unwrap(), 0);
    assert_eq!(store.derivations().unwrap().len(), 1);
    let e = store.append_derivations(&[record("bb")]).unwrap_err();
    assert!(e.to_string().contains("not deterministic"), "{e}");
    assert_eq!(store.derivations().unwrap().len(), 1);
}

#[test]
fn a_camera_that_cannot_name_a_partition_is_refused_by_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    let e = store
        .append_calibration("pets2009", "north 1", "{}")
        .unwrap_err();
    assert!(e.to_string().contains("\"north 1\""), "{e}");
    let mut video = run("pets2009", "a video");
    video.kind = RunKind::IngestVideo;
    video.camera = Some("_none".into());
    let e = store.begin_run(&video, "test-build").unwrap_err();
    assert!(e.to_string().contains("\"_none\""), "{e}");
    assert_eq!(store.count_rows("runs").unwrap(), 0);
    assert_eq!(store.count_rows("calibrations").unwrap(), 0);
}
