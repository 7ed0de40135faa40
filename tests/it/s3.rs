//! The dataset on an S3-compatible object store: moto's S3 server (PyPI `moto[server]`,
//! installed by `scripts/setup.sh`) on 127.0.0.1, three independent jobs writing into
//! one bucket at once, and readers with logs of their own querying and deriving from it.

use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::dataset::{csv_rows, import_hours_one_after_another, job_file};
use crate::export::python;
use crate::{crosswatch, ok};

const BUCKET: &str = "crosswatch-test";

/// moto's server, stopped when dropped.
struct S3Server {
    child: Child,
    endpoint: String,
}

impl Drop for S3Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_s3() -> S3Server {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new(python())
        .args([
            "-m",
            "moto.server",
            "-H",
            "127.0.0.1",
            "-p",
            &port.to_string(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("moto's server starts (scripts/setup.sh installs moto[server])");
    let server = S3Server {
        child,
        endpoint: format!("http://127.0.0.1:{port}"),
    };
    let started = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "moto's server did not listen on port {port}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let made = Command::new(python())
        .arg("-c")
        .arg(format!(
            "import boto3; boto3.client('s3', endpoint_url='{}', aws_access_key_id='test', \
             aws_secret_access_key='test', region_name='us-east-1').create_bucket(Bucket='{BUCKET}')",
            server.endpoint
        ))
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "creating the bucket: {}",
        String::from_utf8_lossy(&made.stderr)
    );
    server
}

/// The settings object_store reads for an S3-compatible endpoint.
fn with_s3_env(command: &mut Command, s3: &S3Server) {
    command
        .env("AWS_ENDPOINT_URL", &s3.endpoint)
        .env("AWS_ALLOW_HTTP", "true")
        .env("AWS_ACCESS_KEY_ID", "test")
        .env("AWS_SECRET_ACCESS_KEY", "test")
        .env("AWS_REGION", "us-east-1")
        .env_remove("CROSSWATCH_STORE")
        .env_remove("CROSSWATCH_DATASET_URL");
}

fn crosswatch_s3(s3: &S3Server, store: &Path, args: &[&str]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_crosswatch"));
    command.arg("--store").arg(store).args(args);
    with_s3_env(&mut command, s3);
    command.output().expect("the crosswatch binary runs")
}

fn first_json(out: &str) -> serde_json::Value {
    serde_json::from_str(out.lines().next().expect("a row")).expect("one JSON object per line")
}

const SPEEDS_SUMMARY: &str = "SELECT count(*) AS n, count(speed_mps) AS with_speed, \
     round(sum(speed_mps), 6) AS total_mps FROM speeds";

#[test]
fn three_concurrent_jobs_write_one_s3_dataset_that_readers_query_and_derive() {
    let s3 = start_s3();
    let dir = tempfile::tempdir().unwrap();
    let url = format!("s3://{BUCKET}/city");

    // Three independent jobs, each with its own log, into one bucket at once.
    let jobs: Vec<_> = (0..3).map(|i| job_file(dir.path(), i, &url)).collect();
    let children: Vec<_> = jobs
        .iter()
        .map(|job| {
            let mut command = Command::new(env!("CARGO_BIN_EXE_crosswatch"));
            command.args(["job", "run"]).arg(job);
            with_s3_env(&mut command, &s3);
            command
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("crosswatch starts")
        })
        .collect();
    for child in children {
        ok(&child.wait_with_output().unwrap());
    }

    // A reader with a log of its own sees the union, and one day's partition alone.
    let reader = dir.path().join("reader");
    let all = first_json(&ok(&crosswatch_s3(
        &s3,
        &reader,
        &[
            "--dataset-url",
            &url,
            "query",
            "--format",
            "json",
            "SELECT count(*) AS n, count(DISTINCT run_key) AS runs FROM trajectory_points",
        ],
    )));
    assert_eq!(all["n"], 3 * csv_rows(), "no row lost or duplicated");
    assert_eq!(all["runs"], 3);

    // The same three imports into a local dataset, one after another.
    let local_store = dir.path().join("local");
    let local_dataset = dir.path().join("local-dataset");
    import_hours_one_after_another(&local_store, &local_dataset);

    // Deriving from the bucket gives what deriving from the local dataset gives.
    ok(&crosswatch_s3(
        &s3,
        &reader,
        &["--dataset-url", &url, "derive"],
    ));
    ok(&crosswatch(
        &local_store,
        &["--dataset-url", local_dataset.to_str().unwrap(), "derive"],
    ));
    let from_s3 = first_json(&ok(&crosswatch_s3(
        &s3,
        &reader,
        &[
            "--dataset-url",
            &url,
            "query",
            "--format",
            "json",
            SPEEDS_SUMMARY,
        ],
    )));
    let from_local = first_json(&ok(&crosswatch(
        &local_store,
        &[
            "--dataset-url",
            local_dataset.to_str().unwrap(),
            "query",
            "--format",
            "json",
            SPEEDS_SUMMARY,
        ],
    )));
    assert_eq!(from_s3["n"], 3 * csv_rows());
    assert!(from_s3["with_speed"].as_u64().unwrap() > 0);
    assert_eq!(from_s3, from_local);

    // The bucket's manifests and files check out (sizes and hashes).
    let check = ok(&crosswatch_s3(
        &s3,
        &reader,
        &["--dataset-url", &url, "check"],
    ));
    assert!(check.contains("consistent"), "{check}");
}

/// `crosswatch_s3` with the process crashed at its `k`-th durable step (`*@k`) and every
/// failpoint it reaches appended to `log`.
fn crosswatch_s3_env(s3: &S3Server, store: &Path, args: &[&str], env: &[(&str, String)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_crosswatch"));
    command.arg("--store").arg(store).args(args);
    with_s3_env(&mut command, s3);
    command
        .env_remove("CROSSWATCH_FAILPOINT")
        .env_remove("CROSSWATCH_FAILPOINT_LOG");
    for (k, v) in env {
        command.env(k, v);
    }
    command.output().expect("the crosswatch binary runs")
}

/// What a reader of an S3 dataset sees: `check` passes, every position once, and the
/// row count of the derived views.
fn observe_s3(s3: &S3Server, store: &Path, url: &str) -> Vec<String> {
    let check = ok(&crosswatch_s3(s3, store, &["--dataset-url", url, "check"]));
    assert!(check.contains("is consistent"), "{check}");
    let mut seen = Vec::new();
    for sql in [
        "SELECT object_id, t_s, x_m, y_m FROM trajectory_points ORDER BY object_id, t_s",
        "SELECT count(*) AS n, count(DISTINCT object_id) AS objects FROM speeds",
        "SELECT count(*) AS n FROM interactions",
    ] {
        let out = ok(&crosswatch_s3(
            s3,
            store,
            &["--dataset-url", url, "query", "--format", "csv", sql],
        ));
        seen.extend(out.lines().map(str::to_owned));
    }
    seen
}

/// The object-store steps of a seal — a segment's upload (`object.put`), a manifest's
/// create-if-absent PUT (`manifest.put`) — and the log's commits around them: a crash at
/// each durable step of an import into an S3 dataset, then the same import again and a
/// derive, gives the uninterrupted run's positions and views and a passing `check`.
#[test]
fn a_crash_at_every_failpoint_of_an_import_into_an_s3_dataset_recovers() {
    const {
        assert!(
            crosswatch_store::failpoint::ENABLED,
            "test builds compile the failpoints in"
        )
    };
    let s3 = start_s3();
    let dir = tempfile::tempdir().unwrap();
    let csv = crate::shared_data("pets2009/s2l1_world_gt.csv");
    let import = |url: &str| -> Vec<String> {
        [
            "--dataset-url",
            url,
            "import",
            "trajectories",
            csv.to_str().unwrap(),
            "--site",
            "pets2009",
            "--start",
            "0",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };

    let reference = dir.path().join("reference");
    let url = format!("s3://{BUCKET}/reference");
    let log = dir.path().join("failpoints.log");
    let args = import(&url);
    ok(&crosswatch_s3_env(
        &s3,
        &reference,
        &crate::concurrency::strs(&args),
        &[("CROSSWATCH_FAILPOINT_LOG", log.display().to_string())],
    ));
    let hits: Vec<String> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect();
    ok(&crosswatch_s3(
        &s3,
        &reference,
        &["--dataset-url", &url, "derive"],
    ));
    let expected = observe_s3(&s3, &reference, &url);
    assert!(expected.len() > 1000, "{} rows", expected.len());

    let mut fired = std::collections::BTreeSet::new();
    for k in 1..=hits.len() {
        let store = dir.path().join(format!("crash-{k}"));
        let url = format!("s3://{BUCKET}/crash-{k}");
        let args = import(&url);
        let out = crosswatch_s3_env(
            &s3,
            &store,
            &crate::concurrency::strs(&args),
            &[("CROSSWATCH_FAILPOINT", format!("*@{k}"))],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "survived failpoint #{k}: {err}");
        let name = err
            .lines()
            .find_map(|l| l.strip_prefix("failpoint "))
            .and_then(|l| l.split_once(' '))
            .map(|(name, _)| name.to_owned())
            .unwrap_or_else(|| panic!("no failpoint fired: {err}"));
        fired.insert(name.clone());
        ok(&crosswatch_s3(
            &s3,
            &store,
            &crate::concurrency::strs(&args),
        ));
        ok(&crosswatch_s3(
            &s3,
            &store,
            &["--dataset-url", &url, "derive"],
        ));
        assert_eq!(
            observe_s3(&s3, &store, &url),
            expected,
            "after a crash at failpoint #{k} ({name}): {err}"
        );
    }
    for name in [
        "object.put",
        "manifest.put",
        "commit.import",
        "commit.seal",
        "commit.publish",
    ] {
        assert!(fired.contains(name), "{name} never fired: {fired:?}");
    }
    eprintln!(
        "{} crashes, each recovered; failpoints fired: {fired:?}",
        hits.len()
    );
}
