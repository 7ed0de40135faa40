//! Wildtrack acceptance: the annotated boxes of the seven real views, fused by geometry.

use crosswatch_fusion::FusionParams;
use crosswatch_fusion::wildtrack::evaluate_wildtrack;

use crate::common::shared_data;

#[test]
fn wildtrack_boxes_fuse_to_the_annotated_positions() {
    let report = evaluate_wildtrack(&shared_data("wildtrack"), &FusionParams::default())
        .expect("Wildtrack evaluation");
    println!("{report}");
    assert_eq!(report.frames, 400);
    assert_eq!(report.persons, 9518);
    assert_eq!(report.observations, 42721);
    assert!(
        report.median_error_m <= 0.20,
        "median {} m",
        report.median_error_m
    );
}
