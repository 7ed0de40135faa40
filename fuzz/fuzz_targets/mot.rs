//! The MOTChallenge reader: any text gives `Ok` or a clean error.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(boxes) = crosswatch_eval::parse_mot("fuzz.txt", text) {
        for b in &boxes {
            assert!(b.width_px >= 0.0 && b.height_px >= 0.0);
            let iou = b.iou(b);
            assert!((0.0..=1.0).contains(&iou), "iou {iou} of {b:?}");
        }
        // Metrics on what was read must not panic either.
        let _ = crosswatch_eval::evaluate(&boxes, &boxes, 0.5);
    }
});
