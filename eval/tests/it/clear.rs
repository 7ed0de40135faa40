//! Hand-made CLEAR MOT / IDF1 cases.

use crate::{assert_close, bx};
use crosswatch_eval::{MotBox, evaluate, iou};

/// Two GT tracks over frames 1..=3, 10×20 px, far apart:
/// id 1 at x = 5·frame, id 2 at (100, 50).
fn two_tracks() -> Vec<MotBox> {
    (1..=3)
        .flat_map(|f| {
            [
                bx(f, 1, 5.0 * f as f64, 0.0, 10.0, 20.0),
                bx(f, 2, 100.0, 50.0, 10.0, 20.0),
            ]
        })
        .collect()
}

/// The same boxes under other ids (1 → 101, 2 → 102).
fn relabel(boxes: &[MotBox]) -> Vec<MotBox> {
    boxes
        .iter()
        .map(|b| MotBox {
            id: b.id + 100,
            ..*b
        })
        .collect()
}

#[test]
fn perfect_tracking() {
    // 6 GT boxes, each matched by an identical box (IoU 1) of a consistent id:
    // TP 6, FP 0, FN 0, IDSW 0 → MOTA = 1 − 0/6 = 1; MOTP (mean IoU) = 1;
    // IDTP = 6 (1↔101: 3 frames, 2↔102: 3 frames), IDFP = IDFN = 0 → IDF1 1.
    let gt = two_tracks();
    let m = evaluate(&gt, &relabel(&gt), 0.5).unwrap();
    assert_eq!(
        (
            m.num_frames,
            m.num_gt,
            m.num_predictions,
            m.num_gt_ids,
            m.num_pred_ids
        ),
        (3, 6, 6, 2, 2)
    );
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (6, 0, 0)
    );
    assert_eq!((m.id_switches, m.fragmentations), (0, 0));
    assert_eq!(
        (m.mostly_tracked, m.partially_tracked, m.mostly_lost),
        (2, 0, 0)
    );
    assert_eq!(m.mota, 1.0);
    assert_eq!(m.motp, 1.0);
    assert_eq!(m.motp_distance, 0.0);
    assert_eq!(
        (m.precision, m.recall, m.miss_rate, m.fppi),
        (1.0, 1.0, 0.0, 0.0)
    );
    assert_eq!((m.idtp, m.idfp, m.idfn), (6, 0, 0));
    assert_eq!((m.idf1, m.idp, m.idr), (1.0, 1.0, 1.0));

    let json = m.to_json();
    assert!(json.starts_with('{') && json.ends_with('}'), "{json}");
    for part in [
        "\"mota\":1.0",
        "\"idf1\":1.0",
        "\"id_switches\":0",
        "\"num_gt\":6",
        "\"motp_distance\":0.0",
    ] {
        assert!(json.contains(part), "{part} missing from {json}");
    }
    let table = m.to_string();
    assert!(
        table.contains("mota") && table.contains("1.0000"),
        "{table}"
    );
}

#[test]
fn all_missed() {
    // No predictions: FN = GT = 6 → MOTA = 1 − 6/6 = 0; recall 0, miss rate 1;
    // precision, FPPI and MOTP are 0/0 → NaN (JSON null, table "n/a");
    // IDTP 0, IDFN 6 → IDF1 = 0 / (0 + 0 + 6) = 0, IDR 0, IDP 0/0 = NaN.
    // Both GT ids are matched in 0 % of their frames → mostly lost.
    let m = evaluate(&two_tracks(), &[], 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (0, 0, 6)
    );
    assert_eq!(m.mota, 0.0);
    assert_eq!((m.recall, m.miss_rate), (0.0, 1.0));
    assert!(m.precision.is_nan() && m.fppi.is_nan() && m.motp.is_nan() && m.idp.is_nan());
    assert_eq!((m.idtp, m.idfp, m.idfn), (0, 0, 6));
    assert_eq!((m.idf1, m.idr), (0.0, 0.0));
    assert_eq!(
        (m.mostly_tracked, m.partially_tracked, m.mostly_lost),
        (0, 0, 2)
    );
    assert!(
        m.to_json().contains("\"precision\":null"),
        "{}",
        m.to_json()
    );
    assert!(m.to_string().contains("n/a"));
}

#[test]
fn only_false_positives() {
    // No GT, 3 predictions: FP 3; MOTA = 1 − 3/0 is undefined → NaN;
    // precision = 0/3 = 0, FPPI = 3/3 = 1, recall 0/0 = NaN;
    // IDF1 = 0 / (0 + 3 + 0) = 0.
    let pred = [
        bx(1, 5, 0.0, 0.0, 10.0, 10.0),
        bx(2, 5, 1.0, 0.0, 10.0, 10.0),
        bx(1, 6, 50.0, 0.0, 10.0, 10.0),
    ];
    let m = evaluate(&[], &pred, 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (0, 3, 0)
    );
    assert_eq!(
        (m.num_gt, m.num_gt_ids, m.num_pred_ids, m.num_frames),
        (0, 0, 2, 2)
    );
    assert!(m.mota.is_nan() && m.recall.is_nan());
    assert_eq!((m.precision, m.fppi, m.idf1), (0.0, 1.0, 0.0));
    assert!(m.to_json().contains("\"mota\":null"));
}

#[test]
fn perfect_tracks_plus_false_positives() {
    // The 6 GT boxes matched perfectly plus a far-away track id 50 in frames 1–2:
    // TP 6, FP 2 → MOTA = 1 − 2/6 = 2/3; precision 6/8 = 0.75; FPPI 2/8 = 0.25;
    // IDTP 6, IDFP 8 − 6 = 2, IDFN 0 → IDF1 = 12 / (12 + 2) = 6/7, IDP 0.75, IDR 1.
    let gt = two_tracks();
    let mut pred = relabel(&gt);
    pred.push(bx(1, 50, 500.0, 0.0, 10.0, 20.0));
    pred.push(bx(2, 50, 505.0, 0.0, 10.0, 20.0));
    let m = evaluate(&gt, &pred, 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (6, 2, 0)
    );
    assert_close(m.mota, 2.0 / 3.0, "mota");
    assert_close(m.precision, 0.75, "precision");
    assert_close(m.fppi, 0.25, "fppi");
    assert_eq!((m.idtp, m.idfp, m.idfn), (6, 2, 0));
    assert_close(m.idf1, 6.0 / 7.0, "idf1");
    assert_close(m.idp, 0.75, "idp");
    assert_close(m.idr, 1.0, "idr");
}

#[test]
fn id_switch_after_gap() {
    // GT id 1 sits still in frames 1–4. Pred 7 matches it in frames 1–2, frame 3
    // has no prediction (a miss), pred 8 matches it in frame 4.
    // Frame 4: GT 1's last match (frame 2) was pred 7 ≠ 8 → 1 ID switch.
    // TP 3, FN 1, FP 0, IDSW 1, GT 4 → MOTA = 1 − (1 + 0 + 1)/4 = 0.5.
    // MOTP = mean IoU = 1 (identical boxes).
    // IDF1: overlap counts (1,7) = 2, (1,8) = 1; best one-to-one 1↔7 → IDTP 2,
    // IDFP = 3 − 2 = 1, IDFN = 4 − 2 = 2 → IDF1 = 4 / (4 + 1 + 2) = 4/7,
    // IDP = 2/3, IDR = 2/4.
    // Matched 3 of 4 frames = 75 % → partially tracked; the gap in frame 3 is
    // followed by a match → 1 fragmentation.
    let gt: Vec<MotBox> = (1..=4).map(|f| bx(f, 1, 10.0, 10.0, 20.0, 40.0)).collect();
    let pred = vec![
        bx(1, 7, 10.0, 10.0, 20.0, 40.0),
        bx(2, 7, 10.0, 10.0, 20.0, 40.0),
        bx(4, 8, 10.0, 10.0, 20.0, 40.0),
    ];
    let m = evaluate(&gt, &pred, 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (3, 0, 1)
    );
    assert_eq!(m.id_switches, 1);
    assert_eq!(m.fragmentations, 1);
    assert_close(m.mota, 0.5, "mota");
    assert_eq!(m.motp, 1.0);
    assert_eq!((m.idtp, m.idfp, m.idfn), (2, 1, 2));
    assert_close(m.idf1, 4.0 / 7.0, "idf1");
    assert_close(m.idp, 2.0 / 3.0, "idp");
    assert_close(m.idr, 0.5, "idr");
    assert_eq!(
        (m.mostly_tracked, m.partially_tracked, m.mostly_lost),
        (0, 1, 0)
    );
}

#[test]
fn crossing_tracks_swap_ids() {
    // GT 1 moves right (x = 0, 10, 20, 30), GT 2 moves left (x = 30, 20, 10, 0);
    // boxes 10×10, never overlapping each other (they touch at most).
    // Pred 11 follows GT 1 and pred 12 follows GT 2 in frames 1–2; after the
    // crossing they swap: pred 11 is on GT 2 and pred 12 on GT 1 in frames 3–4.
    // Frame 3: the kept correspondences 1→11, 2→12 now have IoU 0, so the
    // Hungarian step matches 1↔12 and 2↔11: 2 ID switches. Frame 4 keeps them.
    // TP 8, FP 0, FN 0, IDSW 2, GT 8 → MOTA = 1 − 2/8 = 0.75.
    // IDF1: every (gt, pred) pair overlaps in 2 frames → IDTP 4, IDFP = IDFN = 4
    // → IDF1 = 8 / (8 + 4 + 4) = 0.5. Both GT ids matched 100 % → mostly tracked.
    let xs = [0.0, 10.0, 20.0, 30.0];
    let mut gt = Vec::new();
    let mut pred = Vec::new();
    for (k, f) in (1..=4).enumerate() {
        let (a_px, b_px) = (xs[k], xs[3 - k]);
        gt.push(bx(f, 1, a_px, 0.0, 10.0, 10.0));
        gt.push(bx(f, 2, b_px, 0.0, 10.0, 10.0));
        let (on_a, on_b) = if f <= 2 { (11, 12) } else { (12, 11) };
        pred.push(bx(f, on_a, a_px, 0.0, 10.0, 10.0));
        pred.push(bx(f, on_b, b_px, 0.0, 10.0, 10.0));
    }
    let m = evaluate(&gt, &pred, 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (8, 0, 0)
    );
    assert_eq!(m.id_switches, 2);
    assert_close(m.mota, 0.75, "mota");
    assert_eq!((m.idtp, m.idfp, m.idfn), (4, 4, 4));
    assert_close(m.idf1, 0.5, "idf1");
    assert_eq!((m.mostly_tracked, m.fragmentations), (2, 0));
}

#[test]
fn match_exactly_at_threshold_and_just_below() {
    // GT A = [0,4]×[0,1] (area 4), pred B = [0,2]×[0,1] inside it (area 2):
    // IoU = 2 / (4 + 2 − 2) = 1/2, exact in binary floating point.
    let a = bx(1, 1, 0.0, 0.0, 4.0, 1.0);
    let b = bx(1, 9, 0.0, 0.0, 2.0, 1.0);
    assert_eq!(iou(&a, &b), 0.5);
    // IoU ≥ 0.5 matches: TP 1, MOTA 1, MOTP = 0.5, motp_distance = 0.5, IDF1 1.
    let m = evaluate(&[a], &[b], 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (1, 0, 0)
    );
    assert_eq!(
        (m.mota, m.motp, m.motp_distance, m.idf1),
        (1.0, 0.5, 0.5, 1.0)
    );

    // B' of width 2 − 2⁻²⁰: IoU = (2 − 2⁻²⁰) / 4 = 0.5 − 2⁻²², exact and just
    // below 0.5 → no match: FP 1, FN 1, MOTA = 1 − 2/1 = −1, IDF1 0.
    let eps = 2f64.powi(-20);
    let b_below = bx(1, 9, 0.0, 0.0, 2.0 - eps, 1.0);
    assert_eq!(iou(&a, &b_below), 0.5 - 2f64.powi(-22));
    let m = evaluate(&[a], &[b_below], 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (0, 1, 1)
    );
    assert_eq!((m.mota, m.idf1), (-1.0, 0.0));
    // …but it matches at a threshold equal to its IoU.
    let m = evaluate(&[a], &[b_below], 0.5 - 2f64.powi(-22)).unwrap();
    assert_eq!(m.true_positives, 1);
}

#[test]
fn hungarian_beats_greedy() {
    // Height-1 boxes on a line. g1 = [0,10], g2 = [−3,7]; p1 = [0,10], p2 = [3,13].
    // IoU(g1,p1) = 1; IoU(g1,p2) = 7/13 ≈ 0.54; IoU(g2,p1) = 7/13;
    // IoU(g2,p2) = 4/16 = 0.25 (< 0.5, not allowed).
    // Greedy (best IoU first) takes g1–p1 and strands g2 and p2: TP 1, FP 1, FN 1.
    // The global assignment g1–p2, g2–p1 matches both: TP 2, MOTA 1, MOTP 7/13.
    let gt = [
        bx(1, 1, 0.0, 0.0, 10.0, 1.0),
        bx(1, 2, -3.0, 0.0, 10.0, 1.0),
    ];
    let pred = [
        bx(1, 11, 0.0, 0.0, 10.0, 1.0),
        bx(1, 12, 3.0, 0.0, 10.0, 1.0),
    ];
    assert_close(iou(&gt[0], &pred[1]), 7.0 / 13.0, "iou g1 p2");
    assert_close(iou(&gt[1], &pred[1]), 0.25, "iou g2 p2");
    let m = evaluate(&gt, &pred, 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (2, 0, 0)
    );
    assert_eq!(m.mota, 1.0);
    assert_close(m.motp, 7.0 / 13.0, "motp");
}

#[test]
fn previous_correspondence_is_kept() {
    // Frame 1: GT 1 = [0,10]² matched by pred 11 (identical).
    // Frame 2: pred 11 drifts to x = 2 (IoU = 80/120 = 2/3 ≥ 0.5) and a new pred
    // 12 sits exactly on GT 1 (IoU 1). The kept correspondence 1→11 wins, as in
    // py-motmetrics: TP 2, FP 1 (pred 12), IDSW 0 → MOTA = 1 − 1/2 = 0.5,
    // MOTP = (1 + 2/3)/2 = 5/6.
    let gt = [
        bx(1, 1, 0.0, 0.0, 10.0, 10.0),
        bx(2, 1, 0.0, 0.0, 10.0, 10.0),
    ];
    let pred = [
        bx(1, 11, 0.0, 0.0, 10.0, 10.0),
        bx(2, 11, 2.0, 0.0, 10.0, 10.0),
        bx(2, 12, 0.0, 0.0, 10.0, 10.0),
    ];
    let m = evaluate(&gt, &pred, 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.id_switches),
        (2, 1, 0)
    );
    assert_close(m.mota, 0.5, "mota");
    assert_close(m.motp, 5.0 / 6.0, "motp");
}

#[test]
fn mostly_tracked_lost_boundaries_and_fragmentations() {
    // Three GT tracks in frames 1–5, 10×10, far apart (x = 0, 100, 200).
    // Pred 11 on track 1 in frames 1, 3, 5 → 3/5 = 60 % → partially tracked;
    //   gaps at 2 and 4 are each followed by a match → 2 fragmentations; the
    //   re-matches use the same pred id → no ID switch.
    // Pred 12 on track 2 in frames 1–4 → 4/5 = 80 % → mostly tracked (≥ 80 %);
    //   the final miss is not followed by a match → no fragmentation.
    // Pred 13 on track 3 in frame 1 → 1/5 = 20 % → mostly lost (≤ 20 %).
    // TP 8, FN 7, FP 0 → MOTA = 1 − 7/15 = 8/15; IDTP 8, IDFN 7 → IDF1 = 16/23.
    let mut gt = Vec::new();
    let mut pred = Vec::new();
    for f in 1..=5 {
        for (k, x_px) in [0.0, 100.0, 200.0].into_iter().enumerate() {
            gt.push(bx(f, k as i64 + 1, x_px, 0.0, 10.0, 10.0));
        }
        if f % 2 == 1 {
            pred.push(bx(f, 11, 0.0, 0.0, 10.0, 10.0));
        }
        if f <= 4 {
            pred.push(bx(f, 12, 100.0, 0.0, 10.0, 10.0));
        }
        if f == 1 {
            pred.push(bx(f, 13, 200.0, 0.0, 10.0, 10.0));
        }
    }
    let m = evaluate(&gt, &pred, 0.5).unwrap();
    assert_eq!(
        (m.true_positives, m.false_positives, m.false_negatives),
        (8, 0, 7)
    );
    assert_eq!((m.id_switches, m.fragmentations), (0, 2));
    assert_eq!(
        (m.mostly_tracked, m.partially_tracked, m.mostly_lost),
        (1, 1, 1)
    );
    assert_close(m.mota, 8.0 / 15.0, "mota");
    assert_close(m.idf1, 16.0 / 23.0, "idf1");
}
