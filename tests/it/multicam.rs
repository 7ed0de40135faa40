//! The multi-camera path end to end: `crosswatch synth` renders the `crossing` scene
//! (three calibrated cameras with lens distortion, a bus hiding a pedestrian from the
//! `south` camera), `crosswatch ingest --site` ingests all cameras with the motion
//! detector and fuses them, `crosswatch eval world` scores the fused run and each
//! camera's own run against the world ground truth.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use opencv::core::Size;
use opencv::prelude::*;
use opencv::videoio::{VideoCapture, VideoWriter};

use crate::{crosswatch, ok, query_json};

fn json_line(out: &str) -> serde_json::Value {
    serde_json::from_str(out.lines().last().expect("a JSON line")).expect("JSON")
}

fn eval_world(store: &Path, gt: &Path, run: i64) -> serde_json::Value {
    json_line(&ok(&crosswatch(
        store,
        &[
            "eval",
            "world",
            "--gt",
            gt.to_str().unwrap(),
            "--run",
            &run.to_string(),
            "--json",
        ],
    )))
}

/// The best scores over a site ingest's camera runs (each scored alone against the world
/// ground truth), and every run's scores as text, the fused run first.
struct CameraBests {
    mota: f64,
    recall: f64,
    median_m: f64,
    report: String,
}

fn camera_bests(
    store: &Path,
    world: &Path,
    summary: &serde_json::Value,
    fused: &serde_json::Value,
) -> CameraBests {
    let mut bests = CameraBests {
        mota: f64::NEG_INFINITY,
        recall: 0.0,
        median_m: f64::INFINITY,
        report: format!("fused: {fused}\n"),
    };
    for c in summary["cameras"].as_array().unwrap() {
        let m = eval_world(store, world, c["run_id"].as_i64().unwrap());
        bests.report.push_str(&format!("{}: {m}\n", c["camera"]));
        bests.mota = bests.mota.max(m["mota"].as_f64().unwrap());
        bests.recall = bests.recall.max(m["recall"].as_f64().unwrap());
        bests.median_m = bests.median_m.min(m["median_error_m"].as_f64().unwrap());
    }
    eprintln!("{}", bests.report);
    bests
}

fn synth(out: &Path, seconds: Option<&str>) {
    let mut args = vec![
        "synth",
        "--scene",
        "crossing",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        "7",
    ];
    if let Some(s) = seconds {
        args.extend(["--seconds", s]);
    }
    ok(&crosswatch(&out.join("unused-store"), &args));
    for f in [
        "site.toml",
        "world.csv",
        "south.avi",
        "east.avi",
        "north.avi",
        "cameras/south.toml",
        "gt/south/gt.txt",
    ] {
        assert!(out.join(f).is_file(), "synth wrote {f}");
    }
}

/// World ground truth rows `(t, x, y)` of one ground-truth id.
fn world_track(world_csv: &Path, id: &str) -> Vec<(f64, f64, f64)> {
    std::fs::read_to_string(world_csv)
        .unwrap()
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0] == id).then(|| {
                (
                    f[2].parse().unwrap(),
                    f[3].parse().unwrap(),
                    f[4].parse().unwrap(),
                )
            })
        })
        .collect()
}

#[test]
fn fused_cameras_see_more_and_better_than_any_single_camera_and_cover_an_occlusion() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("crossing");
    synth(&scene, None);
    // The scene hides pedestrian 2 from the south camera for at least a second while it
    // is in that camera's field of view: its visible share there drops to (almost) zero.
    let south_gt = std::fs::read_to_string(scene.join("gt/south/gt.txt")).unwrap();
    let hidden_frames = south_gt
        .lines()
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[1] == "2" && f[8].parse::<f64>().unwrap() < 0.1)
        .count();
    let south_frames_of_2: Vec<u32> = south_gt
        .lines()
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[1] == "2")
        .map(|f| f[0].parse().unwrap())
        .collect();
    let gap = south_frames_of_2
        .windows(2)
        .map(|w| w[1] - w[0])
        .max()
        .unwrap_or(0);
    assert!(
        hidden_frames + gap as usize >= 10,
        "pedestrian 2 is hidden from the south camera for ≥ 1 s at 10 fps (hidden {hidden_frames}, gap {gap})"
    );

    let store = dir.path().join("store");
    let site = scene.join("site.toml");
    let out = ok(&crosswatch(
        &store,
        &[
            "ingest",
            "--site",
            site.to_str().unwrap(),
            "--motion-only",
            "--json",
        ],
    ));
    let summary = json_line(&out);
    let fused_run = summary["fused_run_id"].as_i64().unwrap();
    assert_eq!(summary["cameras"].as_array().unwrap().len(), 3);

    let world = scene.join("world.csv");
    let fused = eval_world(&store, &world, fused_run);
    let CameraBests {
        mota: best_mota,
        recall: best_recall,
        median_m: best_median,
        report,
    } = camera_bests(&store, &world, &summary, &fused);
    // Measured (seed 7, 14 s): fused MOTA 0.403, recall 0.564, precision 0.794, median
    // 0.165 m; the cameras' MOTA −0.005–0.264, recall 0.340–0.358, median 0.276–0.393 m
    // (their points footprint centres too).
    let mota = fused["mota"].as_f64().unwrap();
    assert!(
        mota > best_mota + 0.1,
        "fused MOTA {mota} vs best camera {best_mota}\n{report}"
    );
    let recall = fused["recall"].as_f64().unwrap();
    assert!(
        recall >= 0.55 && recall > best_recall + 0.2,
        "fused recall {recall} vs best camera {best_recall}\n{report}"
    );
    let median = fused["median_error_m"].as_f64().unwrap();
    assert!(
        median <= 0.2 && median < best_median,
        "fused median error {median} m vs best camera {best_median} m\n{report}"
    );

    // Pedestrian 2 stays one fused object through the occlusion: at every ground-truth
    // frame from 1 s before to 1 s after it, a point of the same fused id lies within 1 m
    // (measured: 31 of 31 frames, one id).
    let rows = query_json(
        &store,
        &format!("SELECT object_id, t_s, x_m, y_m FROM world_points WHERE run_id = {fused_run}"),
    );
    let mut by_time: BTreeMap<i64, Vec<(i64, f64, f64)>> = BTreeMap::new();
    for r in &rows {
        let t = (r["t_s"].as_f64().unwrap() * 10.0).round() as i64;
        by_time.entry(t).or_default().push((
            r["object_id"].as_i64().unwrap(),
            r["x_m"].as_f64().unwrap(),
            r["y_m"].as_f64().unwrap(),
        ));
    }
    let mut ids: HashMap<i64, usize> = HashMap::new();
    let mut missing = 0;
    let mut frames = 0;
    for (t, x, y) in world_track(&world, "2")
        .into_iter()
        .filter(|(t, _, _)| (5.5..=8.5).contains(t))
    {
        frames += 1;
        let near = by_time.get(&((t * 10.0).round() as i64)).and_then(|ps| {
            ps.iter()
                .map(|&(id, px, py)| (id, (px - x).hypot(py - y)))
                .filter(|&(_, d)| d <= 1.0)
                .min_by(|a, b| a.1.total_cmp(&b.1))
        });
        match near {
            Some((id, _)) => *ids.entry(id).or_default() += 1,
            None => missing += 1,
        }
    }
    assert!(
        frames >= 25,
        "pedestrian 2 is in the scene during the occlusion ({frames} frames)"
    );
    assert!(
        missing == 0 && ids.len() == 1,
        "{missing} of {frames} frames without a fused point near pedestrian 2, fused ids {ids:?}"
    );

    // Derived views see fused objects only: positions hold the fused run's points and
    // none of its per-camera inputs' single-view points.
    let counts = query_json(
        &store,
        "SELECT run_id, count(*) AS n FROM positions GROUP BY run_id",
    );
    assert_eq!(counts.len(), 1, "{counts:?}");
    assert_eq!(counts[0]["run_id"].as_i64(), Some(fused_run));

    // Ingesting the same site again adds nothing.
    let again = json_line(&ok(&crosswatch(
        &store,
        &[
            "ingest",
            "--site",
            site.to_str().unwrap(),
            "--motion-only",
            "--json",
        ],
    )));
    assert_eq!(again["added"], serde_json::json!(false));
    assert_eq!(again["fused_run_id"].as_i64(), Some(fused_run));
}

fn copy_scene(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.join("cameras")).unwrap();
    for f in ["site.toml", "south.avi", "east.avi", "north.avi"] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
    for c in ["south", "east", "north"] {
        std::fs::copy(
            from.join(format!("cameras/{c}.toml")),
            to.join(format!("cameras/{c}.toml")),
        )
        .unwrap();
    }
}

fn ingest_fails(case: &Path, needles: &[&str]) {
    let store = case.join("store");
    let site = case.join("site.toml");
    let out = crosswatch(
        &store,
        &["ingest", "--site", site.to_str().unwrap(), "--motion-only"],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{}: must fail", case.display());
    for n in needles {
        assert!(
            stderr.contains(n),
            "{}: the error names {n:?}: {stderr}",
            case.display()
        );
    }
    assert!(
        !store.join("log.sqlite").exists() || {
            let runs = query_json(&store, "SELECT count(*) AS n FROM positions");
            runs[0]["n"].as_i64() == Some(0)
        }
    );
}

#[test]
fn bad_site_files_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("short");
    synth(&scene, Some("2"));

    // A reference camera that is not listed.
    let case = dir.path().join("unknown");
    copy_scene(&scene, &case);
    let text = std::fs::read_to_string(case.join("site.toml")).unwrap();
    std::fs::write(
        case.join("site.toml"),
        text.replace(
            "reference_camera = \"south\"",
            "reference_camera = \"west\"",
        ),
    )
    .unwrap();
    ingest_fails(
        &case,
        &["site.toml", "\"west\"", "not one of the listed cameras"],
    );

    // A camera whose calibration file is missing.
    let case = dir.path().join("missing");
    copy_scene(&scene, &case);
    std::fs::remove_file(case.join("cameras/east.toml")).unwrap();
    ingest_fails(
        &case,
        &["camera \"east\"", "cameras/east.toml", "does not exist"],
    );

    // A camera with both a video and a stream.
    let case = dir.path().join("two-sources");
    copy_scene(&scene, &case);
    let text = std::fs::read_to_string(case.join("site.toml")).unwrap();
    std::fs::write(
        case.join("site.toml"),
        text.replacen(
            "video = \"east.avi\"",
            "video = \"east.avi\"\nstream = \"rtsp://127.0.0.1:1/east\"",
            1,
        ),
    )
    .unwrap();
    ingest_fails(&case, &["camera \"east\"", "both `video` and `stream`"]);

    // A calibration deviation that is not a length in pixels.
    let case = dir.path().join("calibration-std");
    copy_scene(&scene, &case);
    let east = text.find("id = \"east\"").unwrap();
    let at = east + text[east..].find("calibration_std_px = 1.0").unwrap();
    let mut bad = text.clone();
    bad.replace_range(
        at..at + "calibration_std_px = 1.0".len(),
        "calibration_std_px = -2.0",
    );
    std::fs::write(case.join("site.toml"), bad).unwrap();
    ingest_fails(
        &case,
        &[
            "camera \"east\"",
            "`calibration_std_px` must be finite and ≥ 0, got -2",
        ],
    );

    // A live camera: `ingest --site` is for recorded videos, `watch` for live ones.
    let case = dir.path().join("live");
    copy_scene(&scene, &case);
    std::fs::write(
        case.join("site.toml"),
        text.replacen(
            "video = \"east.avi\"",
            "stream = \"rtsp://127.0.0.1:1/east\"",
            1,
        ),
    )
    .unwrap();
    ingest_fails(
        &case,
        &["camera \"east\"", "live stream", "crosswatch watch"],
    );

    // A calibration that is only a homography: fusion needs a full camera model.
    let case = dir.path().join("homography");
    copy_scene(&scene, &case);
    std::fs::write(
        case.join("cameras/north.toml"),
        "id = \"north\"\nsite = \"synth-crossing\"\nwidth_px = 640\nheight_px = 480\n\
         homography = [[0.05, 0.0, -16.0], [0.0, -0.05, 12.0], [0.0, 0.0, 1.0]]\n",
    )
    .unwrap();
    ingest_fails(
        &case,
        &["camera \"north\"", "homography", "full camera model"],
    );

    // Videos of different frame rates: the east video re-encoded at 15 fps.
    let case = dir.path().join("rates");
    copy_scene(&scene, &case);
    let src = scene.join("east.avi");
    let dst = case.join("east.avi");
    let mut cap = VideoCapture::from_file(src.to_str().unwrap(), opencv::videoio::CAP_ANY).unwrap();
    let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut w = VideoWriter::new(
        dst.to_str().unwrap(),
        fourcc,
        15.0,
        Size::new(640, 480),
        true,
    )
    .unwrap();
    let mut frame = Mat::default();
    while cap.read(&mut frame).unwrap() {
        w.write(&frame).unwrap();
    }
    w.release().unwrap();
    ingest_fails(&case, &["different frame rates", "\"east\"", "--fps"]);
    // With --fps every camera is decimated to a common rate and the ingest goes through.
    let store = case.join("store-resampled");
    let site = case.join("site.toml");
    let out = ok(&crosswatch(
        &store,
        &[
            "ingest",
            "--site",
            site.to_str().unwrap(),
            "--motion-only",
            "--fps",
            "5",
            "--json",
        ],
    ));
    assert!(json_line(&out)["fused_run_id"].as_i64().is_some());
}

#[test]
fn a_synthetic_camera_ingested_alone_is_scored_on_the_ground() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("crossing");
    synth(&scene, Some("8"));
    let store = dir.path().join("store");
    let video = scene.join("east.avi");
    let camera = scene.join("cameras/east.toml");
    let out = ok(&crosswatch(
        &store,
        &[
            "ingest",
            video.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
            "--motion-only",
            "--json",
        ],
    ));
    let run = json_line(&out)["run_id"].as_i64().unwrap();
    let world = scene.join("world.csv");
    let m = eval_world(&store, &world, run);
    eprintln!("east alone: {m}");
    let gt_rows = std::fs::read_to_string(&world).unwrap().lines().count() as i64 - 1;
    assert_eq!(m["num_gt"].as_i64(), Some(gt_rows));
    // Measured (seed 8, motion detector, east camera alone): recall 0.262, precision
    // 0.452, MOTA −0.055, median error 0.357 m (0.51 m when single-camera points were
    // boxes' bottom centres, the footprint's near edge, and not its centre, which
    // world.csv gives). The motion detector merges and splits road users on this scene.
    // Floors sit just below the measurement.
    let recall = m["recall"].as_f64().unwrap();
    let precision = m["precision"].as_f64().unwrap();
    let median = m["median_error_m"].as_f64().unwrap();
    assert!(recall >= 0.22, "single-camera ground recall {recall}");
    assert!(
        precision >= 0.40,
        "single-camera ground precision {precision}"
    );
    assert!(
        median < 0.45,
        "single-camera median ground error {median} m"
    );
    // A tighter match radius can only lose matches.
    let strict = json_line(&ok(&crosswatch(
        &store,
        &[
            "eval",
            "world",
            "--gt",
            world.to_str().unwrap(),
            "--run",
            &run.to_string(),
            "--max-distance-m",
            "0.3",
            "--json",
        ],
    )));
    assert!(strict["true_positives"].as_i64() <= m["true_positives"].as_i64());
    // Bad input is refused by name.
    let e = crosswatch(
        &store,
        &[
            "eval",
            "world",
            "--gt",
            world.to_str().unwrap(),
            "--run",
            "999",
        ],
    );
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("no run 999"));
    let e = crosswatch(
        &store,
        &[
            "synth",
            "--scene",
            "roundabout",
            "--out",
            dir.path().join("x").to_str().unwrap(),
        ],
    );
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("roundabout"));
}

/// The four-camera `intersection` scene (four legs, turning vehicles): fusion beats every
/// single camera there too, and places road users within 0.2 m (median).
#[test]
fn the_intersection_scene_fuses_four_cameras_better_than_any_one() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("intersection");
    ok(&crosswatch(
        &dir.path().join("unused-store"),
        &[
            "synth",
            "--scene",
            "intersection",
            "--out",
            scene.to_str().unwrap(),
            "--seed",
            "7",
        ],
    ));
    let store = dir.path().join("store");
    let site = scene.join("site.toml");
    let summary = json_line(&ok(&crosswatch(
        &store,
        &[
            "ingest",
            "--site",
            site.to_str().unwrap(),
            "--motion-only",
            "--json",
        ],
    )));
    let world = scene.join("world.csv");
    let fused = eval_world(&store, &world, summary["fused_run_id"].as_i64().unwrap());
    assert_eq!(summary["cameras"].as_array().unwrap().len(), 4);
    let CameraBests {
        mota: best_mota,
        median_m: best_median,
        report,
        ..
    } = camera_bests(&store, &world, &summary, &fused);
    // Measured (seed 7): fused MOTA 0.507, median 0.157 m; the cameras' MOTA 0.021–0.097,
    // median 0.380–0.573 m.
    let mota = fused["mota"].as_f64().unwrap();
    assert!(
        mota > best_mota + 0.1,
        "fused MOTA {mota} vs best camera {best_mota}\n{report}"
    );
    let median = fused["median_error_m"].as_f64().unwrap();
    assert!(
        median <= 0.2 && median < best_median,
        "fused median {median} m vs best camera {best_median} m\n{report}"
    );
}

#[test]
fn a_site_ingest_seals_into_the_dataset_url() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, Some("5"));
    let store = dir.path().join("store");
    let dataset = dir.path().join("shared-dataset");
    let url = format!("file://{}", dataset.display());
    let site = scene.join("site.toml");
    let out = ok(&crosswatch(
        &store,
        &[
            "--dataset-url",
            &url,
            "ingest",
            "--site",
            site.to_str().unwrap(),
            "--motion-only",
            "--json",
        ],
    ));
    assert!(json_line(&out)["fused_run_id"].as_i64().is_some(), "{out}");
    // Every segment is in the dataset (its manifests name them), none in the store's
    // own folder: before, `ingest --site` opened the store without the dataset.
    let manifests = std::fs::read_dir(dataset.join("_manifest"))
        .unwrap()
        .count();
    assert!(manifests >= 1, "the dataset has {manifests} manifests");
    assert!(
        dataset.join("table=world_points").is_dir(),
        "segments under {}",
        dataset.display()
    );
    assert!(
        !store.join("segments").join("table=world_points").exists(),
        "a segment was sealed into the store's own folder"
    );
    // A reader of the dataset with a log of its own sees the fused positions.
    let reader = dir.path().join("reader");
    let out = ok(&crosswatch(
        &reader,
        &[
            "--dataset-url",
            &url,
            "query",
            "--format",
            "csv",
            "SELECT count(*) AS n FROM world_points",
        ],
    ));
    let n: i64 = out.lines().nth(1).unwrap().trim().parse().unwrap();
    assert!(n > 0, "{out}");
    ok(&crosswatch(&store, &["--dataset-url", &url, "check"]));
}

/// A calibration change between two site ingests of the same videos (a corrected camera
/// file): each camera's run is the one begun under the earlier calibration, so no frame
/// is logged twice. Before, the changed camera began a new run and logged every frame
/// again.
#[test]
fn a_site_ingest_after_a_calibration_change_logs_no_frame_twice() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, Some("3"));
    let store = dir.path().join("store");
    let site = scene.join("site.toml");
    let args = [
        "ingest",
        "--site",
        site.to_str().unwrap(),
        "--motion-only",
        "--max-frames",
        "12",
    ];
    ok(&crosswatch(&store, &args));
    let count = |sql: &str| -> i64 {
        let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
        conn.query_row(sql, [], |r| r.get(0)).unwrap()
    };
    let frames = count("SELECT count(*) FROM frames");
    let runs = count("SELECT count(*) FROM runs WHERE kind = 'ingest_video'");
    let cameras = std::fs::read_to_string(&site)
        .unwrap()
        .matches("[[cameras]]")
        .count() as i64;
    let camera_runs =
        count("SELECT count(*) FROM runs WHERE kind = 'ingest_video' AND camera IS NOT NULL");
    assert!(
        frames > 0 && cameras >= 2 && camera_runs == cameras && runs == cameras + 1,
        "{frames} frames, {runs} runs (one fused) of {cameras} cameras"
    );
    // The south camera moved by 2 cm in its file: a new calibration of that camera.
    let camera = scene.join("cameras/south.toml");
    let text = std::fs::read_to_string(&camera).unwrap();
    let changed: String = text
        .lines()
        .map(|l| match l.strip_prefix("tvec_m = [") {
            Some(rest) => {
                let (first, others) = rest.split_once(',').expect("tvec_m = [x, y, z]");
                let x: f64 = first.trim().parse().unwrap();
                format!("tvec_m = [{},{others}", x + 0.02)
            }
            None => l.to_owned(),
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(text.trim_end(), changed, "{text}");
    std::fs::write(&camera, changed).unwrap();
    let again = crosswatch(&store, &args);
    let out = ok(&again);
    assert_eq!(
        count("SELECT count(*) FROM calibrations WHERE camera = 'south'"),
        2,
        "{out}"
    );
    assert_eq!(count("SELECT count(*) FROM frames"), frames, "{out}");
    assert_eq!(
        count("SELECT count(*) FROM runs WHERE kind = 'ingest_video'"),
        runs,
        "{out}"
    );
    ok(&crosswatch(&store, &["check"]));
}

/// A site whose cameras are PETS 2009 Tsai calibrations ingests and fuses with the CNN.
/// Only View 001's recording (vtest.avi) is in the shared data: it stands in for View
/// 002's too (same frame size), so this checks the path — Tsai models loaded as full
/// cameras, detections fused on their ground plane — not the fused result's quality.
#[test]
fn a_site_of_tsai_cameras_ingests_and_fuses() {
    let dir = tempfile::tempdir().unwrap();
    let video = crate::shared_data("video/vtest.avi");
    for view in ["001", "002"] {
        std::fs::write(
            dir.path().join(format!("view{view}.toml")),
            format!(
                "id = \"view{view}\"\nsite = \"pets2009\"\nwidth_px = 768\nheight_px = 576\nfps = 7.0\ntsai = {:?}\n",
                crate::shared_data(&format!("pets2009/View_{view}.xml"))
                    .display()
                    .to_string()
            ),
        )
        .unwrap();
    }
    let site = dir.path().join("site.toml");
    std::fs::write(
        &site,
        format!(
            "site = \"pets2009\"\nreference_camera = \"view001\"\n\
             [[cameras]]\nid = \"view001\"\nvideo = {v:?}\ncalibration = \"view001.toml\"\n\
             [[cameras]]\nid = \"view002\"\nvideo = {v:?}\ncalibration = \"view002.toml\"\n",
            v = video.display().to_string()
        ),
    )
    .unwrap();
    let store = dir.path().join("store");
    let ort_lib = std::env::var("CROSSWATCH_ORT_LIB")
        .expect("CROSSWATCH_ORT_LIB is not set: run the tests through scripts/test.sh");
    let model = crate::shared_data("models/yolox_nano_416.onnx");
    let out = ok(&crosswatch(
        &store,
        &[
            "ingest",
            "--site",
            site.to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
            "--ort-lib",
            &ort_lib,
            "--max-frames",
            "40",
        ],
    ));
    let rows = query_json(
        &store,
        "SELECT count(DISTINCT run_key) AS runs, count(DISTINCT object_id) AS objects, \
         max(abs(x_m)) AS max_x_m, max(abs(y_m)) AS max_y_m FROM positions",
    );
    let row = &rows[0];
    assert_eq!(
        row["runs"].as_i64(),
        Some(1),
        "one fused run: {out}\n{rows:?}"
    );
    assert!(row["objects"].as_i64().unwrap_or(0) >= 3, "{out}\n{rows:?}");
    // The PETS scene lies within about 30 m of the calibration's origin.
    for key in ["max_x_m", "max_y_m"] {
        assert!(
            row[key].as_f64().unwrap_or(f64::NAN) < 40.0,
            "{key}: {rows:?}"
        );
    }
    let cameras = query_json(
        &store,
        "SELECT count(*) AS n FROM runs WHERE kind = 'ingest_video' AND camera IS NOT NULL",
    );
    assert_eq!(cameras[0]["n"].as_i64(), Some(2), "{out}");
}

/// The whole image path on people a CNN detects: `crosswatch synth --scene plaza` draws
/// its fourteen pedestrians as real people (walking crops cut from PETS 2009's vtest.avi by
/// its ground truth), `ingest --site` runs YOLOX, the image tracker and fusion over the
/// four videos, and the fused run beats every camera alone on the ground.
#[test]
fn real_people_on_a_synthetic_plaza_fused_with_yolox_beat_every_camera() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("plaza");
    let (video, gt) = (
        crate::shared_data("video/vtest.avi"),
        crate::shared_data("pets2009/gt.txt"),
    );
    let out = ok(&crosswatch(
        &dir.path().join("unused-store"),
        &[
            "synth",
            "--scene",
            "plaza",
            "--out",
            scene.to_str().unwrap(),
            "--seed",
            "1",
            "--person-crops",
            video.to_str().unwrap(),
            "--person-crops-gt",
            gt.to_str().unwrap(),
        ],
    ));
    assert!(out.contains("walking sequences of real people"), "{out}");
    let store = dir.path().join("store");
    let model = crate::shared_data("models/yolox_nano_416.onnx");
    let summary = json_line(&ok(&crosswatch(
        &store,
        &[
            "ingest",
            "--site",
            scene.join("site.toml").to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
            "--json",
        ],
    )));
    assert_eq!(summary["cameras"].as_array().unwrap().len(), 4);
    let world = scene.join("world.csv");
    let fused = eval_world(&store, &world, summary["fused_run_id"].as_i64().unwrap());
    let CameraBests {
        mota: best_mota,
        recall: best_recall,
        median_m: best_median,
        report,
    } = camera_bests(&store, &world, &summary, &fused);
    // Measured (seed 1, 20 s): fused MOTA 0.903, recall 0.943, precision 0.974, median
    // 0.111 m; the cameras' MOTA 0.735–0.764, recall 0.770–0.803, precision 0.963–0.978,
    // median 0.187–0.230 m. YOLOX detects the crops: every camera's recall is above 0.7.
    let (mota, recall, median) = (
        fused["mota"].as_f64().unwrap(),
        fused["recall"].as_f64().unwrap(),
        fused["median_error_m"].as_f64().unwrap(),
    );
    assert!(best_recall > 0.7, "YOLOX detects the people\n{report}");
    assert!(
        mota >= best_mota + 0.05,
        "fused MOTA {mota} vs best camera {best_mota}\n{report}"
    );
    assert!(
        recall > best_recall + 0.1,
        "fused recall {recall} vs best camera {best_recall}\n{report}"
    );
    assert!(
        median <= 0.2 && median < best_median,
        "fused median {median} m vs best camera {best_median} m\n{report}"
    );
    let precision = fused["precision"].as_f64().unwrap();
    assert!(precision >= 0.93, "fused precision {precision}\n{report}");
}
