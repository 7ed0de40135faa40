//! Bad inputs give clear errors that name the file, the field and the problem.

use std::path::{Path, PathBuf};

use crosswatch_geometry::{
    CameraFile, CameraModel, Distortion, GeometryError, GroundMapper, Homography, Intrinsics,
    RansacOptions, TsaiModel, epipolar_line, read_opencv_extrinsics, read_opencv_intrinsics,
    triangulate_dlt,
};
use nalgebra::{Matrix3, Vector3};

use crate::common::{distance2, shared_data};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write temp file");
    path
}

/// The error message of a camera file, asserting it names the file and each `needle`.
fn camera_file_error(dir: &Path, text: &str, needles: &[&str]) -> String {
    let path = write(dir, "camera.toml", text);
    let message = match CameraFile::load(&path) {
        Ok(file) => panic!("expected an error, loaded {file:?}"),
        Err(e) => e.to_string(),
    };
    assert!(
        message.contains(&path.display().to_string()),
        "message does not name the file: {message}"
    );
    for needle in needles {
        assert!(
            message.contains(needle),
            "message lacks {needle:?}: {message}"
        );
    }
    message
}

const HEADER: &str = "id = \"c1\"\nsite = \"s\"\nwidth_px = 768\nheight_px = 576\n";

fn tsai_line() -> String {
    format!(
        "tsai = {:?}\n",
        shared_data("pets2009/View_001.xml").display().to_string()
    )
}

#[test]
fn camera_file_errors_name_the_file_and_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    // Missing field.
    camera_file_error(
        d,
        &format!(
            "id = \"c1\"\nsite = \"s\"\nheight_px = 576\n{}",
            tsai_line()
        ),
        &["width_px"],
    );
    // Zero frame size.
    camera_file_error(
        d,
        &format!(
            "id = \"c1\"\nsite = \"s\"\nwidth_px = 0\nheight_px = 576\n{}",
            tsai_line()
        ),
        &["width_px", "positive"],
    );
    // Negative frame size does not parse.
    camera_file_error(
        d,
        &format!(
            "id = \"c1\"\nsite = \"s\"\nwidth_px = -768\nheight_px = 576\n{}",
            tsai_line()
        ),
        &["width_px"],
    );
    // Non-invertible homography.
    camera_file_error(
        d,
        &format!("{HEADER}homography = [[1, 2, 3], [2, 4, 6], [0, 0, 1]]\n"),
        &["homography", "not invertible"],
    );
    // NaN in a homography (TOML allows nan).
    camera_file_error(
        d,
        &format!("{HEADER}homography = [[nan, 0, 0], [0, 1, 0], [0, 0, 1]]\n"),
        &["homography", "not finite"],
    );
    // A homography with a missing row.
    camera_file_error(
        d,
        &format!("{HEADER}homography = [[1, 0, 0], [0, 1, 0]]\n"),
        &["homography"],
    );
    // Missing Tsai file (relative path resolved against the TOML's folder).
    camera_file_error(
        d,
        &format!("{HEADER}tsai = \"no_such_view.xml\"\n"),
        &["tsai", "no_such_view.xml", "does not exist"],
    );
    // Mismatched Tsai file: the frame size disagrees.
    camera_file_error(
        d,
        &format!(
            "id = \"c1\"\nsite = \"s\"\nwidth_px = 720\nheight_px = 576\n{}",
            tsai_line()
        ),
        &["tsai", "768×576", "720×576"],
    );
    // No calibration, two calibrations.
    camera_file_error(d, HEADER, &["exactly one calibration", "none"]);
    camera_file_error(
        d,
        &format!(
            "{HEADER}{}homography = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n",
            tsai_line()
        ),
        &["exactly one calibration", "homography, tsai"],
    );
    // Typo in a key.
    camera_file_error(d, &format!("{HEADER}{}fsp = 7.0\n", tsai_line()), &["fsp"]);
    // Bad fps.
    camera_file_error(
        d,
        &format!("{HEADER}{}fps = 0.0\n", tsai_line()),
        &["fps", "positive"],
    );
    // Pinhole: NaN, missing rvec, non-positive focal length.
    let pinhole = "[pinhole]\nfx = 1000.0\nfy = 1000.0\ncx = 384.0\ncy = 288.0\nrvec = [1.8, 0.0, 0.0]\ntvec_m = [0.0, 0.0, 10.0]\n";
    camera_file_error(
        d,
        &format!("{HEADER}{}", pinhole.replace("cx = 384.0", "cx = nan")),
        &["pinhole.cx", "finite"],
    );
    camera_file_error(
        d,
        &format!(
            "{HEADER}{}",
            pinhole.replace("rvec = [1.8, 0.0, 0.0]\n", "")
        ),
        &["rvec"],
    );
    camera_file_error(
        d,
        &format!("{HEADER}{}", pinhole.replace("fy = 1000.0", "fy = -1.0")),
        &["pinhole.fy", "positive"],
    );
    // Not TOML at all.
    camera_file_error(d, "id = \n", &["invalid camera file"]);
    // A missing camera file names itself.
    let missing = d.join("absent.toml");
    let message = CameraFile::load(&missing)
        .expect_err("missing file")
        .to_string();
    assert!(
        message.contains("absent.toml") && message.contains("cannot read"),
        "{message}"
    );
}

/// A camera that sees the ground at no pixel is refused at load, naming the file and why:
/// a world with z down (the camera 10 m *below* a ground it looks away from, as a
/// left-handed export puts it), and a camera looking straight up.
#[test]
fn a_camera_whose_ground_is_behind_it_everywhere_is_refused_at_load() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let pinhole = |rvec: &str, tvec: &str| {
        format!(
            "{HEADER}[pinhole]\nfx = 800\nfy = 800\ncx = 384\ncy = 288\nrvec = {rvec}\ntvec_m = {tvec}\n"
        )
    };
    // Looking down 45° from 10 m: loads.
    let seen = write(
        d,
        "seen.toml",
        &pinhole(
            "[-2.356194490192345, 0.0, 0.0]",
            "[0.0, 0.0, 14.142135623730951]",
        ),
    );
    CameraFile::load(&seen).expect("a camera that sees the ground");
    // The same camera in a world whose z points down.
    camera_file_error(
        d,
        &pinhole(
            "[-2.356194490192345, 0.0, 0.0]",
            "[0.0, 0.0, -14.142135623730951]",
        ),
        &[
            "pinhole",
            "behind the camera at every pixel",
            "768×576",
            "z = -10.000 m",
            "left-handed",
        ],
    );
    // Looking straight up from 5 m.
    camera_file_error(
        d,
        &pinhole("[0.0, 0.0, 0.0]", "[0.0, 0.0, -5.0]"),
        &["behind the camera at every pixel", "z = 5.000 m"],
    );
}

#[test]
fn valid_camera_files_load() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    // Relative Tsai path.
    std::fs::copy(shared_data("pets2009/View_001.xml"), d.join("View_001.xml")).expect("copy");
    let file = CameraFile::load(write(
        d,
        "a.toml",
        &format!("{HEADER}tsai = \"View_001.xml\"\n"),
    ))
    .expect("tsai");
    assert_eq!(file.mapper.kind(), "tsai");
    assert_eq!(file.fps_override, None);
    // Homography.
    let file = CameraFile::load(write(
        d,
        "b.toml",
        &format!("{HEADER}homography = [[0.05, 0, -10], [0, 0.05, -5], [0, 0.0001, 1]]\n"),
    ))
    .expect("homography");
    let ground = file.mapper.pixel_to_ground([100.0, 200.0]).expect("apply");
    let back = file.mapper.ground_to_pixel(ground).expect("inverse");
    assert!(distance2(back, [100.0, 200.0]) < 1e-9);
    // Pinhole: a camera 10 m up looking down 45°.
    let file = CameraFile::load(write(
        d,
        "c.toml",
        &format!("{HEADER}[pinhole]\nfx = 800\nfy = 800\ncx = 384\ncy = 288\nk1 = -0.1\nrvec = [-2.356194490192345, 0.0, 0.0]\ntvec_m = [0.0, 0.0, 14.142135623730951]\n"),
    ))
    .expect("pinhole");
    let GroundMapper::Camera(camera) = &file.mapper else {
        panic!("not a pinhole")
    };
    let centre = camera.centre_in_world();
    assert!(centre[2] > 0.0, "camera above the ground: {centre:?}");
    let ground = file
        .mapper
        .pixel_to_ground([384.0, 288.0])
        .expect("principal point on the ground");
    let back = file.mapper.ground_to_pixel(ground).expect("back");
    assert!(distance2(back, [384.0, 288.0]) < 1e-9, "{back:?}");
}

#[test]
fn tsai_xml_errors_name_the_file_and_attribute() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = std::fs::read_to_string(shared_data("pets2009/View_001.xml")).expect("read");
    let cases = [
        (
            good.replace(" focal=\"5.5549183034e+00\"", ""),
            "Intrinsic@focal",
        ),
        (
            good.replace("kappa1=\"5.1113043639e-03\"", "kappa1=\"abc\""),
            "Intrinsic@kappa1",
        ),
        (
            good.replace("dpx=\"5.1273271277e-03\"", "dpx=\"NaN\""),
            "Geometry@dpx",
        ),
        (good.replace("sx=\"1.0937855397e+00\"", "sx=\"-1\""), "sx"),
        (good.replace("<Extrinsic", "<Other"), "<Extrinsic>"),
        ("<Camera><Geometry".to_string(), "not valid XML"),
        ("<opencv_storage/>".to_string(), "<Camera>"),
    ];
    for (text, needle) in cases {
        let path = write(dir.path(), "view.xml", &text);
        let message = TsaiModel::from_xml_file(&path)
            .expect_err(needle)
            .to_string();
        assert!(
            message.contains(&path.display().to_string()) && message.contains(needle),
            "{message}"
        );
    }
    let message = TsaiModel::from_xml_file(dir.path().join("absent.xml"))
        .expect_err("missing")
        .to_string();
    assert!(message.contains("absent.xml"), "{message}");
}

#[test]
fn opencv_xml_errors_name_the_file_and_node() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intrinsics = "<?xml version=\"1.0\"?><opencv_storage><camera_matrix type_id=\"opencv-matrix\"><rows>3</rows><cols>3</cols><dt>d</dt><data>1000 0 500 0 1000 400 0 0 1</data></camera_matrix><distortion_coefficients type_id=\"opencv-matrix\"><rows>5</rows><cols>1</cols><dt>d</dt><data>0 0 0 0 0</data></distortion_coefficients></opencv_storage>";
    let path = write(dir.path(), "intr.xml", intrinsics);
    let (k, d) = read_opencv_intrinsics(&path).expect("valid");
    assert_eq!((k.fx_px, k.cy_px, d), (1000.0, 400.0, Distortion::NONE));
    for (text, needle) in [
        (
            intrinsics.replace("0 0 1</data>", "0 0</data>"),
            "camera_matrix",
        ),
        (
            intrinsics
                .replace("<distortion_coefficients", "<x")
                .replace("</distortion_coefficients>", "</x>"),
            "distortion_coefficients",
        ),
        (
            intrinsics.replace("1000 0 500", "1000 0 nan"),
            "camera_matrix",
        ),
        (
            intrinsics.replace("1000 0 500 0 1000", "-5 0 500 0 1000"),
            "focal lengths must be positive",
        ),
    ] {
        let path = write(dir.path(), "intr.xml", &text);
        let message = read_opencv_intrinsics(&path).expect_err(needle).to_string();
        assert!(
            message.contains("intr.xml") && message.contains(needle),
            "{message}"
        );
    }
    let path = write(
        dir.path(),
        "extr.xml",
        "<opencv_storage><rvec>1 2</rvec><tvec>1 2 3</tvec></opencv_storage>",
    );
    let message = read_opencv_extrinsics(&path, 0.01)
        .expect_err("short rvec")
        .to_string();
    assert!(
        message.contains("extr.xml") && message.contains("rvec: expected 3 numbers"),
        "{message}"
    );
}

fn square_pixels() -> Vec<[f64; 2]> {
    vec![
        [0.0, 0.0],
        [100.0, 0.0],
        [100.0, 100.0],
        [0.0, 100.0],
        [50.0, 30.0],
    ]
}

#[test]
fn homography_rejects_bad_input() {
    let singular = Matrix3::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0);
    assert!(matches!(
        Homography::new(singular),
        Err(GeometryError::NotInvertible(_))
    ));
    let mut nan = Matrix3::identity();
    nan[(0, 1)] = f64::NAN;
    assert!(matches!(
        Homography::new(nan),
        Err(GeometryError::NonFinite(_))
    ));
    assert!(matches!(
        Homography::new(Matrix3::zeros()),
        Err(GeometryError::NotInvertible(_))
    ));

    let options = RansacOptions::default();
    let pixels = square_pixels();
    let world: Vec<[f64; 2]> = pixels.iter().map(|p| [p[0] * 0.1, p[1] * 0.1]).collect();
    let e = Homography::estimate(&pixels[..3], &world[..3], &options).expect_err("3 points");
    assert!(
        matches!(e, GeometryError::TooFewPoints { got: 3, need: 4 }),
        "{e}"
    );
    let e = Homography::estimate(&pixels, &world[..4], &options).expect_err("lengths");
    assert!(matches!(e, GeometryError::LengthMismatch { .. }), "{e}");
    let mut with_nan = world.clone();
    with_nan[2][1] = f64::NAN;
    let e = Homography::estimate(&pixels, &with_nan, &options).expect_err("nan");
    assert!(
        matches!(e, GeometryError::NonFinite(_)) && e.to_string().contains("correspondence 2"),
        "{e}"
    );
    // All collinear.
    let line: Vec<[f64; 2]> = (0..6)
        .map(|i| [i as f64 * 10.0, i as f64 * 5.0 + 3.0])
        .collect();
    let line_world: Vec<[f64; 2]> = (0..6).map(|i| [i as f64, i as f64 * 2.0]).collect();
    let e = Homography::estimate(&line, &line_world, &options).expect_err("collinear");
    assert!(e.to_string().contains("collinear"), "{e}");
    let e = Homography::fit_dlt(&line, &line_world).expect_err("collinear");
    assert!(e.to_string().contains("collinear"), "{e}");
    // Three of four collinear.
    let three = [[0.0, 0.0], [50.0, 0.0], [100.0, 0.0], [30.0, 80.0]];
    let three_world = [[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [3.0, 8.0]];
    let e = Homography::fit_dlt(&three, &three_world).expect_err("degenerate");
    assert!(matches!(e, GeometryError::Degenerate(_)), "{e}");
    // Coincident points.
    let same = [[5.0, 5.0]; 4];
    let e = Homography::fit_dlt(&same, &three_world).expect_err("coincident");
    assert!(e.to_string().contains("coincide"), "{e}");
    // A non-positive threshold.
    let bad = RansacOptions {
        threshold_m: f64::NAN,
        ..options
    };
    assert!(Homography::estimate(&pixels, &world, &bad).is_err());
    // A pixel on the horizon line of a perspective homography maps to infinity.
    let h =
        Homography::new(Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.01, 1.0)).expect("valid");
    assert!(matches!(
        h.apply([3.0, -100.0]),
        Err(GeometryError::ParallelToGround(_))
    ));
    assert!(matches!(
        h.apply([f64::NAN, 1.0]),
        Err(GeometryError::NonFinite(_))
    ));
}

fn looking_down_45_degrees() -> CameraModel {
    // Centre (0, −10, 10) m, looking along +y, 45° down.
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let rotation = Matrix3::new(1.0, 0.0, 0.0, 0.0, -s, -s, 0.0, s, -s);
    let centre = Vector3::new(0.0, -10.0, 10.0);
    CameraModel::new(
        Intrinsics::new(800.0, 800.0, 384.0, 288.0),
        Distortion::NONE,
        rotation,
        -(rotation * centre),
    )
    .expect("camera")
}

#[test]
fn camera_rejects_bad_input() {
    let camera = looking_down_45_degrees();
    let centre = camera.centre_in_world();
    assert!(
        distance2([centre[0], centre[1]], [0.0, -10.0]) < 1e-12 && (centre[2] - 10.0).abs() < 1e-12
    );
    // The principal ray hits the ground at (0, 0).
    let ground = camera.pixel_to_ground([384.0, 288.0]).expect("ground");
    assert!(distance2(ground, [0.0, 0.0]) < 1e-12, "{ground:?}");
    // The horizon is 800 px above the principal point; above it the ray goes up.
    let e = camera
        .pixel_to_ground([384.0, 0.0 - 1000.0])
        .expect_err("sky");
    assert!(e.to_string().contains("maps behind the camera"), "{e}");
    let e = camera
        .pixel_to_ground([384.0, 288.0 - 800.0])
        .expect_err("horizon");
    assert!(matches!(e, GeometryError::ParallelToGround(_)), "{e}");
    assert!(
        camera.project([0.0, -30.0, 0.0]).is_none(),
        "behind the camera"
    );
    assert!(matches!(
        camera.pixel_to_ground([f64::NAN, 0.0]),
        Err(GeometryError::NonFinite(_))
    ));
    // Not a rotation.
    let e = CameraModel::new(
        Intrinsics::new(800.0, 800.0, 0.0, 0.0),
        Distortion::NONE,
        Matrix3::identity() * 2.0,
        Vector3::zeros(),
    )
    .expect_err("scaled rotation");
    assert!(e.to_string().contains("rotation"), "{e}");
    let e = CameraModel::new(
        Intrinsics::new(0.0, 800.0, 0.0, 0.0),
        Distortion::NONE,
        Matrix3::identity(),
        Vector3::zeros(),
    )
    .expect_err("zero focal");
    assert!(e.to_string().contains("focal"), "{e}");
    // Identical cameras: parallel rays cannot be triangulated, and the epipole has no line.
    let f = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0); // epipole at the origin
    assert!(matches!(
        epipolar_line(&f, [0.0, 0.0]),
        Err(GeometryError::Degenerate(_))
    ));
    let e = triangulate_dlt(&camera, [300.0, 300.0], &camera, [300.0, 300.0]);
    assert!(e.is_err(), "{e:?}");
    // Wrong GroundMapper direction: a point behind the camera.
    let mapper = GroundMapper::Camera(camera);
    let e = mapper.ground_to_pixel([0.0, -40.0]).expect_err("behind");
    assert!(e.to_string().contains("maps behind the camera"), "{e}");
}
