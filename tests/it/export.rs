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
