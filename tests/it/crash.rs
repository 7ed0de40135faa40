//! Crashes at every durable step. Two sweeps, each ending every crash with the next
//! ordinary command and then asserting the invariants: the uninterrupted run's
//! positions, no frame or row twice, every view readable, `check` passing.
//!
//! - **Failpoints** (the store's `failpoint` module, compiled into test builds): a
//!   scenario of ingest (sealing every batch), calibration change, derive (which
//!   re-projects and seals) and export is run once with every failpoint logged; then
//!   for every command and every K, the command is crashed (abort) at its K-th
//!   durable step, run again, and the scenario finished.
//! - **Kernel** (strace's fault injection): the ingest is SIGKILLed on entry to its
//!   K-th fsync, fdatasync or rename — SQLite's own included — for every K.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::*;

const START: &str = "2009-03-31T12:00:00Z";

fn video() -> String {
    shared_data("video/vtest.avi").display().to_string()
}

/// A homography camera for the PETS view (a shifted one is a calibration change).
pub fn write_camera(dir: &Path, name: &str, x_offset_m: f64) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(
        &path,
        format!(
            "id = \"view001\"\nsite = \"pets-crash\"\nwidth_px = 768\nheight_px = 576\nfps = 7.0\n\
             homography = [[0.05, 0.0, {x_offset_m:?}], [0.0, -0.05, 28.8], [0.0, 0.0, 1.0]]\n"
        ),
    )
    .unwrap();
    path
}

pub fn ingest_args(camera: &Path, frames: u32, batch: u32) -> Vec<String> {
    [
        "ingest",
        &video(),
        "--camera",
        camera.to_str().unwrap(),
        "--motion-only",
        "--batch-frames",
        &batch.to_string(),
        "--seal-every-batches",
        "1",
        "--max-frames",
        &frames.to_string(),
        "--start",
        START,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn run(store: &Path, args: &[String], env: &[(&str, String)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_crosswatch"));
    cmd.arg("--store").arg(store).args(args);
    cmd.env_remove("CROSSWATCH_STORE")
        .env_remove("CROSSWATCH_FAILPOINT")
        .env_remove("CROSSWATCH_FAILPOINT_LOG");
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().expect("the crosswatch binary runs")
}

/// What a store looks like to a reader, compared between the crashed and the
/// uninterrupted runs: every position (all calibrations), the count of every view,
/// and the frames of the log (each exactly once).
#[derive(Debug, PartialEq)]
struct Observed {
    positions: Vec<serde_json::Value>,
    views: BTreeMap<String, i64>,
    frames: (i64, i64),
    export: BTreeMap<String, u64>,
}

fn observe(store: &Path, export_dir: Option<&Path>) -> Observed {
    let check = ok(&crosswatch(store, &["check"]));
    assert!(check.contains("is consistent"), "{check}");
    let positions = query_json(
        store,
        "SELECT object_id, calibration_id, t_s, x_m, y_m FROM world_points \
         ORDER BY object_id, calibration_id, t_s",
    );
    // Every derived view's row count, in one query.
    let derived: Vec<String> = crosswatch_store::derived_partitions(store)
        .unwrap()
        .iter()
        .flat_map(|p| p.files.iter().map(|f| f.view.clone()))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut views = BTreeMap::new();
    if !derived.is_empty() {
        let sql = derived
            .iter()
            .map(|v| format!("SELECT '{v}' AS view, count(*) AS n FROM {v}"))
            .collect::<Vec<_>>()
            .join(" UNION ALL ");
        for row in query_json(store, &sql) {
            views.insert(
                row["view"].as_str().unwrap().to_owned(),
                row["n"].as_i64().unwrap(),
            );
        }
    }
    let conn = rusqlite::Connection::open(store.join("log.sqlite")).unwrap();
    let frames = conn
        .query_row(
            "SELECT count(*), count(DISTINCT frame_index) FROM frames",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    let mut export = BTreeMap::new();
    if let Some(dir) = export_dir {
        for entry in glob::glob(&format!("{}/**/*.parquet", dir.display())).unwrap() {
            let path = entry.unwrap();
            let rows = parquet_rows(&path);
            export.insert(path.strip_prefix(dir).unwrap().display().to_string(), rows);
        }
        let tmp = glob::glob(&format!("{}/**/.*.tmp", dir.display()))
            .unwrap()
            .count();
        assert_eq!(tmp, 0, "no temporary file is left in the export");
    }
    Observed {
        positions,
        views,
        frames,
        export,
    }
}

fn parquet_rows(path: &Path) -> u64 {
    use parquet::file::reader::FileReader;
    let reader =
        parquet::file::reader::SerializedFileReader::new(std::fs::File::open(path).unwrap())
            .unwrap();
    reader.metadata().file_metadata().num_rows() as u64
}

pub fn copy_dir(from: &Path, to: &Path) {
    let status = Command::new("cp")
        .arg("-a")
        .arg(from)
        .arg(to)
        .status()
        .unwrap();
    assert!(status.success());
}

/// The failpoints each command of the scenario reaches, in order.
fn logged_failpoints(store: &Path, args: &[String], log: &Path) -> Vec<String> {
    let _ = std::fs::remove_file(log);
    ok(&run(
        store,
        args,
        &[("CROSSWATCH_FAILPOINT_LOG", log.display().to_string())],
    ));
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .map(str::to_owned)
        .collect()
}

#[test]
fn a_crash_at_every_failpoint_of_an_ingest_that_seals_every_batch_recovers() {
    failpoint_sweep(
        &[0, 1],
        &[
            "file.write",
            "file.fsync",
            "file.rename",
            "dir.fsync",
            "manifest.write",
            "manifest.fsync",
            "manifest.rename",
            "commit.seal",
            "commit.publish",
            "commit.batch",
            "commit.run",
            "commit.outcome",
            "commit.decode",
            "commit.calibration",
        ],
    );
}

#[test]
fn a_crash_at_every_failpoint_of_a_reprojecting_derive_and_an_export_recovers() {
    failpoint_sweep(
        &[2, 3],
        &[
            "file.write",
            "file.fsync",
            "file.rename",
            "dir.fsync",
            "manifest.write",
            "commit.seal",
            "commit.publish",
            "commit.reprojection",
            "commit.formula",
            "derived.publish",
        ],
    );
}

/// The scenario ingest → calibrate add → derive → export; the commands `crashed`
/// (indices) are crashed at each of their failpoints in turn, which must include
/// every one of `must_reach`.
fn failpoint_sweep(crashed: &[usize], must_reach: &[&str]) {
    const {
        assert!(
            crosswatch_store::failpoint::ENABLED,
            "test builds compile the failpoints in"
        )
    };
    let dir = tempfile::tempdir().unwrap();
    let first = write_camera(dir.path(), "h1.toml", 0.0);
    let corrected = write_camera(dir.path(), "h2.toml", 2.0);
    let export_name = "export";
    let scenario: Vec<Vec<String>> = vec![
        ingest_args(&first, 30, 10),
        vec![
            "calibrate".into(),
            "add".into(),
            "--camera".into(),
            corrected.display().to_string(),
        ],
        vec!["derive".into()],
        vec![
            "export".into(),
            "parquet".into(),
            "--out".into(),
            String::new(), // the store's sibling `export` folder, set per store
        ],
    ];
    let with_export = |store: &Path, args: &[String]| -> Vec<String> {
        let mut args = args.to_vec();
        if let Some(last) = args.last_mut()
            && last.is_empty()
        {
            *last = store.with_extension(export_name).display().to_string();
        }
        args
    };

    // The uninterrupted scenario, with every failpoint it reaches logged, and a copy
    // of the store before each command.
    let reference = dir.path().join("reference");
    let mut hits: Vec<Vec<String>> = Vec::new();
    let mut before: Vec<PathBuf> = Vec::new();
    for (i, args) in scenario.iter().enumerate() {
        let snapshot = dir.path().join(format!("before-{i}"));
        if reference.exists() {
            copy_dir(&reference, &snapshot);
        }
        before.push(snapshot);
        let log = dir.path().join(format!("failpoints-{i}.log"));
        hits.push(logged_failpoints(
            &reference,
            &with_export(&reference, args),
            &log,
        ));
    }
    let expected = observe(&reference, Some(&reference.with_extension(export_name)));
    assert!(expected.positions.len() > 100, "{expected:?}");
    assert!(expected.views.len() >= 3, "{:?}", expected.views);

    let mut fired_at: BTreeMap<String, usize> = BTreeMap::new();
    let mut crashes = 0;
    for (i, names) in hits.iter().enumerate() {
        if !crashed.contains(&i) {
            continue;
        }
        for k in 0..names.len() {
            let store = dir.path().join(format!("crash-{i}-{k}"));
            if before[i].exists() {
                copy_dir(&before[i], &store);
            }
            let args = with_export(&store, &scenario[i]);
            let out = run(
                &store,
                &args,
                &[("CROSSWATCH_FAILPOINT", format!("*@{}", k + 1))],
            );
            assert!(
                !out.status.success(),
                "command {i} ({:?}) survived its failpoint #{}",
                scenario[i][0],
                k + 1
            );
            // Derive writes its views on several threads: the K-th step of a crashed
            // run need not be the logged run's K-th; the one that fired is counted.
            let err = String::from_utf8_lossy(&out.stderr);
            let fired = err
                .lines()
                .find_map(|l| l.strip_prefix("failpoint "))
                .and_then(|l| l.split_once(' '))
                .map(|(fired, rest)| {
                    assert!(rest.starts_with(&format!("(#{})", k + 1)), "{err}");
                    fired.to_owned()
                })
                .unwrap_or_else(|| panic!("no failpoint fired: {err}"));
            *fired_at.entry(fired).or_default() += 1;
            crashes += 1;
            // The next ordinary command: the same one again, then the rest.
            for args in &scenario[i..] {
                ok(&run(&store, &with_export(&store, args), &[]));
            }
            let seen = observe(&store, Some(&store.with_extension(export_name)));
            assert_eq!(
                seen,
                expected,
                "after a crash at failpoint #{} of command {i} ({:?}): {err}",
                k + 1,
                scenario[i][0]
            );
            std::fs::remove_dir_all(&store).unwrap();
        }
    }
    for name in must_reach {
        assert!(
            fired_at.contains_key(*name),
            "{name} never fired: {fired_at:?}"
        );
    }
    eprintln!("{crashes} crashes, each recovered; failpoints fired: {fired_at:?}");
}

/// strace's `-e inject=…:signal=KILL:when=K` kills the process on entry to its K-th
/// call of the traced syscalls.
fn strace_kill(store: &Path, args: &[String], k: usize) -> Output {
    let syscalls = "fsync,fdatasync,rename,renameat,renameat2";
    Command::new("strace")
        .args(["-f", "-qq", "-o", "/dev/null", "-e"])
        .arg(format!("trace={syscalls}"))
        .arg("-e")
        .arg(format!("inject={syscalls}:signal=KILL:when={k}"))
        .arg(env!("CARGO_BIN_EXE_crosswatch"))
        .arg("--store")
        .arg(store)
        .args(args)
        .env_remove("CROSSWATCH_STORE")
        .output()
        .expect("strace runs (scripts/setup.sh installs it)")
}

fn count_syscalls(store: &Path, args: &[String], log: &Path) -> usize {
    let out = Command::new("strace")
        .args(["-f", "-qq", "-o"])
        .arg(log)
        .args(["-e", "trace=fsync,fdatasync,rename,renameat,renameat2"])
        .arg(env!("CARGO_BIN_EXE_crosswatch"))
        .arg("--store")
        .arg(store)
        .args(args)
        .env_remove("CROSSWATCH_STORE")
        .output()
        .expect("strace runs (scripts/setup.sh installs it)");
    ok(&out);
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .filter(|l| !l.contains("resumed>"))
        .count()
}

/// The acceptance sweep of the store issue: for K = 1 … all, SIGKILL on entry to the
/// K-th fsync/fdatasync/rename of an ingest that seals after every batch, then the
/// same command again, gives the uninterrupted run. Split in two halves (odd and even
/// K) so that the test runner runs them on both cores.
fn kill_at_every_fsync_and_rename(parity: usize) {
    let dir = tempfile::tempdir().unwrap();
    let camera = write_camera(dir.path(), "h1.toml", 0.0);
    let args = ingest_args(&camera, 120, 20);
    let reference = dir.path().join("reference");
    let total = count_syscalls(&reference, &args, &dir.path().join("strace.log"));
    ok(&run(&reference, &["derive".to_string()], &[]));
    let expected = observe(&reference, None);
    assert_eq!(expected.frames, (120, 120));
    assert!(total > 30, "{total} fsyncs and renames");
    let mut killed = 0;
    for k in (1..=total).filter(|k| k % 2 == parity) {
        let store = dir.path().join(format!("killed-{k}"));
        let out = strace_kill(&store, &args, k);
        if out.status.success() {
            // The K-th call happened to be one a run no longer makes (timing of
            // SQLite's checkpoints): the run finished; still check it.
        } else {
            killed += 1;
        }
        ok(&run(&store, &args, &[]));
        ok(&run(&store, &["derive".to_string()], &[]));
        let seen = observe(&store, None);
        assert_eq!(
            seen, expected,
            "after a SIGKILL on entry to fsync/rename #{k} of {total}"
        );
        std::fs::remove_dir_all(&store).unwrap();
    }
    // strace counts calls per thread: a K beyond every thread's own count kills
    // nothing (the run completes, and is checked all the same).
    let attempts = (1..=total).filter(|k| k % 2 == parity).count();
    assert!(
        killed * 4 >= attempts * 3,
        "only {killed} of {attempts} attempts were killed: the sweep misses most steps"
    );
    eprintln!("{killed} kills (parity {parity}) of {total} fsyncs and renames, each recovered");
}

#[test]
fn a_sigkill_at_every_odd_fsync_or_rename_of_a_sealing_ingest_recovers() {
    kill_at_every_fsync_and_rename(1);
}

#[test]
fn a_sigkill_at_every_even_fsync_or_rename_of_a_sealing_ingest_recovers() {
    kill_at_every_fsync_and_rename(0);
}

/// An ingest killed part-way, the camera recalibrated (`calibrate add`, and the
/// camera file corrected), then resumed: the same run continues — no frame twice —
/// its later batches mapped with the new calibration, and the next derive re-projects
/// its earlier ones, so every position is the uninterrupted run's under the new one.
#[test]
fn a_run_resumed_after_a_calibration_change_continues_and_is_re_projected_whole() {
    let dir = tempfile::tempdir().unwrap();
    let first = write_camera(dir.path(), "h1.toml", 0.0);
    let corrected = write_camera(dir.path(), "h2.toml", 2.0);
    let add = |store: &Path| {
        ok(&crosswatch(
            store,
            &["calibrate", "add", "--camera", corrected.to_str().unwrap()],
        ))
    };
    let reference = dir.path().join("reference");
    ok(&run(&reference, &ingest_args(&first, 30, 10), &[]));
    add(&reference);
    ok(&crosswatch(&reference, &["derive"]));

    let store = dir.path().join("resumed");
    let killed = run(
        &store,
        &ingest_args(&first, 30, 10),
        &[("CROSSWATCH_FAILPOINT", "commit.batch@2".into())],
    );
    assert!(!killed.status.success(), "killed at its second batch");
    add(&store);
    let resumed = ok(&run(&store, &ingest_args(&corrected, 30, 10), &[]));
    assert!(
        resumed.contains("resum") || resumed.contains("run 1"),
        "{resumed}"
    );
    let derived = ok(&crosswatch(&store, &["derive"]));
    assert!(derived.contains("re-projected run 1"), "{derived}");

    let runs = query_json(
        &store,
        "SELECT count(*) AS n FROM (SELECT DISTINCT run_key FROM world_points)",
    );
    assert_eq!(runs[0]["n"], 1, "one run");
    assert_eq!(observe(&store, None).frames, (30, 30), "each frame once");
    for sql in [
        "SELECT object_id, t_s, x_m, y_m FROM world_points WHERE calibration_id = 2 ORDER BY object_id, t_s",
        "SELECT object_id, t_s, x_m, y_m FROM positions ORDER BY object_id, t_s",
    ] {
        let want = query_json(&reference, sql);
        assert!(want.len() > 20, "{sql}: {} rows", want.len());
        assert_eq!(query_json(&store, sql), want, "{sql}");
    }
}

/// Kill -9 during a partitioned derive: a store of four days whose users cross
/// midnight, SIGKILL on entry to the K-th fsync/rename of `derive` (K sampled over
/// all of them). Right after the kill the store is consistent (`check`: every file a
/// manifest names is there whole, so no partial partition is visible), and the next
/// derive gives exactly the uninterrupted run's views.
#[test]
fn a_sigkill_during_a_partitioned_derive_leaves_no_partial_partition() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base");
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    for day in ["2009-03-30", "2009-03-31", "2009-04-01"] {
        ok(&crosswatch(
            &base,
            &[
                "import",
                "trajectories",
                csv.to_str().unwrap(),
                "--site",
                "pets2009",
                "--start",
                &format!("{day}T23:58:30Z"),
            ],
        ));
    }
    let derive = vec!["derive".to_string()];
    let reference = dir.path().join("reference");
    copy_dir(&base, &reference);
    let log = dir.path().join("strace.log");
    let total = count_syscalls(&reference, &derive, &log);
    let expected = observe(&reference, None);
    let formula_views =
        crosswatch_query::views::view_names(crosswatch_query::views::ViewKind::Formula);
    assert_eq!(
        expected.views.len(),
        formula_views.len() + 1,
        "the formula views and the day index: {expected:?}"
    );
    assert!(total > 40, "{total} fsyncs and renames");
    // strace's `when=K` counts each thread's own calls, and derive writes on several
    // threads: K runs up to the busiest thread's count.
    let mut per_thread: BTreeMap<String, usize> = BTreeMap::new();
    for line in std::fs::read_to_string(&log).unwrap().lines() {
        if !line.contains("resumed>") {
            let pid = line
                .split_whitespace()
                .next()
                .unwrap_or_default()
                .to_owned();
            *per_thread.entry(pid).or_default() += 1;
        }
    }
    let busiest = per_thread.values().copied().max().unwrap_or(0);
    let mut killed = 0;
    let step = (busiest / 12).max(1);
    for k in (1..=busiest).step_by(step) {
        let store = dir.path().join(format!("killed-{k}"));
        copy_dir(&base, &store);
        if !strace_kill(&store, &derive, k).status.success() {
            killed += 1;
        }
        let check = ok(&crosswatch(&store, &["check"]));
        assert!(
            check.contains("is consistent"),
            "after a kill at #{k}: {check}"
        );
        ok(&run(&store, &derive, &[]));
        assert_eq!(
            observe(&store, None),
            expected,
            "after a SIGKILL on entry to fsync/rename #{k} of {total} of derive"
        );
        std::fs::remove_dir_all(&store).unwrap();
    }
    assert!(
        killed >= 8,
        "only {killed} kills (busiest thread: {busiest} calls)"
    );
    eprintln!(
        "{killed} kills of a partitioned derive ({total} fsyncs and renames), each recovered"
    );
}
