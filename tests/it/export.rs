//! Exported Parquet and the sealed segments are read unchanged by pyarrow and DuckDB.

use std::process::Command;

use crate::*;

pub fn python() -> String {
    std::env::var("CROSSWATCH_PYTHON").unwrap_or_else(|_| {
        panic!(
            "CROSSWATCH_PYTHON is not set: run the tests through scripts/test.sh, which creates \
             the Python venv with pyarrow and duckdb"
        )
    })
}

#[test]
fn exported_parquet_reads_in_pyarrow_and_duckdb() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    import_pets(&store, "0");
    ok(&crosswatch(&store, &["derive"]));
    let site = std::path::Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("examples/pets2009/site.toml");
    ok(&crosswatch(
        &store,
        &["derive", "--site", site.to_str().unwrap()],
    ));
    let out = dir.path().join("export");
    let listing = ok(&crosswatch(
        &store,
        &["export", "parquet", "--out", out.to_str().unwrap()],
    ));
    let mut expected = serde_json::Map::new();
    for line in listing.lines() {
        let mut parts = line.split_whitespace();
        let path = parts.next().unwrap();
        let rows: i64 = parts.next().unwrap().parse().unwrap();
        let name = std::path::Path::new(path)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        expected.insert(name, rows.into());
    }
    for name in [
        "positions",
        "speeds",
        "interactions",
        "pet",
        "risk",
        "risk_levels",
        "encounters",
        "occupancy_grid",
        "counts",
        "formula_sets",
        "movements",
        "tmc",
        "conflicts",
        "line_counts",
    ] {
        assert!(expected.contains_key(name), "{name} exported: {listing}");
    }
    assert!(
        expected["movements"].as_i64().unwrap() > 0,
        "the PETS walkers make movements: {listing}"
    );
    let script = r#"
import json, sys, pyarrow.parquet as pq, duckdb
out, segments, expected = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
for name, rows in expected.items():
    path = f"{out}/{name}.parquet"
    table = pq.read_table(path)
    assert table.num_rows == rows, (name, table.num_rows, rows)
    n = duckdb.sql(f"SELECT count(*) FROM read_parquet('{path}')").fetchall()[0][0]
    assert n == rows, (name, n, rows)
speeds = duckdb.sql(f"SELECT median(speed_mps) FROM read_parquet('{out}/speeds.parquet')").fetchall()[0][0]
assert 0.7 < speeds < 1.3, speeds
cols = pq.read_schema(f"{out}/interactions.parquet").names
for c in ["site", "object_a", "object_b", "t_s", "distance_m", "ttc_s", "ttcp_a_s", "ttcp_b_s", "pet_pred_s", "severity"]:
    assert c in cols, (c, cols)
# Every per-object row of the site views names its source track.
for name, cols in [("movements", ["source_track_id"]), ("conflicts", ["source_track_id_a", "source_track_id_b"])]:
    for c in cols:
        (total, named), = duckdb.sql(f"SELECT count(*), count({c}) FROM read_parquet('{out}/{name}.parquet')").fetchall()
        assert total > 0 and named == total, (name, c, total, named)
# The sealed segments as a Hive-partitioned dataset.
seg = duckdb.sql(
    f"SELECT site, date, count(*) FROM read_parquet('{segments}/**/*.parquet', hive_partitioning=true) GROUP BY ALL"
).fetchall()
assert [(s, str(d)) for s, d, _ in seg] == [("pets2009", "1970-01-01")], seg
assert seg[0][2] == expected["positions"], seg
print("ok")
"#;
    let run = Command::new(python())
        .arg("-c")
        .arg(script)
        .arg(&out)
        .arg(store.join("segments/table=trajectory_points"))
        .arg(serde_json::Value::Object(expected).to_string())
        .output()
        .expect("python runs");
    assert!(
        run.status.success() && String::from_utf8_lossy(&run.stdout).trim() == "ok",
        "python check failed:\n{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
}

/// A trajectory CSV whose track ids are strings (a prefix and a slash, a quoted comma
/// and quotes, leading zeros, non-ASCII): the ids are in `positions` and in every
/// per-object view, unchanged, and the exported Parquet joins back to the CSV on
/// them, row for row.
#[test]
fn string_track_ids_round_trip_through_the_views_and_the_export() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    // A pedestrian and a car head-on along y = 0, a cyclist beside them at y = 2, a
    // pedestrian crossing both paths at x = 5: 10 s at 10 Hz.
    let ids = ["north-ped/1", "Car \"7\", lane 2", "0042", "ü-日本"];
    let mut csv = String::from("track_id,class,t,x,y\n");
    for k in 0..=100 {
        let t = k as f64 * 0.1;
        let quoted = |id: &str| format!("\"{}\"", id.replace('"', "\"\""));
        csv += &format!(
            "{},pedestrian,{t:.1},{:.3},0\n",
            quoted(ids[0]),
            -10.0 + 1.4 * t
        );
        csv += &format!(
            "{},vehicle,{t:.1},{:.3},0\n",
            quoted(ids[1]),
            60.0 - 7.0 * t
        );
        csv += &format!(
            "{},cyclist,{t:.1},{:.3},2\n",
            quoted(ids[2]),
            -15.0 + 4.0 * t
        );
        csv += &format!(
            "{},pedestrian,{t:.1},5,{:.3}\n",
            quoted(ids[3]),
            -5.0 + 1.2 * t
        );
    }
    let csv_path = dir.path().join("tracks.csv");
    std::fs::write(&csv_path, &csv).unwrap();
    ok(&crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            csv_path.to_str().unwrap(),
            "--site",
            "strings",
            "--start",
            "2026-01-05T08:00:00Z",
        ],
    ));
    ok(&crosswatch(&store, &["derive"]));

    let strs = |sql: &str| -> Vec<String> {
        query_json(&store, sql)
            .iter()
            .map(|r| r["id"].as_str().unwrap_or("<null>").to_owned())
            .collect()
    };
    let mut expected: Vec<String> = ids.iter().map(|s| s.to_string()).collect();
    expected.sort();
    assert_eq!(
        strs("SELECT DISTINCT source_track_id AS id FROM positions ORDER BY id"),
        expected
    );
    for view in ["speeds", "risk"] {
        assert_eq!(
            strs(&format!(
                "SELECT DISTINCT source_track_id AS id FROM {view} ORDER BY id"
            )),
            expected,
            "{view}"
        );
    }
    // Each view's ids are those of its objects in `positions`, never NULL.
    let objects = "(SELECT DISTINCT run_key, object_id, source_track_id FROM positions)";
    let checks = [
        ("speeds", ""),
        ("risk", ""),
        ("interactions", "_a"),
        ("interactions", "_b"),
        ("pet", "_a"),
        ("pet", "_b"),
        ("encounters", "_a"),
        ("encounters", "_b"),
    ];
    for (view, s) in checks {
        let object = if s.is_empty() {
            "object_id".to_owned()
        } else {
            format!("object{s}")
        };
        let rows = query_json(
            &store,
            &format!(
                "SELECT count(*) AS n, count(v.source_track_id{s}) AS named, \
                        sum(CASE WHEN v.source_track_id{s} = o.source_track_id THEN 1 ELSE 0 END) AS agree \
                 FROM {view} v LEFT JOIN {objects} o \
                   ON o.run_key = v.run_key{s} AND o.object_id = v.{object}"
            ),
        );
        let (n, named, agree) = (&rows[0]["n"], &rows[0]["named"], &rows[0]["agree"]);
        assert!(n.as_i64().unwrap() > 0, "{view} has rows: {rows:?}");
        assert_eq!(
            (named, agree),
            (n, n),
            "{view}.source_track_id{s}: {rows:?}"
        );
    }
    // The head-on pair meets: their ids name the pair in interactions.
    let pair = query_json(
        &store,
        "SELECT DISTINCT source_track_id_a AS a, source_track_id_b AS b FROM interactions \
         WHERE ttc_s IS NOT NULL ORDER BY a, b",
    );
    assert!(
        pair.iter().any(|r| {
            let (a, b) = (r["a"].as_str().unwrap(), r["b"].as_str().unwrap());
            [a, b].contains(&ids[0]) && [a, b].contains(&ids[1])
        }),
        "{pair:?}"
    );

    // Export, then join the exported files back to the CSV on the ids.
    let out = dir.path().join("export");
    ok(&crosswatch(
        &store,
        &["export", "parquet", "--out", out.to_str().unwrap()],
    ));
    let script = r#"
import sys, duckdb
out, csv = sys.argv[1], sys.argv[2]
duckdb.sql(f"CREATE TABLE src AS SELECT * FROM read_csv('{csv}', header=true, quote='\"', escape='\"', types={{'track_id': 'VARCHAR'}})")
n_csv, = duckdb.sql("SELECT count(*) FROM src").fetchall()[0]
start = 1767600000.0  # 2026-01-05T08:00:00Z
for name in ["positions", "speeds"]:
    joined, = duckdb.sql(f"""
        SELECT count(*) FROM read_parquet('{out}/{name}.parquet') p JOIN src s
          ON p.source_track_id = s.track_id AND abs(p.t_s - ({start} + s.t)) < 1e-6
         AND abs(p.x_m - s.x) < 1e-9 AND abs(p.y_m - s.y) < 1e-9 AND p.class = s.class
    """).fetchall()[0]
    assert joined == n_csv, (name, joined, n_csv)
ids = sorted(r[0] for r in duckdb.sql("SELECT DISTINCT track_id FROM src").fetchall())
for name, col in [("risk", "source_track_id"), ("interactions", "source_track_id_a"), ("encounters", "source_track_id_b")]:
    unknown, = duckdb.sql(f"""
        SELECT count(*) FROM read_parquet('{out}/{name}.parquet') v
        WHERE v.{col} IS NULL OR v.{col} NOT IN (SELECT track_id FROM src)
    """).fetchall()[0]
    assert unknown == 0, (name, col, unknown)
print("ok")
"#;
    let run = Command::new(python())
        .arg("-c")
        .arg(script)
        .arg(&out)
        .arg(&csv_path)
        .output()
        .expect("python runs");
    assert!(
        run.status.success() && String::from_utf8_lossy(&run.stdout).trim() == "ok",
        "python check failed:\n{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
}
