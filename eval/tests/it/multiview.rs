//! The multi-view bench's PETS case: without noise or calibration error the eight real
//! placements see the S2.L1 trajectories as perfect boxes, so fusion must do at least as
//! well as the best camera, place road users within a quarter metre, and make one fused
//! object of each person; with a detector's noise and calibrations off by 3–15 px, fusion
//! must still beat the best camera (the bench's target, on one seed).

use crosswatch_eval::multiview::{ProjectedCase, TrueViews, TruthPoint, person_box, run_projected};
use crosswatch_eval::noise::BoxNoise;
use crosswatch_fusion::{FusionCamera, FusionParams, TrackerParams};
use crosswatch_geometry::TsaiModel;

use crate::shared_data;

fn cameras() -> Vec<FusionCamera> {
    (1..=8)
        .map(|view| {
            let tsai =
                TsaiModel::from_xml_file(shared_data(&format!("pets2009/View_{view:03}.xml")))
                    .expect("Tsai XML");
            FusionCamera {
                camera_id: format!("view{view:03}"),
                model: tsai.camera_model().clone(),
                image_size_px: [tsai.width_px, tsai.height_px],
            }
        })
        .collect()
}

/// The first `frames` frames of `s2l1_world_gt.csv` (7 fps).
fn truth(frames: u32) -> Vec<TruthPoint> {
    let text = std::fs::read_to_string(shared_data("pets2009/s2l1_world_gt.csv")).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .enumerate()
                .filter(|(i, _)| *i != 1)
                .map(|(_, v)| v.trim().parse().unwrap())
                .collect();
            TruthPoint {
                frame: (f[1] * 7.0).round() as u32,
                id: f[0] as i64,
                ground_m: [f[2], f[3]],
            }
        })
        .filter(|p| p.frame < frames)
        .collect()
}

fn perfect() -> BoxNoise {
    BoxNoise {
        miss_rate_by_visibility: [1.0, 0.0, 0.0, 0.0],
        boxes_by_visibility: [0; 4],
        centre_offset: [0.0, 0.0],
        bottom_offset: [0.0, 0.0],
        log_height_ratio: [0.0, 0.0],
        log_width_ratio: [0.0, 0.0],
        merge_rate: 0.0,
        false_tracks_per_frame: 0.0,
        false_track_frames: 1.0,
        false_box_height_ratio: 1.0,
        id_change_rate: 0.0,
        frames: 0,
    }
}

#[test]
fn a_person_box_stands_on_its_ground_point() {
    let camera = &cameras()[0];
    // gt.txt frame 1, id 9: s2l1_world_gt.csv (−4.2125, −7.4321), box 499.2 157.7 31.0 75.2.
    let ([left, top, width, height], depth_m) =
        person_box(&camera.model, [-4.2125, -7.4321]).expect("in front");
    let bottom = top + height;
    assert!((left + 0.5 * width - 514.7).abs() < 6.0, "{left} {width}");
    assert!((bottom - 232.9).abs() < 8.0, "{bottom}");
    assert!((height - 75.2).abs() < 12.0, "{height}");
    assert!(depth_m > 5.0 && depth_m < 60.0, "{depth_m}");
}

#[test]
fn eight_pets_views_without_noise_fuse_at_least_as_well_as_the_best() {
    let cameras = cameras();
    let truth = truth(150);
    let noise = perfect();
    let report = run_projected(&ProjectedCase {
        cameras: &cameras,
        views: TrueViews::Cylinders,
        calibration_error_px: &[0.0; 8],
        truth: &truth,
        fps: 7.0,
        noise: &noise,
        seed: 1,
        fusion: FusionParams::default(),
        tracker: TrackerParams::default(),
    })
    .unwrap();
    for c in &report.cameras {
        println!(
            "{}: MOTA {:.3} precision {:.3} recall {:.3} median {:.3} m",
            c.camera_id,
            c.metrics.mot.mota,
            c.metrics.mot.precision,
            c.metrics.mot.recall,
            c.metrics.median_error_m
        );
    }
    let f = &report.fused;
    println!(
        "fused: MOTA {:.3} IDF1 {:.3} precision {:.3} recall {:.3} median {:.3} m, {} ids for {} people, {} merged",
        f.mot.mota,
        f.mot.idf1,
        f.mot.precision,
        f.mot.recall,
        f.median_error_m,
        f.mot.num_pred_ids,
        f.mot.num_gt_ids,
        report.merged_tracks
    );
    let best = report
        .cameras
        .iter()
        .map(|c| c.metrics.mot.mota)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(f.mot.mota >= best, "fused {} < best {best}", f.mot.mota);
    assert!(f.mot.precision >= 0.95, "{}", f.mot.precision);
    assert!(f.median_error_m <= 0.25, "{}", f.median_error_m);
    assert!(
        f.mot.num_pred_ids <= f.mot.num_gt_ids + 2,
        "{} ids",
        f.mot.num_pred_ids
    );
}

/// A detector-like noise (about what the bench measures on PETS View 001 with YOLOX).
fn detector_like() -> BoxNoise {
    BoxNoise {
        miss_rate_by_visibility: [0.5, 0.3, 0.19, 0.09],
        boxes_by_visibility: [0; 4],
        centre_offset: [0.0, 0.044],
        bottom_offset: [0.0, 0.046],
        log_height_ratio: [0.0, 0.056],
        log_width_ratio: [0.1, 0.157],
        merge_rate: 0.45,
        false_tracks_per_frame: 0.029,
        false_track_frames: 16.0,
        false_box_height_ratio: 0.8,
        id_change_rate: 0.007,
        frames: 0,
    }
}

/// Calibrations off by 3–15 px and a detector's misses, merges, box error, false tracks and
/// identity changes: the fused run beats the best camera by 0.05 MOTA at no more than 0.02
/// less precision, and places road users within a quarter metre (median).
#[test]
fn eight_noisy_pets_views_with_calibration_error_fuse_better_than_the_best() {
    let cameras = cameras();
    let truth = truth(400);
    let noise = detector_like();
    let errors_px = [14.7, 11.3, 8.1, 5.1, 6.1, 14.6, 7.7, 11.5];
    let report = run_projected(&ProjectedCase {
        cameras: &cameras,
        views: TrueViews::Cylinders,
        calibration_error_px: &errors_px,
        truth: &truth,
        fps: 7.0,
        noise: &noise,
        seed: 1,
        fusion: FusionParams::default(),
        tracker: TrackerParams::default(),
    })
    .unwrap();
    let best = report
        .cameras
        .iter()
        .max_by(|a, b| a.metrics.mot.mota.total_cmp(&b.metrics.mot.mota))
        .unwrap();
    let f = &report.fused;
    println!(
        "best {}: MOTA {:.3} precision {:.3}; fused MOTA {:.3} precision {:.3} recall {:.3} median {:.3} m; {} merged, {} dropped, {} shadowed",
        best.camera_id,
        best.metrics.mot.mota,
        best.metrics.mot.precision,
        f.mot.mota,
        f.mot.precision,
        f.mot.recall,
        f.median_error_m,
        report.merged_tracks,
        report.dropped_tracks,
        report.shadowed_points
    );
    assert!(
        f.mot.mota >= best.metrics.mot.mota + 0.05,
        "fused MOTA {} vs best {}",
        f.mot.mota,
        best.metrics.mot.mota
    );
    assert!(
        f.mot.precision >= best.metrics.mot.precision - 0.02,
        "fused precision {} vs best {}",
        f.mot.precision,
        best.metrics.mot.precision
    );
    assert!(f.median_error_m <= 0.25, "{}", f.median_error_m);
    assert!(report.dropped_tracks > 0 && report.shadowed_points > 0);
}
