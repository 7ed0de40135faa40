//! Partitioned derivation ([`crosswatch_query::partition`]): each (site, day)
//! partition reads its window — the day, its margin, and every road user present
//! there whole — and its rows equal those of a derivation that reads the whole
//! store, on a store whose users cross midnight (one for two nights), meet across
//! it and pass a conflict point on either side of it. Deriving again touches
//! nothing; adding a day re-derives only that day and the day before.

use std::collections::BTreeMap;

use arrow::array::{Array, Float64Array, RecordBatch};
use arrow::util::display::array_value_to_string;
use crosswatch_query::DeriveOptions;
use crosswatch_query::views::all_view_names;
use crosswatch_schema::{FormulaParams, GroundSample, ImportedTrack, NewRun, RunKind};
use crosswatch_store::Store;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::movements::site;
use crate::*;

/// 2024-10-04T00:00:00Z.
const DAY0_S: f64 = 20_000.0 * 86_400.0;

/// A user along a polyline at `speed_mps`, sampled at `hz`, starting at `t0`.
fn path(
    id: &str,
    class: crosswatch_schema::RoadUserClass,
    points: &[(f64, f64)],
    speed_mps: f64,
    t0: f64,
    hz: f64,
) -> ImportedTrack {
    let mut samples = Vec::new();
    let mut t = t0;
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let steps = (len / speed_mps * hz).round().max(1.0) as usize;
        for k in 0..steps {
            let f = k as f64 / steps as f64;
            samples.push(GroundSample {
                t_s: t,
                x_m: a.0 + f * (b.0 - a.0),
                y_m: a.1 + f * (b.1 - a.1),
            });
            t += 1.0 / hz;
        }
    }
    let last = points[points.len() - 1];
    samples.push(GroundSample {
        t_s: t,
        x_m: last.0,
        y_m: last.1,
    });
    ImportedTrack {
        source_track_id: id.into(),
        class,
        points: samples,
    }
}

/// Traffic through the four-leg site around each of `days` midnights (starting on
/// either side) and at midday, plus a pedestrian who stays in the box for 30 hours
/// (two midnights).
fn traffic(days: i64, seed: u64) -> Vec<ImportedTrack> {
    use crosswatch_schema::RoadUserClass::*;
    let mut rng = StdRng::seed_from_u64(seed);
    let routes: [&[(f64, f64)]; 5] = [
        &[(-3.0, 50.0), (-3.0, -50.0)],
        &[(50.0, 3.0), (-50.0, 3.0)],
        &[(3.0, -50.0), (3.0, 50.0)],
        &[(-50.0, -3.0), (-3.0, -3.0), (-3.0, -50.0)],
        &[(50.0, 3.0), (3.0, 3.0), (3.0, 50.0)],
    ];
    let mut tracks = Vec::new();
    for day in 0..days {
        for centre in [
            DAY0_S + day as f64 * 86_400.0,
            DAY0_S + (day as f64 + 0.5) * 86_400.0,
        ] {
            for k in 0..24 {
                let t0 = centre + rng.random_range(-40.0..25.0);
                let id = format!("d{day}-{centre}-{k}");
                if k % 4 == 3 {
                    let (x0, x1) = if rng.random_bool(0.5) {
                        (-12.0, 12.0)
                    } else {
                        (12.0, -12.0)
                    };
                    tracks.push(path(
                        &id,
                        Pedestrian,
                        &[(x0, -12.0), (x1, -12.0)],
                        1.4,
                        t0,
                        10.0,
                    ));
                } else {
                    let route = routes[rng.random_range(0..routes.len())];
                    let class = if k % 5 == 0 { Cyclist } else { Vehicle };
                    let speed = rng.random_range(6.0..12.0);
                    tracks.push(path(&id, class, route, speed, t0, 10.0));
                }
            }
        }
    }
    // Two midnights in the box (30 hours from 21:36), at 1 Hz, walking a square.
    let square = [(-6.0, -6.0), (6.0, -6.0), (6.0, 6.0), (-6.0, 6.0)];
    let loops: Vec<(f64, f64)> = (0..2000).flat_map(|_| square.to_vec()).collect();
    let mut stay = path(
        "stay",
        Pedestrian,
        &loops,
        0.5,
        DAY0_S + 0.9 * 86_400.0,
        1.0,
    );
    stay.points.truncate(30 * 3600);
    tracks.push(stay);
    tracks
}

fn import(store: &mut Store, tracks: &[ImportedTrack], name: &str) {
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: "test".into(),
        camera: None,
        source_path: name.into(),
        content_sha256: name.into(),
        params_json: "{}".into(),
        software_version: "test".into(),
    };
    store.append_trajectory_import(&run, tracks).unwrap();
    store.seal().unwrap();
}

fn derive_with(store: &mut Store, options: &DeriveOptions) -> crosswatch_query::DeriveReport {
    let site = site();
    rt().block_on(crosswatch_query::derive_partitions(
        store,
        &FormulaParams::default(),
        Some(&site),
        options,
        &mut |_| {},
    ))
    .unwrap()
}

/// One cell of a row: floats kept as numbers, everything else as text.
#[derive(Debug, Clone, PartialEq)]
enum Cell {
    F(Option<f64>),
    T(String),
}

/// Every row of every view (and `track_days`), sorted by their text (floats to
/// 1e-6), by view.
fn snapshot(store: &Store) -> BTreeMap<String, Vec<Vec<Cell>>> {
    let mut out = BTreeMap::new();
    for view in all_view_names().chain(["track_days"]) {
        let batches: Vec<RecordBatch> = query(store, &format!("SELECT * FROM {view}"));
        let mut rows: Vec<(String, Vec<Cell>)> = Vec::new();
        for b in &batches {
            for r in 0..b.num_rows() {
                let cells: Vec<Cell> = b
                    .columns()
                    .iter()
                    .map(|c| match c.as_any().downcast_ref::<Float64Array>() {
                        Some(f) => Cell::F(f.is_valid(r).then(|| f.value(r))),
                        None => Cell::T(array_value_to_string(c, r).unwrap()),
                    })
                    .collect();
                let key = cells
                    .iter()
                    .map(|c| match c {
                        Cell::F(Some(v)) => format!("{v:.6}"),
                        Cell::F(None) => "-".into(),
                        Cell::T(t) => t.clone(),
                    })
                    .collect::<Vec<_>>()
                    .join("|");
                rows.push((key, cells));
            }
        }
        rows.sort_by(|a, b| a.0.cmp(&b.0));
        out.insert(view.to_owned(), rows.into_iter().map(|r| r.1).collect());
    }
    out
}

fn assert_same(a: &BTreeMap<String, Vec<Vec<Cell>>>, b: &BTreeMap<String, Vec<Vec<Cell>>>) {
    for (view, rows) in a {
        let other = &b[view];
        assert_eq!(rows.len(), other.len(), "{view}: rows");
        for (x, y) in rows.iter().zip(other) {
            for (k, (p, q)) in x.iter().zip(y).enumerate() {
                let same = match (p, q) {
                    (Cell::F(Some(u)), Cell::F(Some(v))) => {
                        (u - v).abs() <= 1e-9 * u.abs().max(v.abs()).max(1.0)
                    }
                    _ => p == q,
                };
                assert!(same, "{view} column {k}: {p:?} vs {q:?}\n{x:?}\n{y:?}");
            }
        }
    }
}

#[test]
fn partitioned_equals_whole_store() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    import(&mut store, &traffic(3, 11), "three days");
    let first = derive_with(&mut store, &DeriveOptions::default());
    // The evening before day 0 (its first midnight's traffic), days 0, 1, 2.
    assert_eq!(first.partitions, 4);
    assert_eq!(first.partitions_derived.len(), 4);
    let partitioned = snapshot(&store);
    // The store is rich enough to test the edges.
    for view in ["interactions", "pet", "conflicts", "movements", "tmc_peaks"] {
        assert!(!partitioned[view].is_empty(), "{view} has rows");
    }
    let pet_across_midnight = query(
        &store,
        "SELECT count(*) AS n FROM pet WHERE floor(t_a_s / 86400) <> floor(t_b_s / 86400)",
    );
    assert!(
        i64s(&pet_across_midnight, "n")[0] > 0,
        "a PET spans midnight"
    );
    let movement_across = query(
        &store,
        "SELECT count(*) AS n FROM movements WHERE floor(t_enter_s / 86400) <> floor(t_exit_s / 86400)",
    );
    assert!(
        i64s(&movement_across, "n")[0] > 0,
        "a movement spans midnight"
    );

    let whole = derive_with(
        &mut store,
        &DeriveOptions {
            read_everything: true,
            ..DeriveOptions::default()
        },
    );
    assert_eq!(whole.partitions_derived.len(), 4);
    assert!(whole.input_rows > first.input_rows);
    assert_same(&partitioned, &snapshot(&store));
    assert_same(&snapshot(&store), &partitioned);
}

/// Modification time of every file under `dir/derived`.
fn derived_files(dir: &std::path::Path) -> BTreeMap<String, std::time::SystemTime> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.join("derived")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            } else {
                let rel = e.path().strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, e.metadata().unwrap().modified().unwrap());
            }
        }
    }
    out
}

#[test]
fn a_new_day_rederives_only_itself_and_the_day_before() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    let all = traffic(4, 12);
    let day3 = DAY0_S + 3.0 * 86_400.0 - 60.0;
    let (old, new): (Vec<ImportedTrack>, Vec<ImportedTrack>) =
        all.into_iter().partition(|t| t.points[0].t_s < day3);
    import(&mut store, &old, "days 0-2");
    derive_with(&mut store, &DeriveOptions::default());
    let before = derived_files(dir.path());
    let again = derive_with(&mut store, &DeriveOptions::default());
    assert!(again.up_to_date && again.partitions_derived.is_empty());
    assert_eq!(
        derived_files(dir.path()),
        before,
        "deriving again touches nothing"
    );

    import(&mut store, &new, "day 3");
    let added = derive_with(&mut store, &DeriveOptions::default());
    let dates: Vec<&str> = added
        .partitions_derived
        .iter()
        .map(|(_, d)| d.as_str())
        .collect();
    // The new traffic starts a minute before day 3 (2024-10-07): day 3, and day 2
    // whose margin reaches it; days before are not touched.
    assert_eq!(dates, ["2024-10-06", "2024-10-07"]);
    let after = derived_files(dir.path());
    for (path, modified) in &before {
        let untouched = ["2024-10-03", "2024-10-04", "2024-10-05"]
            .iter()
            .any(|d| path.contains(&format!("date={d}/")) || path.ends_with(&format!("/{d}.json")));
        if untouched && !path.contains("track_days") {
            assert_eq!(after.get(path), Some(modified), "{path} not rewritten");
        }
    }
    // Every file left is a manifest or a file one names: the re-derived day's
    // old files are gone.
    let partitions = crosswatch_store::derived_partitions(dir.path()).unwrap();
    for path in after.keys() {
        let named = partitions
            .iter()
            .any(|p| p.manifest_path() == *path || p.files.iter().any(|f| f.path == *path));
        assert!(named, "{path} is named by a manifest");
    }
}

#[test]
fn partitions_derived_at_once_write_the_same_files() {
    let tracks = traffic(3, 13);
    let files_of = |jobs: usize| {
        let dir = tempfile::tempdir().unwrap();
        let mut store = Store::open(dir.path()).unwrap();
        import(&mut store, &tracks, "three days");
        let report = derive_with(
            &mut store,
            &DeriveOptions {
                jobs,
                ..DeriveOptions::default()
            },
        );
        assert_eq!(report.partitions_derived.len(), 4);
        let mut files: Vec<(String, String, String)> =
            crosswatch_store::derived_partitions(dir.path())
                .unwrap()
                .into_iter()
                .flat_map(|p| p.files)
                // The file names carry the input fingerprint, which names the
                // segments, whose names carry each store's own writer id: the
                // partition folder and the content are compared.
                .map(|f| {
                    let folder = f.path.rsplit_once('/').unwrap().0.to_owned();
                    (f.view, folder, f.sha256)
                })
                .collect();
        files.sort();
        files
    };
    let one = files_of(1);
    assert_eq!(one.len(), 4 * crosswatch_query::views::VIEWS.len() + 4);
    assert_eq!(files_of(2), one, "two partitions at once: the same files");
}
