//! OpenCV `FileStorage` XML calibrations (intrinsics and extrinsics): any text gives
//! `Ok` or a clean error.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz.xml");
    let _ = crosswatch_geometry::parse_opencv_intrinsics(text, path);
    let _ = crosswatch_geometry::parse_opencv_extrinsics(text, path, 0.01);
});
