//! Wildtrack acceptance: the annotated boxes of the seven real views, fused by geometry.

use crosswatch_eval::wildtrack::{evaluate_wildtrack, wildtrack_params};

use crate::shared_data;

#[test]
fn wildtrack_boxes_fuse_to_the_annotated_positions() {
    let report = evaluate_wildtrack(&shared_data("wildtrack"), &wildtrack_params())
        .expect("Wildtrack evaluation");
    println!("{report}");
    assert_eq!(report.frames, 400);
    assert_eq!(report.persons, 9518);
    assert_eq!(report.observations, 42721);
    // Measured: median 0.068 m, p90 0.232 m, 86.49 % of persons associated, 99.85 % of
    // fused points pure; the floors sit slightly below. (With calibrations taken as exact,
    // before fusion allowed for their 3–15 px disagreement: median 0.071 m, p90 0.251 m,
    // 86.06 % associated, 99.95 % pure. The wider gates join 0.1 % more fused points of two
    // people, and associate and place the rest better.)
    assert!(
        report.median_error_m <= 0.075,
        "median {} m",
        report.median_error_m
    );
    assert!(report.p90_error_m <= 0.25, "p90 {} m", report.p90_error_m);
    assert!(
        report.association_share >= 0.86,
        "association {}",
        report.association_share
    );
    assert!(report.pure_share >= 0.998, "pure {}", report.pure_share);
    // The weighted ground-constrained estimate beats the thesis's (unweighted) midpoint and
    // the DLT point on the same associations.
    assert!(report.median_weighted_m < report.median_unweighted_m);
    assert!(report.median_weighted_m < report.median_dlt_m);
}
