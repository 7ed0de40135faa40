//! Import, idempotency, atomicity and derivation through the command line.

use crate::*;

#[test]
fn import_pets_trajectories_derive_and_query() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    let csv = csv.to_str().unwrap();
    let out = ok(&crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            csv,
            "--site",
            "pets2009",
            "--start",
            "2009-03-31T12:00:00Z",
        ],
    ));
    assert!(
        out.contains("imported") && out.contains("19 tracks"),
        "{out}"
    );
    let rows = std::fs::read_to_string(shared_data("pets2009/s2l1_world_gt.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;

    let again = ok(&crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            csv,
            "--site",
            "pets2009",
            "--start",
            "2009-03-31T12:00:00Z",
        ],
    ));
    assert!(again.contains("nothing added"), "{again}");
    let n = query_json(
        &store,
        "SELECT count(*) AS n, count(DISTINCT object_id) AS users FROM positions",
    );
    assert_eq!(n[0]["n"], rows as i64, "the second import added nothing");
    assert_eq!(n[0]["users"], 19);

    let derived = ok(&crosswatch(&store, &["derive"]));
    assert!(derived.contains("derived formula version 1"), "{derived}");
    let nothing = ok(&crosswatch(&store, &["derive"]));
    assert!(nothing.contains("nothing to do"), "{nothing}");

    // Real walking speeds: the median of pedestrians on the PETS ground truth is
    // about 1 m/s (the data README gives 0.97 m/s for step speeds).
    let med = query_json(
        &store,
        "SELECT median(speed_mps) AS m FROM speeds WHERE speed_mps IS NOT NULL",
    );
    let m = med[0]["m"].as_f64().unwrap();
    assert!((0.7..1.3).contains(&m), "median walking speed {m} m/s");
    // Counts are per 15 min in UTC from the given start.
    let counts = query_json(
        &store,
        "SELECT CAST(interval_start AS VARCHAR) AS i, users FROM counts ORDER BY i",
    );
    assert_eq!(counts[0]["i"], "2009-03-31T12:00:00");
    assert!(counts[0]["users"].as_i64().unwrap() >= 10);

    let v2 = ok(&crosswatch(
        &store,
        &["derive", "--set", "risk.theta_s=0.7"],
    ));
    assert!(
        v2.contains("derived formula version 2 (new formula set)"),
        "{v2}"
    );
    let versions = query_json(
        &store,
        "SELECT formula_version, avg(phi) AS phi FROM risk_all GROUP BY formula_version ORDER BY formula_version",
    );
    assert_eq!(versions.len(), 2);
    assert!(versions[1]["phi"].as_f64().unwrap() > versions[0]["phi"].as_f64().unwrap());
    let csv_out = ok(&crosswatch(
        &store,
        &[
            "query",
            "--format",
            "csv",
            "SELECT formula_version FROM formula_sets ORDER BY 1",
        ],
    ));
    assert_eq!(csv_out.trim(), "formula_version\n1\n2");
}

#[test]
fn a_malformed_file_is_rejected_with_its_line_and_commits_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let good = dir.path().join("good.csv");
    std::fs::write(
        &good,
        "track_id,class,t,x,y\n1,pedestrian,0,0,0\n1,pedestrian,0.5,0.5,0\n",
    )
    .unwrap();
    ok(&crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            good.to_str().unwrap(),
            "--site",
            "s",
        ],
    ));
    let cases = [
        (
            "missing.csv",
            "track_id,class,t,x\n1,pedestrian,0,0\n",
            "missing column \"y\"",
        ),
        (
            "nan.csv",
            "track_id,class,t,x,y\n7,vehicle,0,1,1\n7,vehicle,1,NaN,1\n",
            "bad/nan.csv:3: column \"x\"",
        ),
        (
            "class.csv",
            "track_id,class,t,x,y\n7,vehicle,0,1,1\n8,tram,0,1,1\n",
            "bad/class.csv:3: unknown class \"tram\"",
        ),
        (
            "back.csv",
            "track_id,class,t,x,y\n7,vehicle,1,1,1\n7,vehicle,0.5,1,1\n",
            "bad/back.csv:3: time goes backwards",
        ),
        (
            "text.csv",
            "track_id,class,t,x,y\n7,vehicle,zero,1,1\n",
            "bad/text.csv:2: column \"t\": \"zero\" is not a number",
        ),
    ];
    std::fs::create_dir_all(dir.path().join("bad")).unwrap();
    for (name, text, want) in cases {
        let path = dir.path().join("bad").join(name);
        std::fs::write(&path, text).unwrap();
        let out = crosswatch(
            &store,
            &[
                "import",
                "trajectories",
                path.to_str().unwrap(),
                "--site",
                "s",
            ],
        );
        assert!(!out.status.success(), "{name} must be rejected");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{name}: {err}");
    }
    let n = query_json(&store, "SELECT count(*) AS n FROM positions");
    assert_eq!(n[0]["n"], 2, "only the good file is in the log");
    let runs = query_json(&store, "SELECT count(DISTINCT run_id) AS n FROM positions");
    assert_eq!(runs[0]["n"], 1);
    let missing = crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            "/nonexistent/x.csv",
            "--site",
            "s",
        ],
    );
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/x.csv"));
}

#[test]
fn bad_requests_fail_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let cases: [(&[&str], &str); 4] = [
        (
            &["derive", "--set", "risk.theta_q=1"],
            "unknown formula parameter \"risk.theta_q\"",
        ),
        (&["derive", "--set", "speed.window_s"], "expected KEY=VALUE"),
        (&["query", "SELECT * FROM no_such_table"], "no_such_table"),
        (
            &["query", "--formula-version", "9", "SELECT 1"],
            "formula version 9 has not been derived",
        ),
    ];
    for (args, want) in cases {
        let out = crosswatch(&store, args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
    for sub in [
        &["--help"][..],
        &["import", "trajectories", "--help"],
        &["derive", "--help"],
        &["query", "--help"],
        &["export", "parquet", "--help"],
        &["job", "run", "--help"],
    ] {
        let out = ok(&crosswatch(&store, sub));
        assert!(out.contains("Usage"), "{sub:?}");
    }
}

#[test]
fn eval_mot_scores_a_prediction_against_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let gt = shared_data("pets2009/gt.txt");
    // The ground truth against itself is perfect.
    let out = ok(&crosswatch(
        dir.path(),
        &[
            "eval",
            "mot",
            "--gt",
            gt.to_str().unwrap(),
            "--pred",
            gt.to_str().unwrap(),
            "--json",
        ],
    ));
    let m: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(m["mota"], 1.0);
    assert_eq!(m["idf1"], 1.0);
    // Drop every other frame of the prediction: recall 1/2 with no false positives.
    let text = std::fs::read_to_string(&gt).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| l.split(',').next().unwrap().parse::<u32>().unwrap() % 2 == 0)
        .collect();
    let half = dir.path().join("half.txt");
    std::fs::write(&half, kept.join("\n")).unwrap();
    let out = ok(&crosswatch(
        dir.path(),
        &[
            "eval",
            "mot",
            "--gt",
            gt.to_str().unwrap(),
            "--pred",
            half.to_str().unwrap(),
            "--json",
        ],
    ));
    let m: serde_json::Value = serde_json::from_str(&out).unwrap();
    let expected_recall = kept.len() as f64 / text.lines().count() as f64;
    assert!((m["recall"].as_f64().unwrap() - expected_recall).abs() < 1e-12);
    assert_eq!(m["precision"], 1.0);
    let bad = dir.path().join("bad.txt");
    std::fs::write(&bad, "1,1,10,10,5\n").unwrap();
    let out = crosswatch(
        dir.path(),
        &[
            "eval",
            "mot",
            "--gt",
            gt.to_str().unwrap(),
            "--pred",
            bad.to_str().unwrap(),
        ],
    );
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("bad.txt:1"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn derive_with_a_site_file_adds_movements() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let site = dir.path().join("site.toml");
    std::fs::write(
        &site,
        "site = \"x\"\n\
         [[zones]]\nname = \"west leg\"\nkind = \"approach\"\napproach = \"W\"\npolygon = [[-60.0, -10.0], [-10.0, -10.0], [-10.0, 10.0], [-60.0, 10.0]]\n\
         [[zones]]\nname = \"east leg\"\nkind = \"approach\"\napproach = \"E\"\npolygon = [[10.0, -10.0], [60.0, -10.0], [60.0, 10.0], [10.0, 10.0]]\n\
         [[zones]]\nname = \"north leg\"\nkind = \"approach\"\napproach = \"N\"\npolygon = [[-10.0, 10.0], [10.0, 10.0], [10.0, 60.0], [-10.0, 60.0]]\n",
    )
    .unwrap();
    // A car west → east (through) and one west → north (a left turn in a y-up frame).
    let mut csv = String::from("track_id,class,t,x,y\n");
    for i in 0..=100 {
        let t = i as f64 * 0.1;
        csv += &format!("1,vehicle,{t},{},-3\n", -40.0 + 8.0 * t);
        let (x, y) = if t < 5.0 {
            (-40.0 + 8.0 * t, -3.0)
        } else {
            (0.0, -3.0 + 8.0 * (t - 5.0))
        };
        csv += &format!("2,vehicle,{t},{x},{y}\n");
    }
    let file = dir.path().join("tracks.csv");
    std::fs::write(&file, csv).unwrap();
    ok(&crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            file.to_str().unwrap(),
            "--site",
            "x",
        ],
    ));
    ok(&crosswatch(
        &store,
        &["derive", "--site", site.to_str().unwrap()],
    ));
    let m = query_json(
        &store,
        "SELECT object_id, movement, turn FROM movements ORDER BY object_id",
    );
    assert_eq!(m.len(), 2, "{m:?}");
    assert_eq!(
        (
            m[0]["movement"].as_str().unwrap(),
            m[0]["turn"].as_str().unwrap()
        ),
        ("W→E", "through")
    );
    assert_eq!(
        (
            m[1]["movement"].as_str().unwrap(),
            m[1]["turn"].as_str().unwrap()
        ),
        ("W→N", "left")
    );
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "site = \"x\"\n[[zones]]\nname = \"a\"\nkind = \"approach\"\npolygon = [[0.0, 0.0], [1.0, 1.0]]\n").unwrap();
    let out = crosswatch(&store, &["derive", "--site", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("bad.toml"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn query_only_reads() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    import_pets(&store, "0");
    let target = dir.path().join("written.parquet");
    let segments = store.join("segments");
    for sql in [
        format!(
            "COPY (SELECT * FROM trajectory_points) TO '{}'",
            target.display()
        ),
        format!(
            "COPY (SELECT 1 AS one) TO '{}/table=trajectory_points/x.parquet'",
            segments.display()
        ),
        "CREATE VIEW mine AS SELECT 1".to_owned(),
        format!(
            "CREATE EXTERNAL TABLE t STORED AS PARQUET LOCATION '{}'",
            segments.display()
        ),
        "SET datafusion.execution.batch_size = 1".to_owned(),
    ] {
        let out = crosswatch(&store, &["query", &sql]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("only queries run here"),
            "{sql}: {err}"
        );
    }
    assert!(!target.exists(), "COPY wrote {}", target.display());
    ok(&crosswatch(&store, &["check"]));
    // Reading still works, EXPLAIN included.
    let out = ok(&crosswatch(
        &store,
        &[
            "query",
            "--format",
            "csv",
            "SELECT count(*) AS n FROM trajectory_points",
        ],
    ));
    assert!(out.contains("4650"), "{out}");
    ok(&crosswatch(
        &store,
        &["query", "EXPLAIN SELECT * FROM positions"],
    ));
}

#[test]
fn absurd_times_are_refused_at_the_door_and_wedge_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let far = dir.path().join("far.csv");
    std::fs::write(
        &far,
        "track_id,class,t,x,y\n1,pedestrian,0,0,0\n1,pedestrian,1e24,1,1\n",
    )
    .unwrap();
    let early = dir.path().join("early.csv");
    std::fs::write(&early, "track_id,class,t,x,y\n1,pedestrian,-5,0,0\n").unwrap();
    for (args, want) in [
        (
            vec![
                "import",
                "trajectories",
                far.to_str().unwrap(),
                "--site",
                "s",
            ],
            "far.csv:3",
        ),
        (
            vec![
                "import",
                "trajectories",
                early.to_str().unwrap(),
                "--site",
                "s",
            ],
            "early.csv:2",
        ),
        (
            vec![
                "import",
                "trajectories",
                early.to_str().unwrap(),
                "--site",
                "s",
                "--start",
                "1e300",
            ],
            "--start \"1e300\"",
        ),
        (
            vec![
                "ingest",
                shared_data("video/vtest.avi").to_str().unwrap(),
                "--camera",
                "examples/pets2009/view001.toml",
                "--motion-only",
                "--start",
                "2200-01-01T00:00:00Z",
            ],
            "--start \"2200-01-01T00:00:00Z\"",
        ),
    ] {
        let out = crosswatch(&store, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(want) && err.contains("2200-01-01"),
            "{args:?}: {err}"
        );
    }
    // Nothing was logged: the store takes the next import and seals it (before, a
    // time of 1e24 s panicked inside the seal, and every later import failed).
    import_pets(&store, "0");
    ok(&crosswatch(&store, &["check"]));
}

/// Runs are listed by `crosswatch runs` and queryable as the `runs` table: two
/// imports of the PETS trajectories for two sites are two completed runs of 19
/// objects, and positions join to their run.
#[test]
fn runs_are_listed_and_are_a_table() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let empty = ok(&crosswatch(&store, &["runs", "--format", "json"]));
    assert_eq!(empty.trim(), "", "no runs yet");
    import_pets(&store, "2009-03-31T12:00:00Z");
    let csv = shared_data("pets2009/s2l1_world_gt.csv");
    ok(&crosswatch(
        &store,
        &[
            "import",
            "trajectories",
            csv.to_str().unwrap(),
            "--site",
            "elsewhere",
            "--start",
            "2009-04-01T12:00:00Z",
        ],
    ));
    let out = ok(&crosswatch(&store, &["runs", "--format", "json"]));
    let runs: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(runs.len(), 2, "{out}");
    for (run, site) in runs.iter().zip(["pets2009", "elsewhere"]) {
        assert_eq!(run["site"], site);
        assert_eq!(run["kind"], "import_trajectories");
        assert_eq!(run["objects"], 19);
        assert_eq!(run["frames"], 0);
        assert_eq!(run["status"], "completed");
        assert!(
            run["source_path"]
                .as_str()
                .unwrap()
                .ends_with("s2l1_world_gt.csv")
        );
        assert_eq!(run["content_sha256"].as_str().unwrap().len(), 64);
    }
    let per_run = query_json(
        &store,
        "SELECT r.site, count(DISTINCT p.object_id) AS users FROM positions p \
         JOIN runs r ON r.run_id = p.run_id GROUP BY r.site ORDER BY r.site",
    );
    assert_eq!(per_run.len(), 2, "{per_run:?}");
    assert!(per_run.iter().all(|r| r["users"] == 19), "{per_run:?}");
    let none = query_json(&store, "SELECT count(*) AS n FROM calibrations");
    assert_eq!(none[0]["n"], 0);
}
