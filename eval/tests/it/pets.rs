//! The real PETS 2009 S2L1 ground truth.

use std::collections::HashSet;
use std::path::Path;

use crosswatch_eval::{MotBox, evaluate, iou, read_mot, write_mot};

const PETS_GT: &str = "/work/shared/data/pets2009/gt.txt";

fn pets_gt() -> Vec<MotBox> {
    assert!(
        Path::new(PETS_GT).is_file(),
        "PETS 2009 ground truth missing: expected the MOTChallenge file {PETS_GT}"
    );
    read_mot(PETS_GT).unwrap_or_else(|e| panic!("cannot read PETS ground truth: {e}"))
}

#[test]
fn pets_ground_truth_against_itself() {
    let gt = pets_gt();
    assert_eq!(gt.len(), 4650);
    let ids: HashSet<i64> = gt.iter().map(|b| b.id).collect();
    assert_eq!(ids.len(), 19);

    // Identical boxes and ids: every box matched with IoU 1, no switches.
    let m = evaluate(&gt, &gt, 0.5);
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

    let m = evaluate(&gt, &shifted, 0.5);
    println!("{m}");
    assert!(m.mota <= 0.0, "MOTA {} should be ≤ 0:\n{m}", m.mota);
    assert!(m.true_positives * 2 <= m.num_gt, "{m}");
    assert!(m.idf1 < 0.5, "{m}");
}
