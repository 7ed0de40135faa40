//! `crosswatch calibrate` on the shared chessboard images and on generated points.

use crate::*;

#[test]
fn chessboard_intrinsics_and_stereo_reproduce_the_reference() {
    let dir = tempfile::tempdir().unwrap();
    let board = shared_data("chessboard");
    let left = format!("{}/left*.jpg", board.display());
    let right = format!("{}/right*.jpg", board.display());
    let out = dir.path().join("left.toml");
    let j = ok(&crosswatch(
        dir.path(),
        &[
            "calibrate",
            "intrinsics",
            "--images",
            &left,
            "--pattern",
            "9x6",
            "--square-m",
            "0.025",
            "--fix-aspect",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ],
    ));
    let c: serde_json::Value = serde_json::from_str(&j).unwrap();
    let fx = c["camera"]["fx_px"].as_f64().unwrap();
    assert!((fx / 535.916 - 1.0).abs() < 1e-3, "fx {fx}");
    assert!((c["camera"]["cx_px"].as_f64().unwrap() - 342.283).abs() < 1.0);
    assert!((c["reprojection_rms_px"].as_f64().unwrap() - 0.393).abs() < 0.02);
    assert!(std::fs::read_to_string(&out).unwrap().contains("fx_px"));
    let pair = dir.path().join("pair.toml");
    let j = ok(&crosswatch(
        dir.path(),
        &[
            "calibrate",
            "stereo",
            "--left",
            &left,
            "--right",
            &right,
            "--square-m",
            "0.025",
            "--fix-aspect",
            "--left-intrinsics",
            out.to_str().unwrap(),
            "--out",
            pair.to_str().unwrap(),
            "--json",
        ],
    ));
    let s: serde_json::Value = serde_json::from_str(&j).unwrap();
    assert!(
        (s["baseline_m"].as_f64().unwrap() - 0.084).abs() < 0.084 * 0.05,
        "{s}"
    );
}

#[test]
fn homography_from_points_writes_a_camera_file_and_flags_outliers() {
    let dir = tempfile::tempdir().unwrap();
    // world = H·pixel for a known H; one gross outlier.
    let h = [
        [0.02, 0.001, -5.0],
        [0.0005, 0.03, -8.0],
        [0.00001, 0.0002, 1.0],
    ];
    let mut csv = String::from("u,v,x_m,y_m\n");
    for (k, (u, v)) in [
        (100.0, 100.0),
        (600.0, 120.0),
        (650.0, 500.0),
        (90.0, 480.0),
        (300.0, 300.0),
        (450.0, 200.0),
        (200.0, 400.0),
    ]
    .iter()
    .enumerate()
    {
        let w = h[2][0] * u + h[2][1] * v + h[2][2];
        let (mut x, y) = (
            (h[0][0] * u + h[0][1] * v + h[0][2]) / w,
            (h[1][0] * u + h[1][1] * v + h[1][2]) / w,
        );
        if k == 5 {
            x += 7.0;
        }
        csv += &format!("{u},{v},{x},{y}\n");
    }
    let points = dir.path().join("points.csv");
    std::fs::write(&points, csv).unwrap();
    let cam = dir.path().join("cam.toml");
    let j = ok(&crosswatch(
        dir.path(),
        &[
            "calibrate",
            "homography",
            "--points",
            points.to_str().unwrap(),
            "--site",
            "s",
            "--width-px",
            "768",
            "--height-px",
            "576",
            "--out",
            cam.to_str().unwrap(),
            "--json",
        ],
    ));
    let v: serde_json::Value = serde_json::from_str(&j).unwrap();
    let inliers: Vec<bool> = v["residuals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["inlier"].as_bool().unwrap())
        .collect();
    assert_eq!(inliers, [true, true, true, true, true, false, true]);
    for (k, r) in v["residuals"].as_array().unwrap().iter().enumerate() {
        if k != 5 {
            assert!(r["world_m"].as_f64().unwrap() < 1e-6, "{r}");
        }
    }
    assert!(
        std::fs::read_to_string(&cam)
            .unwrap()
            .contains("homography")
    );
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "u,v,x_m,y_m\n1,2,3,4\n1,2,x,4\n").unwrap();
    let out = crosswatch(
        dir.path(),
        &[
            "calibrate",
            "homography",
            "--points",
            bad.to_str().unwrap(),
            "--site",
            "s",
            "--width-px",
            "1",
            "--height-px",
            "1",
            "--out",
            cam.to_str().unwrap(),
        ],
    );
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("bad.csv:3"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
