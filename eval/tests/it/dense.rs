//! Inputs whose dense `gt × pred` matrices would not fit in memory: a MOTChallenge file
//! of a few megabytes can hold tens of thousands of boxes in one frame.

use crosswatch_eval::{EvalError, GroundPoint, evaluate, evaluate_ground, write_mot};

use crate::bx;

/// 40 000 boxes in one frame, tracked perfectly: the dense IoU matrix of that frame and
/// the dense identity matrix would be 40 000² × 8 B = 12.8 GB each; the overlapping pairs
/// are 40 000.
#[test]
fn a_crowded_frame_is_scored_in_memory_proportional_to_its_overlaps() {
    let n = 40_000_i64;
    let gt: Vec<_> = (0..n)
        .map(|i| {
            bx(
                1,
                i,
                (i % 200) as f64 * 20.0,
                (i / 200) as f64 * 20.0,
                10.0,
                10.0,
            )
        })
        .collect();
    // The same boxes shifted by 1 px (IoU 90/110), under other ids, in another order.
    let pred: Vec<_> = gt
        .iter()
        .rev()
        .map(|b| bx(1, b.id + 1_000_000, b.left_px + 1.0, b.top_px, 10.0, 10.0))
        .collect();
    // Written and read back: the file is a few megabytes.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pred.txt");
    write_mot(&path, &pred).unwrap();
    let size = std::fs::metadata(&path).unwrap().len();
    assert!(size < 4_000_000, "{size} B");
    let m = evaluate(&gt, &pred, 0.5).unwrap();
    assert_eq!(m.true_positives, n as u64);
    assert_eq!((m.false_positives, m.false_negatives), (0, 0));
    assert_eq!(m.idf1, 1.0);

    let points: Vec<GroundPoint> = (0..n)
        .map(|i| GroundPoint {
            frame: 1,
            id: i,
            x_m: (i % 200) as f64 * 3.0,
            y_m: (i / 200) as f64 * 3.0,
        })
        .collect();
    let moved: Vec<GroundPoint> = points
        .iter()
        .map(|p| GroundPoint {
            id: p.id + 7,
            x_m: p.x_m + 0.5,
            ..*p
        })
        .collect();
    let g = evaluate_ground(&points, &moved, 1.0).unwrap();
    assert_eq!(g.mot.true_positives, n as u64);
    assert!((g.mean_error_m - 0.5).abs() < 1e-9);
}

/// 20 000 copies of one box: every pair overlaps (4 × 10⁸ pairs). That is refused with
/// an error naming the frame, not answered by allocating gigabytes.
#[test]
fn a_frame_where_everything_overlaps_everything_is_refused_naming_the_frame() {
    let same: Vec<_> = (0..20_000)
        .map(|i| bx(3, i, 5.0, 5.0, 10.0, 10.0))
        .collect();
    let err = evaluate(&same, &same, 0.5).unwrap_err();
    assert!(matches!(err, EvalError::TooDense { .. }), "{err}");
    assert!(err.to_string().starts_with("frame 3: "), "{err}");
}
