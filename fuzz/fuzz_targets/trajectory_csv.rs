//! The trajectory CSV parser: any bytes give `Ok` or a clean error.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let name = Path::new("fuzz.csv");
    if let Ok(tracks) = crosswatch_ingest::trajectory_csv::parse_trajectory_csv(name, data, 0.0) {
        assert!(!tracks.is_empty());
        for track in &tracks {
            assert!(track.points.windows(2).all(|w| w[0].t_s < w[1].t_s));
        }
    }
    // A large start time too (overflow to infinity must not be accepted silently).
    let _ = crosswatch_ingest::trajectory_csv::parse_trajectory_csv(name, data, 1.7e9);
});
