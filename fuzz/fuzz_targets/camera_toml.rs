//! Camera/site TOML files: any text gives `Ok` or a clean error. Relative paths in the
//! file resolve under a folder that does not exist, so they fail cleanly.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("/nonexistent-crosswatch-fuzz/camera.toml");
    if let Ok(camera) = crosswatch_geometry::CameraFile::parse(text, path) {
        let _ = camera
            .mapper
            .pixel_to_ground([camera.width_px as f64 / 2.0, camera.height_px as f64]);
    }
});
