//! What every benchmark record carries, and where records go.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// The build the figures come from: `release` is the one to compare with targets
/// (`scripts/bench.sh` builds it); the test build's `debug` profile keeps overflow
/// and debug checks.
pub const BUILD_PROFILE: &str = if cfg!(debug_assertions) {
    "debug"
} else {
    "release"
};

/// Peak resident set size of this process, from /proc (kB → MiB).
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// The 1-, 5- and 15-minute load averages, when the system reports them.
pub fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = text.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// Seconds since the Unix epoch, now.
pub fn unix_time_s() -> Result<u64> {
    Ok(std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .as_secs())
}

/// Writes `record` as `DIR/NAME-UNIXTIME.json` and returns its path.
pub fn write(results: &Path, name: &str, record: &serde_json::Value) -> Result<PathBuf> {
    std::fs::create_dir_all(results).with_context(|| format!("creating {}", results.display()))?;
    let path = results.join(format!("{name}-{}.json", record["unix_time_s"]));
    std::fs::write(&path, serde_json::to_string_pretty(record)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}
