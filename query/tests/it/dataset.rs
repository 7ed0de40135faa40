//! DataFusion over a dataset behind the `object_store` API (as on S3): the session
//! reads the manifest-listed files through the registered store, gives the same views
//! as a local dataset, and prunes files by partition before opening any.

use std::sync::Arc;

use crosswatch_schema::{FormulaParams, NewRun, RoadUserClass, RunKind};
use crosswatch_store::{Dataset, Store};
use object_store::local::LocalFileSystem;

use super::{derive, f64s, line, query};

fn import(store: &mut Store, site: &str, t0: f64) {
    let tracks = [
        line(
            "1",
            RoadUserClass::Pedestrian,
            (0.0, 0.0),
            (1.2, 0.0),
            t0,
            t0 + 20.0,
            10.0,
        ),
        line(
            "2",
            RoadUserClass::Vehicle,
            (30.0, -2.0),
            (-8.0, 0.5),
            t0,
            t0 + 5.0,
            10.0,
        ),
    ];
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: site.into(),
        camera: None,
        source_path: "generated".into(),
        content_sha256: format!("{site}-{t0}"),
        params_json: "{}".into(),
        software_version: "test".into(),
    };
    store.append_trajectory_import(&run, &tracks).unwrap();
}

#[test]
fn an_object_store_dataset_reads_like_a_local_one_and_prunes_by_partition() {
    let dir = tempfile::tempdir().unwrap();
    let bucket = dir.path().join("bucket");
    std::fs::create_dir_all(&bucket).unwrap();
    let objects = Arc::new(LocalFileSystem::new_with_prefix(&bucket).unwrap());
    let remote = Dataset::from_object_store(objects, "ds", "s3://bucket/ds").unwrap();

    let mut stores = Vec::new();
    for name in ["remote", "local"] {
        let mut store = Store::open(&dir.path().join(name)).unwrap();
        if name == "remote" {
            store.set_dataset(remote.clone());
        }
        import(&mut store, "north", 0.0);
        import(&mut store, "south", 86_400.0);
        store.seal().unwrap();
        derive(&mut store, &FormulaParams::default());
        stores.push(store);
    }
    let sql =
        "SELECT speed_mps FROM speeds WHERE speed_mps IS NOT NULL ORDER BY site, object_id, t_s";
    let remote_speeds = f64s(&query(&stores[0], sql), "speed_mps");
    assert_eq!(remote_speeds, f64s(&query(&stores[1], sql), "speed_mps"));
    assert!(remote_speeds.len() > 200);

    let plan = query(
        &stores[0],
        "EXPLAIN SELECT count(*) FROM trajectory_points WHERE site = 'south' AND date = '1970-01-02'",
    );
    let text = arrow::util::pretty::pretty_format_batches(&plan)
        .unwrap()
        .to_string();
    assert!(
        text.contains("ds/table=trajectory_points/site=south/date=1970-01-02/camera=_none/part-")
            && !text.contains("site=north"),
        "only the south partition is scanned:\n{text}"
    );
    let n = query(
        &stores[0],
        "SELECT count(*) AS n FROM trajectory_points WHERE site = 'south'",
    );
    let n = n[0]
        .column(0)
        .as_any()
        .downcast_ref::<arrow::array::Int64Array>()
        .unwrap()
        .value(0);
    assert_eq!(n, 201 + 51);
}

#[test]
fn a_segment_sealed_before_a_column_existed_reads_it_as_null() {
    use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
    use arrow::datatypes::Schema;
    use crosswatch_schema::layout;
    use crosswatch_store::{DatasetManifest, ManifestFile};

    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    import(&mut store, "north", 0.0);
    store.seal().unwrap();

    // A segment of the first release: the schema without `run_key` and
    // `source_track_id`, the two columns added since.
    let current = layout::trajectory_points_schema();
    let n = current.fields().len();
    assert_eq!(current.field(n - 2).name(), "run_key");
    assert_eq!(current.field(n - 1).name(), "source_track_id");
    let old = Arc::new(Schema::new(current.fields()[..n - 2].to_vec()));
    let columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from(vec![900, 901])),
        Arc::new(Int64Array::from(vec![7, 7])),
        Arc::new(StringArray::from(vec!["north", "north"])),
        Arc::new(Int64Array::from(vec![99, 99])),
        Arc::new(StringArray::from(vec!["pedestrian", "pedestrian"])),
        Arc::new(Float64Array::from(vec![1.0, 1.1])),
        Arc::new(Float64Array::from(vec![0.0, 0.1])),
        Arc::new(Float64Array::from(vec![0.0, 0.0])),
    ];
    let batch = RecordBatch::try_new(old.clone(), columns).unwrap();
    let dataset = store.dataset().clone();
    let path = "table=trajectory_points/site=north/date=1970-01-01/camera=_none/part-0000000000000000-000000000900-000000000901.parquet";
    let mut writer = dataset
        .create_segment(path.into(), old, dir.path())
        .unwrap();
    writer.write(&batch).unwrap();
    let info = dataset.finish_segment(writer).unwrap();
    dataset
        .put_manifest(&DatasetManifest {
            format: 1,
            table: "trajectory_points".into(),
            writer: None,
            files: vec![ManifestFile {
                path: path.into(),
                site: "north".into(),
                date: "1970-01-01".into(),
                camera: "_none".into(),
                run_key: String::new(),
                first_row_id: 900,
                last_row_id: 901,
                rows: info.rows,
                bytes: info.bytes,
                sha256: info.sha256,
            }],
        })
        .unwrap();

    let ints = |sql: &str| -> Vec<i64> {
        let b = query(&store, sql);
        (0..b[0].num_columns())
            .map(|i| {
                b[0].column(i)
                    .as_any()
                    .downcast_ref::<Int64Array>()
                    .unwrap()
                    .value(0)
            })
            .collect()
    };
    assert_eq!(
        ints(
            "SELECT count(*), count(run_key), count(source_track_id) FROM trajectory_points WHERE object_id = 99"
        ),
        vec![2, 0, 0],
        "the old file's rows are read, run_key and source_track_id NULL"
    );
    assert_eq!(
        ints(
            "SELECT count(*), count(run_key), count(source_track_id) FROM trajectory_points WHERE object_id <> 99"
        ),
        vec![252, 252, 252]
    );
    assert_eq!(
        ints("SELECT count(*), count(source_track_id) FROM positions WHERE object_id = 99"),
        vec![2, 0],
        "positions passes the NULL through"
    );
}

/// Two writers' logs both number their objects and calibrations from 1. Writer a's
/// object 1 was mapped with its second calibration, writer b's object 1 with its
/// first: `positions` keeps each object's newest calibration per run, so neither
/// hides the other (the choice is per `(run_key, object_id)`, not per `object_id`).
#[test]
fn one_object_id_in_two_writers_logs_keeps_both_objects_positions() {
    use crosswatch_schema::{
        FrameEvent, PixelBox, PointSource, TrackPointEvent, VideoBatch, WorldPointEvent,
    };
    use crosswatch_store::{RunOutcome, RunState};

    let dir = tempfile::tempdir().unwrap();
    let dataset = Dataset::local(&dir.path().join("dataset")).unwrap();
    let mut stores = Vec::new();
    for (writer, calibrations, t0) in [("a", 2, 0.0), ("b", 1, 3600.0)] {
        let mut store = Store::open(&dir.path().join(writer)).unwrap();
        store.set_dataset(dataset.clone());
        let mut calibration_id = 0;
        for v in 0..calibrations {
            let model = format!("{{\"writer\":\"{writer}\",\"version\":{v}}}");
            calibration_id = store
                .append_calibration("s", "cam1", &model)
                .unwrap()
                .0
                .calibration_id;
        }
        assert_eq!(calibration_id, calibrations, "each log numbers from 1");
        let run = NewRun {
            kind: RunKind::IngestVideo,
            site: "s".into(),
            camera: Some("cam1".into()),
            source_path: format!("{writer}.avi"),
            content_sha256: format!("video-{writer}"),
            params_json: "{}".into(),
            software_version: "test".into(),
        };
        let RunState::New { run_id } = store.begin_run(&run, "test-build").unwrap() else {
            panic!("a new run")
        };
        let bbox = PixelBox {
            left_px: 10.0,
            top_px: 20.0,
            width_px: 5.0,
            height_px: 15.0,
        };
        let mut batch = VideoBatch::default();
        for f in 0..10u64 {
            let t_s = t0 + f as f64 / 10.0;
            batch.frames.push(FrameEvent {
                frame_index: f,
                t_s,
            });
            batch.track_points.push(TrackPointEvent {
                track_id: "1".into(),
                class: RoadUserClass::Pedestrian,
                frame_index: f,
                t_s,
                bbox,
                foot_u_px: 12.5,
                foot_v_px: 35.0,
                source: PointSource::Cnn,
            });
            batch.world_points.push(WorldPointEvent {
                track_id: "1".into(),
                t_s,
                x_m: f as f64,
                y_m: 0.0,
                sigma: 0.0,
                cameras: "cam1".into(),
                calibration_id: Some(calibration_id),
            });
        }
        store.append_video_batch(run_id, &batch).unwrap();
        store
            .finish_run(run_id, RunOutcome::Completed, "10 frames")
            .unwrap();
        store.seal().unwrap();
        stores.push(store);
    }
    let rows = query(
        &stores[1],
        "SELECT run_key, count(*) AS n, min(object_id) AS o FROM world_points GROUP BY run_key",
    );
    assert_eq!(
        rows.iter().map(|b| b.num_rows()).sum::<usize>(),
        2,
        "both writers' world points are in the dataset"
    );
    let both = query(
        &stores[1],
        "SELECT t_s FROM positions WHERE object_id = 1 ORDER BY t_s",
    );
    let t = f64s(&both, "t_s");
    assert_eq!(
        t.len(),
        20,
        "ten positions of each writer's object 1: {t:?}"
    );
    assert!(
        t.iter().flatten().any(|&t| t >= 3600.0),
        "writer b's object"
    );
}

/// Two jobs with fresh logs for two hours of one site both number their objects
/// from one. Derived over the dataset, each (run_key, object_id) is its own user: the
/// occupancy grid counts both pedestrians that crossed the origin's cell, the speeds
/// restart for each, and every derived row names its run.
#[test]
fn derived_views_keep_two_writers_objects_of_one_id_apart() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = Dataset::local(&dir.path().join("dataset")).unwrap();
    let mut stores = Vec::new();
    for (writer, t0) in [("a", 0.0), ("b", 3600.0)] {
        let mut store = Store::open(&dir.path().join(writer)).unwrap();
        store.set_dataset(dataset.clone());
        import(&mut store, "s", t0);
        store.seal().unwrap();
        stores.push(store);
    }
    let store = &mut stores[1];
    derive(store, &FormulaParams::default());
    let one = |sql: &str| -> i64 {
        let b = query(store, sql);
        b[0].column(0)
            .as_any()
            .downcast_ref::<arrow::array::Int64Array>()
            .unwrap()
            .value(0)
    };
    assert_eq!(
        one("SELECT count(DISTINCT run_key) AS n FROM positions WHERE object_id = 1"),
        2,
        "both logs have an object 1"
    );
    assert_eq!(
        one(
            "SELECT users FROM occupancy_grid WHERE class = 'pedestrian' AND cell_x = 0 AND cell_y = 0"
        ),
        2,
        "two pedestrians crossed the origin's cell"
    );
    assert_eq!(
        one("SELECT count(*) AS n FROM speeds WHERE object_id = 1 AND speed_mps IS NULL"),
        2,
        "each object's first sample has no speed"
    );
    assert_eq!(
        one("SELECT count(DISTINCT run_key) AS n FROM speeds WHERE object_id = 1"),
        2
    );
    for (view, column) in [
        ("risk", "run_key"),
        ("interactions", "run_key_a"),
        ("interactions", "run_key_b"),
        ("encounters", "run_key_a"),
        ("encounters", "run_key_b"),
    ] {
        assert_eq!(
            one(&format!(
                "SELECT count(*) AS n FROM {view} WHERE {column} IS NULL OR {column} = ''"
            )),
            0,
            "{view}.{column} names the run"
        );
    }
    assert_eq!(
        one("SELECT sum(users) AS n FROM counts WHERE class = 'pedestrian'"),
        2,
        "one pedestrian per hour"
    );
}
