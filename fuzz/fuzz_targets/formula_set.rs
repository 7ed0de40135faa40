//! `derive --set KEY=VALUE` values, one per line, applied to the default formula set
//! in turn: each gives `Ok` or a clean error, and a set that validates round-trips
//! through its canonical JSON (what the log stores) to the same hash.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut params = crosswatch_schema::FormulaParams::default();
    for line in text.lines().take(64) {
        let Some((k, v)) = line.split_once('=') else {
            continue;
        };
        let _ = params.set(k.trim(), v.trim());
    }
    if params.validate().is_ok() {
        let json = params.canonical_json();
        let back = crosswatch_schema::FormulaParams::from_json(&json)
            .expect("a valid set's canonical JSON reads back");
        assert_eq!(back.sha256(), params.sha256(), "{json}");
    }
});
