//! Planner outputs through the command line, and the notebooks executed headless
//! against an export of real data (a failing cell fails the test).

use std::process::Command;

use crate::*;

#[test]
fn reports_geojson_and_notebooks_on_pets() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    import_pets(&store, "2009-03-31T12:00:00Z");
    ok(&crosswatch(&store, &["derive"]));
    ok(&crosswatch(
        &store,
        &["derive", "--set", "risk.theta_s=0.7"],
    ));

    let heat = dir.path().join("heat.png");
    let camera = std::path::Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("examples/pets2009/view001.toml");
    let video = shared_data("video/vtest.avi");
    let out = ok(&crosswatch(
        &store,
        &[
            "report",
            "heatmap",
            "--site",
            "pets2009",
            "--class",
            "pedestrian",
            "--over",
            camera.to_str().unwrap(),
            "--background",
            video.to_str().unwrap(),
            "--out",
            heat.to_str().unwrap(),
        ],
    ));
    assert!(out.contains("heat.png"), "{out}");
    assert_eq!(&std::fs::read(&heat).unwrap()[1..4], b"PNG");
    let tracks = dir.path().join("tracks.png");
    ok(&crosswatch(
        &store,
        &[
            "report",
            "trajectories",
            "--site",
            "pets2009",
            "--out",
            tracks.to_str().unwrap(),
        ],
    ));
    assert_eq!(&std::fs::read(&tracks).unwrap()[1..4], b"PNG");

    let summary = ok(&crosswatch(
        &store,
        &[
            "report",
            "summary",
            "--site",
            "pets2009",
            "--interval",
            "15m",
            "--format",
            "json",
        ],
    ));
    let summary: serde_json::Value = serde_json::from_str(&summary).unwrap();
    let users = query_json(
        &store,
        "SELECT sum(users) AS n FROM counts WHERE site = 'pets2009'",
    );
    assert!(
        summary.to_string().contains(&format!("{}", users[0]["n"])),
        "summary carries the counts"
    );
    let md = ok(&crosswatch(
        &store,
        &["report", "summary", "--site", "pets2009"],
    ));
    assert!(md.contains('|'), "{md}");

    let geo = dir.path().join("grid.geojson");
    ok(&crosswatch(
        &store,
        &[
            "export",
            "geojson",
            "--site",
            "pets2009",
            "--origin-lat-deg",
            "51.44",
            "--origin-lon-deg",
            "-0.94",
            "--bearing-deg",
            "0",
            "--out",
            geo.to_str().unwrap(),
        ],
    ));
    let g: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&geo).unwrap()).unwrap();
    let cells = query_json(
        &store,
        "SELECT count(DISTINCT (cell_x, cell_y)) AS n FROM occupancy_grid WHERE site = 'pets2009'",
    );
    assert_eq!(
        g["features"].as_array().unwrap().len() as i64,
        cells[0]["n"].as_i64().unwrap()
    );
    let first = &g["features"][0]["geometry"]["coordinates"][0];
    assert_eq!(first[0], first[4], "closed ring");
    assert!(
        (first[0][1].as_f64().unwrap() - 51.44).abs() < 0.01,
        "WGS84 latitude near the origin"
    );

    let export = dir.path().join("export");
    ok(&crosswatch(
        &store,
        &["export", "parquet", "--out", export.to_str().unwrap()],
    ));
    let python = std::env::var("CROSSWATCH_PYTHON")
        .expect("CROSSWATCH_PYTHON: run the tests through scripts/test.sh");
    let run = Command::new(python)
        .arg(
            std::path::Path::new(
                &std::env::var_os("CARGO_MANIFEST_DIR")
                    .expect("cargo and nextest set CARGO_MANIFEST_DIR"),
            )
            .join("notebooks/run_all.py"),
        )
        .env("CROSSWATCH_EXPORT", &export)
        .env("CROSSWATCH_FIGURES", dir.path().join("figures"))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "notebooks failed:\n{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
}
