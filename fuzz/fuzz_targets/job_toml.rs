//! `job.toml` files: any text gives `Ok` (a job whose start time is in the log's
//! range) or a clean error.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(job) =
        crosswatch_schema::job_file::JobFile::parse(text, Path::new("/nonexistent/jobs"))
    {
        let t_s = job.start_unix_s().expect("parse checked the start time");
        assert!(crosswatch_schema::layout::utc_range_problem(t_s).is_none());
        let _ = crosswatch_schema::layout::utc_date(t_s);
    }
});
