//! The dataset as a shared, partitioned store: independent jobs writing into one
//! dataset at the same time. (The object-store write path is tested in the store
//! crate, `store/tests/it/dataset.rs`.)

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::export::python;
use crate::{crosswatch, ok, shared_data};

pub(crate) const HOURS: [&str; 3] = [
    "2009-03-31T12:00:00Z",
    "2009-03-31T13:00:00Z",
    "2009-03-31T14:00:00Z",
];

/// Checks every manifest-listed file (present, listed size, listed sha256), that no
/// Parquet file outside the manifests is read, and prints `rows sha256` of the union:
/// the hash of every row's content (ids local to a writer's log left out), sorted.
const DATASET_DIGEST: &str = r#"
import glob, hashlib, json, os, sys
import pyarrow.parquet as pq
root = sys.argv[1]
listed = {}
for m in sorted(glob.glob(f"{root}/_manifest/*.json")):
    doc = json.load(open(m))
    assert doc["format"] == 1, m
    for f in doc["files"]:
        path = os.path.join(root, f["path"])
        data = open(path, "rb").read()
        assert len(data) == f["bytes"], (path, len(data), f["bytes"])
        assert hashlib.sha256(data).hexdigest() == f["sha256"], path
        assert pq.read_metadata(path).num_rows == f["rows"], path
        parts = dict(p.split("=", 1) for p in f["path"].split("/")[:-1])
        assert parts == {"table": doc["table"], "site": f["site"], "date": f["date"], "camera": f["camera"]}, f
        listed[f["path"]] = doc["table"]
on_disk = {os.path.relpath(p, root) for p in glob.glob(f"{root}/table=*/**/*.parquet", recursive=True)}
assert on_disk == set(listed), ("unlisted or missing files", on_disk ^ set(listed))
rows = []
for rel, table in sorted(listed.items()):
    t = pq.read_table(os.path.join(root, rel)).to_pylist()
    date = rel.split("/")[2]
    for r in t:
        rows.append(json.dumps([table, date, r["site"], r["class"], r["run_key"], r["t_s"], r["x_m"], r["y_m"]]))
rows.sort()
print(len(rows), hashlib.sha256("\n".join(rows).encode()).hexdigest(), len(listed))
"#;

fn digest(dataset: &Path) -> (u64, String, u64) {
    let out = Command::new(python())
        .arg("-c")
        .arg(DATASET_DIGEST)
        .arg(dataset)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "dataset check failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut it = text.split_whitespace();
    (
        it.next().unwrap().parse().unwrap(),
        it.next().unwrap().to_owned(),
        it.next().unwrap().parse().unwrap(),
    )
}

pub(crate) fn csv_rows() -> u64 {
    let text = std::fs::read_to_string(shared_data("pets2009/s2l1_world_gt.csv")).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .count() as u64
}

/// The three hours' imports one after another into one store and its dataset folder.
pub(crate) fn import_hours_one_after_another(store: &Path, dataset: &Path) {
    for start in HOURS {
        ok(&crosswatch(
            store,
            &[
                "--dataset-url",
                dataset.to_str().unwrap(),
                "import",
                "trajectories",
                shared_data("pets2009/s2l1_world_gt.csv").to_str().unwrap(),
                "--site",
                "pets2009",
                "--start",
                start,
            ],
        ));
    }
}

pub(crate) fn job_file(dir: &Path, i: usize, dataset_url: &str) -> PathBuf {
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    let path = dir.join(format!("job-{i}.toml"));
    std::fs::write(
        &path,
        format!(
            "kind = \"import_trajectories\"\n\
             dataset_url = \"{dataset_url}\"\n\
             store = \"scratch/job-{i}\"\n\
             start = \"{}\"\n\
             inputs = [\"{}\"]\n\
             site = \"pets2009\"\n",
            HOURS[i],
            csv.display()
        ),
    )
    .unwrap();
    path
}

#[test]
fn three_concurrent_jobs_equal_sequential_imports() {
    let dir = tempfile::tempdir().unwrap();
    let parallel = dir.path().join("parallel");
    let url = format!("file://{}", parallel.display());

    // Three independent jobs, each with its own log, into one dataset at once.
    let jobs: Vec<PathBuf> = (0..3).map(|i| job_file(dir.path(), i, &url)).collect();
    let children: Vec<_> = jobs
        .iter()
        .map(|job| {
            Command::new(env!("CARGO_BIN_EXE_crosswatch"))
                .arg("job")
                .arg("run")
                .arg(job)
                .env_remove("CROSSWATCH_STORE")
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

    // The same three imports one after another into one store and its own dataset.
    let seq_store = dir.path().join("sequential");
    let seq_dataset = dir.path().join("sequential-dataset");
    import_hours_one_after_another(&seq_store, &seq_dataset);

    let (rows_p, hash_p, files_p) = digest(&parallel);
    let (rows_s, hash_s, files_s) = digest(&seq_dataset);
    assert_eq!(rows_p, 3 * csv_rows(), "no row lost or duplicated");
    assert_eq!((rows_p, &hash_p, files_p), (rows_s, &hash_s, files_s));
    assert_eq!(
        std::fs::read_dir(parallel.join("_manifest"))
            .unwrap()
            .count(),
        3,
        "one manifest per job"
    );

    // A reader with a log of its own sees the union.
    let reader = dir.path().join("reader");
    let out = ok(&crosswatch(
        &reader,
        &[
            "--dataset-url",
            &url,
            "query",
            "--format",
            "json",
            "SELECT count(*) AS n, count(DISTINCT \"date\") AS days, count(DISTINCT camera) AS cameras FROM trajectory_points",
        ],
    ));
    let v: serde_json::Value = serde_json::from_str(out.lines().next().unwrap()).unwrap();
    assert_eq!(v["n"], 3 * csv_rows());
    assert_eq!(
        (v["days"].as_u64(), v["cameras"].as_u64()),
        (Some(1), Some(1))
    );

    // Re-running a job adds nothing (its run is in its own log already).
    ok(&Command::new(env!("CARGO_BIN_EXE_crosswatch"))
        .args(["job", "run"])
        .arg(&jobs[0])
        .env_remove("CROSSWATCH_DATASET_URL")
        .output()
        .unwrap());
    assert_eq!(digest(&parallel), (rows_p, hash_p, files_p));
}

#[test]
fn a_bad_job_file_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("job.toml");
    std::fs::write(&job, "kind = \"import_trajectories\"\ndataset_url = \"ds\"\nstore = \"s\"\ninputs = [\"x.csv\"]\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_crosswatch"))
        .args(["job", "run"])
        .arg(&job)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("job.toml") && err.contains("site"),
        "{err}"
    );

    let out = crosswatch(
        &dir.path().join("s"),
        &["--dataset-url", "ftp://host/x", "query", "SELECT 1"],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("ftp://host/x") && err.contains("scheme"),
        "{err}"
    );
}
