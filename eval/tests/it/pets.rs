//! The real PETS 2009 S2L1 ground truth.

use crosswatch_eval::{MotBox, evaluate, iou, read_mot, write_mot};
use std::collections::HashSet;

use crate::shared_data;

fn pets_gt() -> Vec<MotBox> {
    read_mot(shared_data("pets2009/gt.txt"))
        .unwrap_or_else(|e| panic!("cannot read PETS ground truth: {e}"))
}

#[test]
fn pets_ground_truth_against_itself() {
    let gt = pets_gt();
    assert_eq!(gt.len(), 4650);
    let ids: HashSet<i64> = gt.iter().map(|b| b.id).collect();
    assert_eq!(ids.len(), 19);

    // Identical boxes and ids: every box matched with IoU 1, no switches.
    let m = evaluate(&gt, &gt, 0.5).unwrap();
    assert_eq!((m.num_gt, m.num_gt_ids, m.num_pred_ids), (4650, 19, 19));
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (4650, 0, 0)
    );
    assert_eq!(
        (m.id_switches, m.fragmentations, m.mostly_tracked),
        (0, 0, 19)
    );
    assert_eq!((m.mota, m.motp, m.idf1), (1.0, 1.0, 1.0));
}

#[test]
fn pets_shifted_by_half_a_width() {
    // Shifting a box right by half its width leaves IoU = (w/2·h) / (1.5·w·h)
    // = 1/3 with its own GT box, below 0.5; it could only match a neighbour.
    // Every unmatched pair costs one FN and one FP, so
    // MOTA = (2·TP − GT − IDSW) / GT ≤ 0 whenever TP ≤ GT/2.
    let gt = pets_gt();
    let shifted: Vec<MotBox> = gt
        .iter()
        .map(|b| MotBox {
            left_px: b.left_px + 0.5 * b.width_px,
            ..*b
        })
        .collect();
    for (g, s) in gt.iter().zip(&shifted) {
        assert!(iou(g, s) < 0.5, "{g:?} vs {s:?}");
    }
    // Also exercise the writer on real data.
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("shifted.txt");
    write_mot(&path, &shifted).expect("write shifted copy");
    let shifted = read_mot(&path).expect("read shifted copy");
    assert_eq!(shifted.len(), 4650);

    let m = evaluate(&gt, &shifted, 0.5).unwrap();
    assert!(m.mota <= 0.0, "MOTA {} should be ≤ 0:\n{m}", m.mota);
    // Exact values, cross-checked with py-motmetrics 1.4.0
    // (`compare_to_groundtruth(gt, pred, "iou", distth=0.5)` on the same
    // shifted boxes): 58 matches + 26 switches = 84 TP, 4566 FP, 4566 FN,
    // 27 fragmentations, MOTA −0.969462, motp (distance) 0.400441, IDTP 43,
    // all 19 GT ids mostly lost.
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (84, 4566, 4566)
    );
    assert_eq!(
        (m.id_switches, m.fragmentations, m.idtp, m.mostly_lost),
        (26, 27, 43, 19)
    );
    // MOTA = 1 − (4566 + 4566 + 26) / 4650 = −4508/4650.
    assert!((m.mota - (-4508.0 / 4650.0)).abs() < 1e-12, "{m}");
    assert!((m.motp_distance - 0.400441).abs() < 1e-6, "{m}");
    // IDF1 = 2·43 / (2·4650) = 43/4650.
    assert!((m.idf1 - 43.0 / 4650.0).abs() < 1e-12, "{m}");
}
