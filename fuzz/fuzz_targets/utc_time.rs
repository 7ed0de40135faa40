//! UTC times (`--start`, a job's `start`, trajectory times): any text parses to a
//! finite time or None; a time the log's range accepts has a calendar date that
//! names a partition (YYYY-MM-DD) and reads back.
#![no_main]

use crosswatch_schema::layout;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Some(t_s) = layout::parse_utc_s(text) else {
        return;
    };
    assert!(t_s.is_finite(), "{text:?} parsed to {t_s}");
    if layout::utc_range_problem(t_s).is_none() {
        let date = layout::utc_date(t_s);
        assert_eq!(date.len(), 10, "{t_s}: {date}");
        let midnight = layout::parse_utc_s(&format!("{date}T00:00:00Z"))
            .expect("a partition date reads back");
        assert!(midnight <= t_s && t_s < midnight + 86_400.0, "{t_s}: {date}");
    }
});
