//! The annotated video: a box drawn with a risk level has that level's colour in the
//! written video (read back through OpenCV), and undrawn pixels are untouched.

use std::collections::BTreeMap;
use std::path::Path;

use crosswatch_report::{AnnotatedBox, level_bgr, render_video};
use crosswatch_schema::RiskLevel;
use opencv::core::{Mat, MatTraitConst, Vec3b};
use opencv::prelude::VideoCaptureTrait;
use opencv::videoio::{self, VideoCapture};

fn vtest() -> std::path::PathBuf {
    let p = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../../shared/data/video/vtest.avi");
    assert!(
        p.is_file(),
        "{} is missing: the tests need the shared data folder",
        p.display()
    );
    p
}

fn frame(path: &Path, index: usize) -> Mat {
    let mut cap = VideoCapture::from_file(path.to_str().unwrap(), videoio::CAP_FFMPEG).unwrap();
    let mut m = Mat::default();
    for _ in 0..=index {
        assert!(cap.read(&mut m).unwrap());
    }
    m
}

fn px(m: &Mat, x: i32, y: i32) -> [f64; 3] {
    let v = m.at_2d::<Vec3b>(y, x).unwrap();
    [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])]
}

#[test]
fn boxes_take_their_risk_colour() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("annotated.avi");
    let mut boxes = BTreeMap::new();
    let b = |l: f64, level: RiskLevel| AnnotatedBox {
        left_px: l,
        top_px: 200.0,
        width_px: 60.0,
        height_px: 120.0,
        label: format!("1 {level}"),
        level: Some(level),
        highlight: true,
    };
    boxes.insert(
        3,
        vec![
            b(100.0, RiskLevel::High),
            b(300.0, RiskLevel::FatalInjury),
            b(500.0, RiskLevel::None),
        ],
    );
    let stats = render_video(&vtest(), &boxes, &out, Some(6)).unwrap();
    assert_eq!((stats.frames, stats.boxes), (6, 3));
    let written = frame(&out, 3);
    let original = frame(&vtest(), 3);
    for (left, level) in [
        (100, RiskLevel::High),
        (300, RiskLevel::FatalInjury),
        (500, RiskLevel::None),
    ] {
        let got = px(&written, left + 1, 260); // on the left edge, mid-height
        let want = level_bgr(Some(level));
        let err = got
            .iter()
            .zip(want)
            .map(|(g, w)| (g - w).abs())
            .fold(0.0, f64::max);
        assert!(err < 45.0, "{level}: pixel {got:?}, colour {want:?}");
    }
    // Away from any box the picture is the input's (within compression error).
    let (a, o) = (px(&written, 700, 40), px(&original, 700, 40));
    assert!(
        a.iter().zip(o).all(|(x, y)| (x - y).abs() < 30.0),
        "{a:?} vs {o:?}"
    );
    // Frames without boxes are drawn on too: none there.
    let clean = frame(&out, 0);
    let (c, o0) = (px(&clean, 101, 260), px(&frame(&vtest(), 0), 101, 260));
    assert!(c.iter().zip(o0).all(|(x, y)| (x - y).abs() < 30.0));
    assert!(
        render_video(Path::new("/nonexistent.avi"), &boxes, &out, None)
            .unwrap_err()
            .to_string()
            .contains("/nonexistent.avi")
    );
}

#[test]
fn a_still_is_exactly_its_frame_with_the_boxes_and_a_caption_band() {
    use crosswatch_report::{CAPTION_LINE_PX, annotated_frame_png};
    use opencv::imgcodecs;
    let boxes = vec![
        AnnotatedBox {
            left_px: 100.0,
            top_px: 200.0,
            width_px: 60.0,
            height_px: 120.0,
            label: "7 pedestrian".into(),
            level: Some(RiskLevel::High),
            highlight: true,
        },
        AnnotatedBox {
            left_px: 400.0,
            top_px: 150.0,
            width_px: 50.0,
            height_px: 100.0,
            label: "9 pedestrian".into(),
            level: None,
            highlight: false,
        },
    ];
    let caption = ["line one".to_owned(), "line two".to_owned()];
    for index in [0usize, 1, 437, 794] {
        let png = annotated_frame_png(&vtest(), index as u64, &boxes, &caption).unwrap();
        let still = imgcodecs::imdecode(
            &opencv::core::Vector::<u8>::from_slice(&png),
            imgcodecs::IMREAD_COLOR,
        )
        .unwrap();
        let original = frame(&vtest(), index);
        let band = 2 * CAPTION_LINE_PX + 8;
        assert_eq!(
            (still.cols(), still.rows()),
            (original.cols(), original.rows() + band)
        );
        // Away from the boxes and labels the still is the frame, pixel for pixel
        // (PNG is lossless): the seek landed on frame `index`, not a neighbour.
        for (x, y) in [(700, 40), (20, 500), (600, 550), (300, 20)] {
            assert_eq!(
                px(&still, x, y + band),
                px(&original, x, y),
                "frame {index} at ({x}, {y})"
            );
        }
        // The highlighted box is bold in its level's colour, the other thin and grey.
        for (x, y, want) in [
            (99, 260, level_bgr(Some(RiskLevel::High))),
            (101, 260, level_bgr(Some(RiskLevel::High))),
            (400, 200, level_bgr(None)),
        ] {
            let got = px(&still, x, y + band);
            assert!(
                got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1.0),
                "frame {index} ({x}, {y}): {got:?} vs {want:?}"
            );
        }
        assert_ne!(
            px(&still, 402, 200 + band),
            level_bgr(None),
            "the thin box is 1 px wide"
        );
        assert_ne!(
            px(&still, 97, 300 + band),
            level_bgr(Some(RiskLevel::High)),
            "the bold box is 4 px wide"
        );
        // The band is black but for the caption's text.
        assert_eq!(px(&still, still.cols() - 2, 2), [0.0, 0.0, 0.0]);
    }
    let err = annotated_frame_png(&vtest(), 10_000_000, &boxes, &caption)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("vtest.avi") && err.contains("frame 10000000"),
        "{err}"
    );
}
