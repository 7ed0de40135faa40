//! Apache Spark (PySpark, local mode) reads the same dataset: the `speeds` and
//! `counts` views' SQL, as crosswatch prints it, gives the same rows in Spark as in
//! crosswatch's DataFusion, and both engines read only the partition a query for one
//! site and day needs.

use std::path::Path;
use std::process::Command;

use crate::export::python;
use crate::{crosswatch, ok, shared_data};

/// args: dataset root, positions SQL, speeds SQL, counts SQL, crosswatch's speeds and
/// counts (JSON lines). Prints one JSON object: rows compared, and the pruned scan.
const SPARK_COMPARE: &str = r#"
import glob, json, os, sys
from pyspark.sql import SparkSession
root, positions_sql, speeds_sql, counts_sql, cw_speeds, cw_counts = sys.argv[1:7]
spark = (SparkSession.builder.master("local[2]").appName("crosswatch-compare")
         .config("spark.ui.enabled", "false")
         .config("spark.sql.session.timeZone", "UTC")
         .config("spark.sql.adaptive.enabled", "false")
         .config("spark.sql.shuffle.partitions", "4")
         .config("spark.sql.sources.partitionColumnTypeInference.enabled", "false")
         .getOrCreate())
spark.sparkContext.setLogLevel("ERROR")

# Only files a manifest names; Hive partitions below table=… (basePath).
listed = {}
for m in sorted(glob.glob(f"{root}/_manifest/*.json")):
    doc = json.load(open(m))
    for f in doc["files"]:
        listed.setdefault(doc["table"], []).append(os.path.join(root, f["path"]))
empty = {
    "trajectory_points": "point_id BIGINT, run_id BIGINT, site STRING, object_id BIGINT, class STRING, t_s DOUBLE, x_m DOUBLE, y_m DOUBLE, run_key STRING, source_track_id STRING, date STRING, camera STRING",
    "world_points": "world_point_id BIGINT, run_id BIGINT, site STRING, object_id BIGINT, class STRING, t_s DOUBLE, x_m DOUBLE, y_m DOUBLE, sigma DOUBLE, cameras STRING, calibration_id BIGINT, run_key STRING, source_track_id STRING, date STRING, camera STRING",
}
for table, schema in empty.items():
    files = listed.get(table, [])
    if files:
        df = spark.read.option("basePath", f"{root}/table={table}").parquet(*files)
    else:
        df = spark.createDataFrame([], schema)
    df.createOrReplaceTempView(table)

# The one dialect difference: Spark's views over temporary tables are temporary, and
# DataFusion's to_timestamp_millis is Spark's timestamp_millis.
# `positions` leaves out camera runs that a fused run stands for. That list lives in the
# log, not the dataset; this dataset holds imports only, so it is empty here.
spark.sql("CREATE OR REPLACE TEMPORARY VIEW fused_camera_runs AS SELECT CAST('' AS STRING) AS run_key WHERE 1 = 0")
spark.sql(positions_sql.replace("CREATE VIEW", "CREATE TEMPORARY VIEW", 1))

def close(a, b):
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, float) or isinstance(b, float):
        return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))
    return a == b

def compare(name, sql, path, key, cols):
    spark_rows = sorted((r.asDict() for r in spark.sql(sql).collect()), key=key)
    cw_rows = sorted((json.loads(l) for l in open(path) if l.strip()), key=key)
    assert len(spark_rows) == len(cw_rows), (name, len(spark_rows), len(cw_rows))
    for s, c in zip(spark_rows, cw_rows):
        for col in cols:
            assert close(s[col], c.get(col)), (name, col, s, c)
    return len(spark_rows)

speeds = compare("speeds", speeds_sql, cw_speeds,
                 lambda r: (r["site"], r["object_id"], r["t_s"]),
                 ["site", "object_id", "class", "t_s", "x_m", "y_m", "vx_mps", "vy_mps", "speed_mps", "formula_version"])
counts = compare("counts", counts_sql.replace("to_timestamp_millis(", "timestamp_millis("), cw_counts,
                 lambda r: (r["site"], r["class"], r["interval_start_s"]),
                 ["site", "class", "interval_start_s", "interval_s", "users", "observations", "formula_version"])

q = spark.sql("SELECT count(*) AS n FROM trajectory_points WHERE site = 'pets2009' AND date = '2009-03-31'")
n = q.collect()[0][0]
plan = q._jdf.queryExecution().executedPlan()
scan = plan.collectLeaves().apply(0)
print(json.dumps({
    "speeds_rows": speeds, "counts_rows": counts, "pruned_rows": n,
    "files_read": scan.metrics().apply("numFiles").value(),
    "files_listed": len(listed["trajectory_points"]),
    "plan": plan.toString(),
}))
spark.stop()
"#;

/// Runs a PySpark script with `args` and returns the JSON object it prints last;
/// the script failing fails the test with its stderr.
fn spark_report(script: &str, args: &[std::ffi::OsString]) -> serde_json::Value {
    let out = Command::new(python())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "the Spark script failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(
        stdout
            .lines()
            .rfind(|l| l.starts_with('{'))
            .expect("the script prints its report"),
    )
    .unwrap()
}

fn import(store: &Path, site: &str, start: &str) {
    ok(&crosswatch(
        store,
        &[
            "import",
            "trajectories",
            shared_data("pets2009/s2l1_world_gt.csv").to_str().unwrap(),
            "--site",
            site,
            "--start",
            start,
        ],
    ));
}

#[test]
fn spark_reads_the_dataset_and_agrees_with_datafusion() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    // Three partitions: two days of one site, one day of another.
    import(&store, "pets2009", "2009-03-31T12:00:00Z");
    import(&store, "pets2009", "2009-04-01T12:00:00Z");
    import(&store, "pets2009b", "2009-04-01T12:00:00Z");
    ok(&crosswatch(&store, &["derive"]));

    let sql = |view: &str| ok(&crosswatch(&store, &["sql", view])).trim().to_owned();
    let save = |name: &str, query: &str| {
        let path = dir.path().join(name);
        std::fs::write(
            &path,
            ok(&crosswatch(&store, &["query", "--format", "json", query])),
        )
        .unwrap();
        path
    };
    let cw_speeds = save("speeds.json", "SELECT * FROM speeds");
    let cw_counts = save(
        "counts.json",
        "SELECT site, class, interval_start_s, interval_s, users, observations, formula_version FROM counts",
    );

    let report = spark_report(
        SPARK_COMPARE,
        &[
            store.join("segments").into_os_string(),
            sql("positions").into(),
            sql("speeds").into(),
            sql("counts").into(),
            cw_speeds.into_os_string(),
            cw_counts.clone().into_os_string(),
        ],
    );
    let csv_rows = std::fs::read_to_string(shared_data("pets2009/s2l1_world_gt.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .count() as u64;
    assert_eq!(report["speeds_rows"].as_u64(), Some(3 * csv_rows));
    // One 15-minute interval per imported clip and class: every row of crosswatch's.
    let cw_count_rows = std::fs::read_to_string(&cw_counts)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .count() as u64;
    assert!(cw_count_rows >= 3, "{cw_count_rows}");
    assert_eq!(report["counts_rows"].as_u64(), Some(cw_count_rows));

    // Spark: the partition filters prune to the one file of that site and day.
    let plan = report["plan"].as_str().unwrap();
    assert_eq!(report["pruned_rows"].as_u64(), Some(csv_rows));
    assert_eq!(report["files_listed"].as_u64(), Some(3));
    assert_eq!(report["files_read"].as_u64(), Some(1), "{plan}");
    let filters = plan
        .split("PartitionFilters: [")
        .nth(1)
        .expect("Spark pushes partition filters")
        .split(']')
        .next()
        .unwrap();
    assert!(
        filters.contains("= pets2009)") && filters.contains("= 2009-03-31)"),
        "{filters}"
    );

    // DataFusion: the scan lists only that partition's file, and reads its rows only.
    let explain = ok(&crosswatch(
        &store,
        &[
            "query",
            "--format",
            "csv",
            "EXPLAIN ANALYZE SELECT count(*) FROM trajectory_points WHERE site = 'pets2009' AND date = '2009-03-31'",
        ],
    ));
    let scan = explain
        .lines()
        .find(|l| l.contains("DataSourceExec"))
        .unwrap_or_else(|| panic!("{explain}"));
    assert!(
        scan.contains("1 group")
            && scan.contains("site=pets2009/date=2009-03-31/")
            && !scan.contains("date=2009-04-01")
            && !scan.contains("site=pets2009b")
            && scan.contains("files_opened=1,"),
        "{scan}"
    );
    let n = ok(&crosswatch(
        &store,
        &[
            "query",
            "--format",
            "csv",
            "SELECT count(*) AS n FROM trajectory_points WHERE site = 'pets2009' AND \"date\" = '2009-03-31'",
        ],
    ));
    assert_eq!(n.lines().nth(1), Some(csv_rows.to_string().as_str()), "{n}");
}

/// args: the crosswatch binary, the store, the partition keys. Runs one
/// `crosswatch derive --partition KEY` per key on two executor processes (Spark's
/// local-cluster mode) and prints which process ran each.
const SPARK_TASKS: &str = r#"
import json, os, subprocess, sys
from pyspark.sql import SparkSession
crosswatch, store, keys = sys.argv[1], sys.argv[2], sys.argv[3:]
spark = (SparkSession.builder.master("local-cluster[2,1,1024]").appName("crosswatch-derive")
         .config("spark.ui.enabled", "false")
         .config("spark.task.maxFailures", "1")
         .getOrCreate())
spark.sparkContext.setLogLevel("ERROR")

def task(partition_keys):
    for key in partition_keys:
        subprocess.run([crosswatch, "--store", store, "derive", "--partition", key],
                       check=True, stdout=subprocess.DEVNULL)
        yield (key, os.getpid())

ran = spark.sparkContext.parallelize(keys, len(keys)).mapPartitions(task).collect()
print(json.dumps({"ran": sorted(ran), "executor_processes": len({pid for _, pid in ran})}))
spark.stop()
"#;

/// One derived file: (view, path, sha256).
type DerivedFile = (String, String, String);

/// The files of every derived partition, by manifest path.
fn derived_files(store: &Path) -> Vec<(String, Vec<DerivedFile>)> {
    let mut out: Vec<_> = crosswatch_store::derived_partitions(store)
        .unwrap()
        .into_iter()
        .map(|p| {
            let files = p
                .files
                .iter()
                .map(|f| (f.view.clone(), f.path.clone(), f.sha256.clone()))
                .collect();
            (p.manifest_path(), files)
        })
        .collect();
    out.sort();
    out
}

#[test]
fn spark_runs_the_partition_tasks_and_writes_the_local_runs_files() {
    let dir = tempfile::tempdir().unwrap();
    let local = dir.path().join("local");
    // Three clips, each starting 90 s before a midnight: four days, every one with
    // users crossing into the next.
    for day in ["2009-03-30", "2009-03-31", "2009-04-01"] {
        import(&local, "pets2009", &format!("{day}T23:58:30Z"));
    }
    let plan = ok(&crosswatch(&local, &["derive", "--plan"]));
    let keys: Vec<&str> = plan.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(
        keys,
        [
            "pets2009:2009-03-30",
            "pets2009:2009-03-31",
            "pets2009:2009-04-01",
            "pets2009:2009-04-02"
        ],
        "{plan}"
    );
    let spark = dir.path().join("spark");
    crate::crash::copy_dir(&local, &spark);
    ok(&crosswatch(&local, &["derive"]));

    let mut args: Vec<std::ffi::OsString> = vec![
        env!("CARGO_BIN_EXE_crosswatch").into(),
        spark.clone().into_os_string(),
    ];
    args.extend(keys.iter().map(|k| k.into()));
    let report = spark_report(SPARK_TASKS, &args);
    assert_eq!(report["ran"].as_array().unwrap().len(), 4, "{report}");
    assert_eq!(report["executor_processes"].as_u64(), Some(2), "{report}");
    // The same files, byte for byte, and nothing left to derive.
    let files = derived_files(&local);
    assert_eq!(files.len(), 4 + 4, "4 partitions and 4 days of the index");
    assert_eq!(derived_files(&spark), files);
    let again = ok(&crosswatch(&spark, &["derive"]));
    assert!(again.contains("already derived"), "{again}");
}
