//! PETS Tsai calibration XML: any text gives `Ok` or a clean error.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(model) = crosswatch_geometry::TsaiModel::from_xml_str(text, Path::new("fuzz.xml")) {
        let _ = model.pixel_to_ground([100.0, 100.0]);
        let _ = model.ground_to_pixel([1.0, 1.0]);
    }
});
