//! Report outputs checked by content: PNGs read back pixel by pixel, GeoJSON parsed
//! back, summary figures against independent SQL over the same views.
//!
//! Set `CROSSWATCH_REPORT_SAMPLES=DIR` to keep the sample pictures, summaries,
//! GeoJSON and a Parquet export (for the notebooks) in DIR; by default they go to a
//! temporary folder that is deleted.

mod compare;
mod geo;
mod heatmap;
mod pets;
mod render;
mod summary;
mod trajectories;

use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use crosswatch_geometry::Homography;
use crosswatch_query::Session;
use crosswatch_report::ReportError;
use crosswatch_schema::{
    FormulaParams, GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind,
};
use crosswatch_store::Store;
use opencv::core::{CV_8UC3, Mat, MatTraitConst, Scalar, Vec3b};
use opencv::imgcodecs;

use RoadUserClass::*;

/// 2023-11-14T22:00:00Z, a multiple of 900 s.
pub const T0: f64 = 1_699_999_200.0;

/// A straight constant-velocity track sampled at `hz` from t0 for `duration_s`
/// (inclusive).
pub fn line(
    id: &str,
    class: RoadUserClass,
    start: (f64, f64),
    v: (f64, f64),
    t0: f64,
    duration_s: f64,
    hz: f64,
) -> ImportedTrack {
    let n = (duration_s * hz).round() as usize;
    ImportedTrack {
        source_track_id: id.into(),
        class,
        points: (0..=n)
            .map(|i| {
                let dt = i as f64 / hz;
                GroundSample {
                    t_s: t0 + dt,
                    x_m: start.0 + v.0 * dt,
                    y_m: start.1 + v.1 * dt,
                }
            })
            .collect(),
    }
}

/// Eight pedestrians on straight lines through (5.5, 5.5) in eight directions, at
/// 1.2 m/s, one every 20 s from T0, each 12 m long: cell (5, 5) has 8 users, every
/// other cell fewer.
pub fn star() -> Vec<ImportedTrack> {
    (0..8)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::PI / 8.0;
            let (s, c) = a.sin_cos();
            line(
                &format!("star{i}"),
                Pedestrian,
                (5.5 - 6.0 * c, 5.5 - 6.0 * s),
                (1.2 * c, 1.2 * s),
                T0 + 20.0 * f64::from(i),
                10.0,
                10.0,
            )
        })
        .collect()
}

/// Rounds a time to 0.1 s so that 10 Hz tracks share instants.
fn tick(t: f64) -> f64 {
    (t * 10.0).round() / 10.0
}

/// A synthetic intersection over 30 minutes from T0, 10 Hz:
/// - vehicles eastbound on y = −10 at exactly 10 m/s, every 45 s;
/// - heavy vehicles westbound on y = −13 at 8 m/s, every 300 s;
/// - cyclists eastbound on y = −7 at 5 m/s, every 120 s;
/// - pedestrians northbound over the road at x = 20 at 1.3 m/s, each reaching the
///   vehicle lane 1.5–2.7 s after a vehicle passed (PET conflicts);
/// - pedestrians southbound at x = 0 at 1.1 m/s;
/// - one cyclist on y = 10 and one pedestrian on y = 5, alone on their lines.
pub fn crossroads() -> Vec<ImportedTrack> {
    let mut t = Vec::new();
    for k in 0..40 {
        let t0 = T0 + 45.0 * f64::from(k);
        t.push(line(
            &format!("car{k}"),
            Vehicle,
            (-30.0, -10.0),
            (10.0, 0.0),
            t0,
            7.0,
            10.0,
        ));
        if k % 3 == 0 {
            // The car reaches x = 20 at t0 + 5; the pedestrian reaches y = −10 at
            // start + 8 / 1.3.
            let start = tick(t0 + 5.0 - 8.0 / 1.3 + 1.5 + 0.3 * f64::from(k % 5));
            t.push(line(
                &format!("ped{k}"),
                Pedestrian,
                (20.0, -18.0),
                (0.0, 1.3),
                start,
                12.0,
                10.0,
            ));
        }
    }
    for k in 0..6 {
        let t0 = T0 + 20.0 + 300.0 * f64::from(k);
        t.push(line(
            &format!("bus{k}"),
            HeavyVehicle,
            (40.0, -13.0),
            (-8.0, 0.0),
            t0,
            8.75,
            10.0,
        ));
    }
    for k in 0..15 {
        let t0 = T0 + 10.0 + 120.0 * f64::from(k);
        t.push(line(
            &format!("bike{k}"),
            Cyclist,
            (-30.0, -7.0),
            (5.0, 0.0),
            t0,
            14.0,
            10.0,
        ));
    }
    for k in 0..18 {
        let t0 = T0 + 3.0 + 97.0 * f64::from(k);
        t.push(line(
            &format!("walk{k}"),
            Pedestrian,
            (0.0, -2.0),
            (0.0, -1.1),
            t0,
            14.5,
            10.0,
        ));
    }
    t.push(line(
        "bike_alone",
        Cyclist,
        (-25.0, 10.0),
        (4.0, 0.0),
        T0 + 600.0,
        15.0,
        10.0,
    ));
    t.push(line(
        "ped_alone",
        Pedestrian,
        (-20.0, 5.0),
        (1.4, 0.0),
        T0 + 900.0,
        35.0,
        10.0,
    ));
    t
}

/// Appends one run per (site, tracks) to a new store and seals it.
pub fn store_with(sites: &[(&str, Vec<ImportedTrack>)]) -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    for (site, tracks) in sites {
        let run = NewRun {
            kind: RunKind::ImportTrajectories,
            site: (*site).into(),
            camera: None,
            source_path: format!("generated:{site}"),
            content_sha256: format!("{site}:{}", tracks.len()),
            params_json: "{}".into(),
            software_version: "test".into(),
        };
        store.append_trajectory_import(&run, tracks).unwrap();
    }
    store.seal().unwrap();
    (dir, store)
}

pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// A store with the sites, derived with the default formula set, and a session on it.
pub fn derived(sites: &[(&str, Vec<ImportedTrack>)]) -> (tempfile::TempDir, Store, Session) {
    let (dir, mut store) = store_with(sites);
    let rt = rt();
    rt.block_on(crosswatch_query::derive(
        &mut store,
        &FormulaParams::default(),
        &mut |_| {},
    ))
    .unwrap();
    let session = rt.block_on(crosswatch_query::open(&store, None)).unwrap();
    (dir, store, session)
}

pub fn sql(session: &Session, q: &str) -> Vec<RecordBatch> {
    rt().block_on(crosswatch_query::run_sql(&session.ctx, q))
        .unwrap_or_else(|e| panic!("{q}: {e:?}"))
}

fn column<T: arrow::datatypes::ArrowPrimitiveType>(
    b: &[RecordBatch],
    name: &str,
    to: &arrow::datatypes::DataType,
) -> Vec<Option<T::Native>> {
    use arrow::array::{Array, AsArray};
    b.iter()
        .flat_map(|b| {
            let a = arrow::compute::cast(b.column_by_name(name).unwrap(), to).unwrap();
            let a = a.as_primitive::<T>().clone();
            (0..a.len())
                .map(|i| a.is_valid(i).then(|| a.value(i)))
                .collect::<Vec<_>>()
        })
        .collect()
}

pub fn f64s(b: &[RecordBatch], name: &str) -> Vec<Option<f64>> {
    column::<arrow::datatypes::Float64Type>(b, name, &arrow::datatypes::DataType::Float64)
}

pub fn i64s(b: &[RecordBatch], name: &str) -> Vec<Option<i64>> {
    column::<arrow::datatypes::Int64Type>(b, name, &arrow::datatypes::DataType::Int64)
}

pub fn strs(b: &[RecordBatch], name: &str) -> Vec<String> {
    use arrow::array::{Array, AsArray};
    b.iter()
        .flat_map(|b| {
            let a = arrow::compute::cast(
                b.column_by_name(name).unwrap(),
                &arrow::datatypes::DataType::Utf8,
            )
            .unwrap();
            let a = a.as_string::<i32>().clone();
            (0..a.len())
                .map(|i| a.value(i).to_owned())
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Where sample outputs go: `$CROSSWATCH_REPORT_SAMPLES` (kept) or a temporary
/// folder (deleted with the guard).
pub fn samples_dir() -> (Option<tempfile::TempDir>, PathBuf) {
    match std::env::var_os("CROSSWATCH_REPORT_SAMPLES") {
        Some(d) => {
            let d = PathBuf::from(d);
            std::fs::create_dir_all(&d).unwrap();
            (None, d)
        }
        None => {
            let t = tempfile::tempdir().unwrap();
            let p = t.path().to_owned();
            (Some(t), p)
        }
    }
}

/// A PNG read back as BGR.
pub fn read_png(path: &Path) -> Mat {
    let m = imgcodecs::imread(path.to_str().unwrap(), imgcodecs::IMREAD_COLOR).unwrap();
    assert!(!m.empty(), "{} did not read back", path.display());
    m
}

pub fn px(img: &Mat, col: i32, row: i32) -> [u8; 3] {
    let v = img.at_2d::<Vec3b>(row, col).unwrap();
    [v[0], v[1], v[2]]
}

/// The pixel containing a continuous picture coordinate.
pub fn px_at(img: &Mat, p: (f64, f64)) -> [u8; 3] {
    px(img, p.0.floor() as i32, p.1.floor() as i32)
}

/// Every pixel of `img` with exactly this colour, as (col, row).
pub fn pixels_with(img: &Mat, bgr: [u8; 3]) -> Vec<(i32, i32)> {
    let mut out = Vec::new();
    for r in 0..img.rows() {
        for c in 0..img.cols() {
            if px(img, c, r) == bgr {
                out.push((c, r));
            }
        }
    }
    out
}

/// A uniform BGR picture.
pub fn uniform(width: i32, height: i32, bgr: [u8; 3]) -> Mat {
    Mat::new_rows_cols_with_default(
        height,
        width,
        CV_8UC3,
        Scalar::new(f64::from(bgr[0]), f64::from(bgr[1]), f64::from(bgr[2]), 0.0),
    )
    .unwrap()
}

/// A made-up camera looking at the star from the south: image_from_world.
pub const STAR_CAMERA: [[f64; 3]; 3] = [[30.0, 2.0, 150.0], [0.0, -25.0, 400.0], [0.0, 0.01, 1.0]];

pub fn star_world_from_image() -> Homography {
    Homography::from_rows(STAR_CAMERA).unwrap().inverse()
}

#[test]
fn nothing_derived_is_a_clear_error() {
    let (_d, store) = store_with(&[("star", star())]);
    let session = rt().block_on(crosswatch_query::open(&store, None)).unwrap();
    let out = tempfile::tempdir().unwrap();
    let e = rt()
        .block_on(crosswatch_report::heatmap_png(
            &session,
            "star",
            None,
            None,
            &out.path().join("h.png"),
            &Default::default(),
        ))
        .unwrap_err();
    assert!(matches!(e, ReportError::NotDerived), "{e:?}");
    let e = rt()
        .block_on(crosswatch_report::summary(&session, "star", 900.0))
        .unwrap_err();
    assert!(matches!(e, ReportError::NotDerived), "{e:?}");
}
