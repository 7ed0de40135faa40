//! Site files, both kinds: the site geometry (zones, count lines, polygons) and the
//! site's camera list. Any text gives `Ok` or a clean error; relative paths resolve
//! under a folder that does not exist, so they fail cleanly.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(site) = crosswatch_geometry::SiteGeometry::from_toml(text, "fuzz-site.toml") {
        // What derive asks of a site: which zones a point is in, and its hash.
        for zone in &site.zones {
            for [x, y] in [[0.0, 0.0], [1.0e6, -1.0e6], [f64::MIN_POSITIVE, 3.5]] {
                let _ = zone.contains(x, y);
            }
        }
        let _ = site.sha256();
    }
    let _ = crosswatch_geometry::SiteCameras::parse(
        text,
        Path::new("/nonexistent-crosswatch-fuzz/site.toml"),
    );
});
