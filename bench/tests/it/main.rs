//! `crosswatch-bench derive --quick` end to end: it runs, prints the ratios and keeps a JSON
//! record with every field. Timings are not asserted; consistency is.

use std::process::Command;

#[test]
fn quick_bench_writes_a_complete_record() {
    let python = std::env::var("CROSSWATCH_PYTHON").unwrap_or_else(|_| {
        panic!("CROSSWATCH_PYTHON is not set: run the tests through scripts/test.sh")
    });
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("results");
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_crosswatch-bench"));
    // The planner's cold query starts the product binary, built beside this one.
    let crosswatch = exe.with_file_name("crosswatch");
    assert!(
        crosswatch.is_file(),
        "{} is missing: build the workspace (`cargo nextest run --workspace`)",
        crosswatch.display()
    );
    let out = Command::new(exe)
        .args(["derive", "--quick", "--results"])
        .arg(&results)
        .arg("--python")
        .arg(&python)
        .arg("--crosswatch")
        .arg(&crosswatch)
        .current_dir(
            std::path::Path::new(
                &std::env::var_os("CARGO_MANIFEST_DIR")
                    .expect("cargo and nextest set CARGO_MANIFEST_DIR"),
            )
            .join(".."),
        )
        .output()
        .expect("the benchmark binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "bench failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for shown in [
        "log append / raw",
        "crosswatch / DuckDB",
        "cold, new process",
        "hot, same session",
        "risk",
    ] {
        assert!(
            stdout.contains(shown),
            "the table shows {shown:?}:\n{stdout}"
        );
    }
    let records: Vec<_> = std::fs::read_dir(&results).unwrap().collect();
    assert_eq!(records.len(), 1, "one JSON record per run");
    let path = records[0].as_ref().unwrap().path();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let number = |v: &serde_json::Value, key: &str| {
        v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} is a number in {}", path.display()))
    };
    for key in [
        "positions",
        "tracks",
        "log_append_events_per_s",
        "raw_sqlite_inserts_per_s",
        "log_append_vs_raw_ratio",
        "seal_rows_per_s",
        "derive_total_s",
        "derive_positions_per_s",
        "interaction_pairs_found",
        "brute_force_same_instant_pairs",
        "pairs_found_vs_brute_force",
        "instant_pairs_examined",
        "instant_pairs_examined_vs_brute_force",
        "unix_time_s",
        "cores",
        "peak_rss_mib",
    ] {
        number(&v, key);
    }
    assert_eq!(number(&v, "positions"), 100_000.0);
    let views: Vec<&str> = v["views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| {
            for key in ["rows", "seconds", "positions_per_s"] {
                number(x, key);
            }
            x["view"].as_str().unwrap()
        })
        .collect();
    assert_eq!(
        views,
        [
            "speeds",
            "interactions",
            "pet",
            "risk",
            "risk_levels",
            "encounters",
            "occupancy_grid",
            "counts"
        ]
    );
    // Every same-instant pair is examined (the weighted distance needs them all);
    // the interactions are a subset.
    assert_eq!(
        number(&v, "instant_pairs_examined"),
        number(&v, "brute_force_same_instant_pairs")
    );
    assert!(number(&v, "interaction_pairs_found") <= number(&v, "instant_pairs_examined"));
    assert_eq!(v["sizes"].as_array().unwrap().len(), 1);

    let planner = &v["planner"];
    for key in [
        "positions",
        "days",
        "segments",
        "result_rows",
        "cold_new_process_s",
        "cold_new_session_s",
        "hot_median_s",
    ] {
        number(planner, key);
    }
    assert_eq!(number(planner, "days"), 30.0);
    assert!(
        number(planner, "segments") >= 30.0,
        "a segment per day at least"
    );
    assert_eq!(planner["hot_s"].as_array().unwrap().len(), 5);

    let duck = &v["duckdb"];
    for key in [
        "threads",
        "positions",
        "rows",
        "crosswatch_speeds_pass_s",
        "datafusion_speeds_sql_s",
        "duckdb_speeds_sql_s",
        "crosswatch_vs_duckdb_time_ratio",
        "max_abs_speed_diff_mps",
    ] {
        number(duck, key);
    }
    assert_eq!(number(duck, "rows"), 100_000.0, "one speed per position");
    assert!(number(duck, "max_abs_speed_diff_mps") <= 1e-9);
    let ratio = number(duck, "crosswatch_speeds_pass_s") / number(duck, "duckdb_speeds_sql_s");
    assert!(
        (ratio - number(duck, "crosswatch_vs_duckdb_time_ratio")).abs() <= 1e-9 * ratio,
        "the ratio is derive's pass over DuckDB"
    );
}
