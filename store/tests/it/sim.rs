//! A seeded, deterministic simulation of the store's life, in the spirit of
//! TigerBeetle's VOPR and FoundationDB's simulation tests: two stores (two jobs)
//! append, seal into one shared dataset, crash at random durable steps (the store's
//! failpoints, as errors: the store is dropped there as a killed process would leave
//! it), reopen, recover and repair, in an order drawn from the seed. After every step:
//!
//! - `check` finds no problem in either store;
//! - a reader of the dataset (the manifests, the files they name) sees every sealed
//!   row exactly once and no row that is not sealed;
//! - at the end, after a last seal, it sees every row either log holds.
//!
//! `CROSSWATCH_SIM_SEEDS=N` runs seeds 0..N (default 200; `docs/store.md` has the
//! longer run), `CROSSWATCH_SIM_SEED=S` one seed (to replay a failure).

use std::collections::BTreeMap;
use std::path::Path;

use crosswatch_schema::{GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind};
use crosswatch_store::failpoint::{self, Action};
use crosswatch_store::{Dataset, Store, StoreError};

/// xorshift64*: the whole schedule follows from the seed.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// The failpoints these operations reach (`*`: whichever comes).
const REACHED: [&str; 12] = [
    "*",
    "file.write",
    "file.fsync",
    "file.rename",
    "dir.fsync",
    "manifest.write",
    "manifest.fsync",
    "manifest.rename",
    "commit.seal",
    "commit.publish",
    "stray.remove",
    "commit.import",
];

const SITES: [&str; 3] = ["north", "south", "east"];

fn import(rng: &mut Rng, serial: u64) -> (NewRun, Vec<ImportedTrack>) {
    let site = SITES[rng.below(SITES.len() as u64) as usize];
    // Some imports repeat an earlier input (same run key: nothing added; in the other
    // store, the same run sealed twice into the dataset).
    let content = format!("input-{}", serial % 7);
    let day = rng.below(3) as f64;
    let tracks = (0..1 + rng.below(3))
        .map(|i| ImportedTrack {
            source_track_id: format!("{i}"),
            class: RoadUserClass::Pedestrian,
            points: (0..1 + rng.below(40))
                .map(|k| GroundSample {
                    t_s: 1.2e9 + day * 86_400.0 + k as f64 * 0.1 + (serial % 7) as f64,
                    x_m: k as f64,
                    y_m: i as f64,
                })
                .collect(),
        })
        .collect();
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: site.into(),
        camera: None,
        source_path: format!("{content}.csv"),
        content_sha256: format!("{content}-{site}"),
        params_json: "{}".into(),
        software_version: "sim".into(),
    };
    (run, tracks)
}

fn open(dir: &Path, dataset: &Path) -> Result<Store, StoreError> {
    let mut store = Store::open(dir)?;
    store.set_dataset(Dataset::local(dataset)?);
    store.recover()?;
    Ok(store)
}

/// What a reader of the dataset sees of `trajectory_points`: rows per run key (by
/// the first 16 hex digits, as file names carry them), every named file's row
/// count checked against the file.
fn visible_by_run(dataset: &Path) -> BTreeMap<String, u64> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let ds = Dataset::local(dataset).unwrap();
    let mut rows = BTreeMap::new();
    for f in ds.listed_segments("trajectory_points").unwrap() {
        let reader =
            SerializedFileReader::new(std::fs::File::open(dataset.join(&f.path)).unwrap()).unwrap();
        assert_eq!(
            reader.metadata().file_metadata().num_rows() as u64,
            f.rows,
            "{}",
            f.path
        );
        *rows.entry(f.run_key[..16].to_owned()).or_default() += f.rows;
    }
    rows
}

/// Rows each store has sealed, per run key prefix.
fn sealed_by_run(store: &Store) -> BTreeMap<String, u64> {
    let mut rows = BTreeMap::new();
    for s in store.segments("trajectory_points").unwrap() {
        let name = s.path.rsplit('/').next().unwrap();
        let key = name["part-".len().."part-".len() + 16].to_owned();
        *rows.entry(key).or_default() += s.rows;
    }
    rows
}

/// Opens each store (recovering a crashed one, as any next command does), checks
/// it, and asserts what a reader sees: of each run, the sealed rows of the store that
/// sealed the most of it — every sealed row once, nothing unsealed.
fn assert_consistent(dirs: &[std::path::PathBuf; 2], dataset: &Path, at: &str) {
    let mut expected: BTreeMap<String, u64> = BTreeMap::new();
    for (i, dir) in dirs.iter().enumerate() {
        let store = open(dir, dataset).unwrap();
        let report = store.check().unwrap();
        assert!(report.problems.is_empty(), "{at}: store {i}: {report:?}");
        for (run, rows) in sealed_by_run(&store) {
            let best = expected.entry(run).or_default();
            *best = (*best).max(rows);
        }
    }
    expected.retain(|_, rows| *rows > 0);
    assert_eq!(
        visible_by_run(dataset),
        expected,
        "{at}: what a reader sees"
    );
}

fn simulate(seed: u64, fired: &mut BTreeMap<&'static str, usize>) {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = tmp.path().join("dataset");
    let dirs = [tmp.path().join("a"), tmp.path().join("b")];
    let mut rng = Rng::new(seed);
    let mut stores: [Option<Store>; 2] = [None, None];
    let mut serial = 0u64;
    let mut crashes = 0;
    let steps = 12 + rng.below(12);
    for step in 0..steps {
        let who = rng.below(2) as usize;
        if stores[who].is_none() {
            match open(&dirs[who], &dataset) {
                Ok(s) => stores[who] = Some(s),
                Err(StoreError::Injected { failpoint }) => {
                    *fired.entry(failpoint).or_default() += 1;
                    crashes += 1;
                    continue;
                }
                Err(e) => panic!("seed {seed} step {step}: reopening store {who}: {e}"),
            }
        }
        // Arm a crash at a random durable step of this operation, now and then.
        if rng.below(2) == 0 {
            let name = REACHED[rng.below(REACHED.len() as u64) as usize];
            failpoint::arm(Some((name, 1 + rng.below(4), Action::Error)));
        }
        let store = stores[who].as_mut().unwrap();
        let op = rng.below(10);
        let result = match op {
            0..=4 => {
                serial += 1;
                let (run, tracks) = import(&mut rng, serial);
                store.append_trajectory_import(&run, &tracks).map(|_| ())
            }
            5..=7 => store.seal().map(|_| ()),
            8 => store.repair().map(|_| ()),
            _ => {
                // A clean shutdown and reopen.
                stores[who] = None;
                Ok(())
            }
        };
        failpoint::arm(None);
        match result {
            Ok(()) => {}
            Err(StoreError::Injected { failpoint }) => {
                *fired.entry(failpoint).or_default() += 1;
                // The process dies here: nothing of the store object survives.
                stores[who] = None;
                crashes += 1;
            }
            Err(e) => panic!("seed {seed} step {step} (op {op}, store {who}): {e}"),
        }
        let at = format!("seed {seed} step {step} (op {op}, store {who})");
        // A live store object holds no lock between operations: checking through a
        // second connection is what a concurrent reader does.
        assert_consistent(&dirs, &dataset, &at);
    }
    // The end: every store reopened (recovering) and sealed; a reader sees all.
    for (i, dir) in dirs.iter().enumerate() {
        stores[i] = None;
        let mut s = open(dir, &dataset).unwrap();
        s.seal().unwrap();
        let report = s.check().unwrap();
        assert!(report.problems.is_empty(), "seed {seed}: end: {report:?}");
        assert!(report.strays.is_empty(), "seed {seed}: end: {report:?}");
        assert_eq!(
            sealed_by_run(&s).values().sum::<u64>(),
            s.count_rows("trajectory_points").unwrap(),
            "seed {seed}: store {i} sealed everything"
        );
    }
    assert_consistent(
        &dirs,
        &dataset,
        &format!("seed {seed}: end ({crashes} crashes)"),
    );
}

#[test]
fn a_seeded_schedule_of_appends_seals_crashes_and_repairs_never_loses_or_doubles_a_row() {
    const { assert!(failpoint::ENABLED, "test builds compile the failpoints in") };
    let mut fired = BTreeMap::new();
    if let Ok(seed) = std::env::var("CROSSWATCH_SIM_SEED") {
        simulate(
            seed.parse().expect("CROSSWATCH_SIM_SEED is a number"),
            &mut fired,
        );
        eprintln!("crashes at: {fired:?}");
        return;
    }
    let seeds: u64 = std::env::var("CROSSWATCH_SIM_SEEDS")
        .ok()
        .map(|s| s.parse().expect("CROSSWATCH_SIM_SEEDS is a number"))
        .unwrap_or(200);
    let t0 = std::time::Instant::now();
    for seed in 0..seeds {
        simulate(seed, &mut fired);
    }
    eprintln!(
        "{seeds} seeds in {:.1} s; crashes at: {fired:?}",
        t0.elapsed().as_secs_f64()
    );
    // The schedules reach the steps whose crashes need recovering: a seal killed
    // before its commit (strays), between commit and manifest (a pending manifest).
    if seeds >= 200 {
        for name in [
            "file.rename",
            "commit.seal",
            "manifest.write",
            "commit.publish",
        ] {
            assert!(fired.contains_key(name), "no crash at {name}: {fired:?}");
        }
    }
}
