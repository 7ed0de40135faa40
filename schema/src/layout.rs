//! The on-disk layout of a store, of its Parquet dataset, and the Arrow schemas of
//! the dataset's files (`docs/dataset.md` is the full description).
//!
//! ```text
//! STORE/log.sqlite                                   the event log (SQLite, WAL)
//! STORE/derived/VIEW/formula_version=N/site=S/date=D/part-H.parquet  one day of a view
//! STORE/derived/_partitions/formula_version=N/site=S/D.json  that day's manifest
//! DATASET/table=T/site=S/date=D/camera=C/part-K-F-L.parquet  rows F..=L of T from run K
//! DATASET/_manifest/T-H.json                          the files of one sealed batch
//! ```
//! DATASET is the store's `segments/` folder unless a dataset URL (`file://…`,
//! `s3://bucket/prefix`) is given. K is the first 16 hex digits of the run key, so two
//! independent jobs never write the same file. Readers read only files that a manifest
//! names. `site` is also a column inside each file, so a file copied on its own still
//! says which site it belongs to.

use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};

use crate::SchemaError;

/// File name of the SQLite event log inside a store directory.
pub const LOG_FILE: &str = "log.sqlite";

/// Fact tables that are sealed into Parquet segments.
pub const SEALED_TABLES: [&str; 2] = ["trajectory_points", "world_points"];

/// The store's own dataset folder, used when no dataset URL is given.
pub const DEFAULT_DATASET_DIR: &str = "segments";

/// Folder of the dataset's manifests (one immutable file per sealed batch).
pub const MANIFEST_DIR: &str = "_manifest";

/// The Hive partition columns below `table=`, outermost first.
pub const PARTITION_COLUMNS: [&str; 3] = ["site", "date", "camera"];

/// The `camera=` value of rows that no single camera produced (imported trajectories,
/// fused positions). Camera names never start with `_`.
pub const NO_CAMERA: &str = "_none";

/// Characters of the run key in a segment's file name: 64 bits, enough that two
/// different runs never share a prefix in practice (and a reader checks sizes).
pub const RUN_KEY_PREFIX_CHARS: usize = 16;

/// Path, relative to the dataset root, of the segment holding the rows
/// `first_row_id..=last_row_id` of one run (`run_key`) in one partition, sealed by
/// the store `writer` (its `store_id`: row ids are that log's).
#[allow(clippy::too_many_arguments)]
pub fn segment_path(
    table: &str,
    site: &str,
    date: &str,
    camera: &str,
    run_key: &str,
    writer: &str,
    first_row_id: i64,
    last_row_id: i64,
) -> String {
    let run = &run_key[..run_key.len().min(RUN_KEY_PREFIX_CHARS)];
    format!(
        "table={table}/site={site}/date={date}/camera={camera}/part-{run}-{}{writer}-{first_row_id:012}-{last_row_id:012}.parquet",
        WRITER_MARK
    )
}

/// Marks the writer's id in a segment file name (`part-RUN-wWRITER-FIRST-LAST`), so
/// that a store finds its own files, and only its own, among a shared dataset's.
pub const WRITER_MARK: &str = "w";

/// The part of a segment file name that says `writer` wrote it.
pub fn writer_tag(writer: &str) -> String {
    format!("-{WRITER_MARK}{writer}-")
}

/// Path, relative to the dataset root, of a manifest: `batch_sha256` is the hash of
/// the manifest's own content, so two batches never share a name and writing the
/// same batch twice writes the same file.
pub fn manifest_path(table: &str, batch_sha256: &str) -> String {
    format!(
        "{MANIFEST_DIR}/{table}-{}.json",
        &batch_sha256[..batch_sha256.len().min(32)]
    )
}

/// The `camera=` partition value of a run's camera (None: [`NO_CAMERA`]).
pub fn camera_partition(camera: Option<&str>) -> Result<String, SchemaError> {
    match camera {
        None => Ok(NO_CAMERA.to_owned()),
        Some(c) if c.starts_with('_') => Err(SchemaError::BadParameter {
            key: "camera".into(),
            reason: format!("{c:?}: camera names must not start with _ (reserved for {NO_CAMERA})"),
        }),
        Some(c) => validate_site_name(c)
            .map(|()| c.to_owned())
            .map_err(|_| SchemaError::BadParameter {
                key: "camera".into(),
                reason: format!(
                    "{c:?} is not a valid camera name (1–64 of A–Z a–z 0–9 - _ ., not starting with . or _)"
                ),
            }),
    }
}

/// Relative path of a view materialised for one formula version from the segments up
/// to `input_watermark` (the layout before partitioned derivation; old stores keep
/// these files, nothing reads them).
pub fn derived_path(view: &str, formula_version: i64, input_watermark: i64) -> String {
    format!("derived/{view}/formula_version={formula_version}/part-{input_watermark:012}.parquet")
}

/// Folder of the derived partitions' manifests, relative to the store.
pub const DERIVED_MANIFEST_DIR: &str = "derived/_partitions";

/// Characters of a partition's input fingerprint in its files' names: a partition
/// re-derived from other inputs writes other files, never over the ones a reader
/// may be reading.
pub const INPUTS_PREFIX_CHARS: usize = 16;

/// Relative path of one view's file of one (site, date) partition of a formula
/// version, derived from inputs whose fingerprint is `inputs_sha256`.
pub fn derived_partition_path(
    view: &str,
    formula_version: i64,
    site: &str,
    date: &str,
    inputs_sha256: &str,
) -> String {
    let tag = &inputs_sha256[..inputs_sha256.len().min(INPUTS_PREFIX_CHARS)];
    format!(
        "derived/{view}/formula_version={formula_version}/site={site}/date={date}/part-{tag}.parquet"
    )
}

/// Relative path of the manifest of one (site, date) partition of a formula version:
/// the partition's commit point (written after every file it names is durable).
pub fn derived_partition_manifest_path(formula_version: i64, site: &str, date: &str) -> String {
    format!("{DERIVED_MANIFEST_DIR}/formula_version={formula_version}/site={site}/{date}.json")
}

/// Relative path of one day's `track_days` file (formula-independent: one row per
/// road user and UTC day, the index partitioned derivation plans with).
pub fn track_days_path(site: &str, date: &str, inputs_sha256: &str) -> String {
    let tag = &inputs_sha256[..inputs_sha256.len().min(INPUTS_PREFIX_CHARS)];
    format!("derived/track_days/site={site}/date={date}/part-{tag}.parquet")
}

/// Relative path of the manifest of one day's `track_days` file.
pub fn track_days_manifest_path(site: &str, date: &str) -> String {
    format!("{DERIVED_MANIFEST_DIR}/track_days/site={site}/{date}.json")
}

/// Days since 1970-01-01 of a `date=` value (YYYY-MM-DD); None when malformed.
pub fn parse_date_days(date: &str) -> Option<i64> {
    let b = date.as_bytes();
    if b.len() != 10 || b[4] != b'-' || b[7] != b'-' {
        return None;
    }
    let y: i64 = date[..4].parse().ok()?;
    let m: u32 = date[5..7].parse().ok()?;
    let d: u32 = date[8..].parse().ok()?;
    if !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return None;
    }
    let days = days_from_civil(y, m, d);
    (civil_from_days(days) == (y, m, d)).then_some(days)
}

/// The `date=` value (YYYY-MM-DD) of a day number (days since 1970-01-01).
pub fn date_of_days(days: i64) -> String {
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}-{m:02}-{d:02}")
}

/// A site name is a path component and a partition value: letters, digits, `-`, `_`, `.`.
pub fn validate_site_name(site: &str) -> Result<(), SchemaError> {
    let ok = !site.is_empty()
        && site.len() <= 64
        && !site.starts_with('.')
        && site
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(SchemaError::BadParameter {
            key: "site".into(),
            reason: format!(
                "{site:?} is not a valid site name (1–64 of A–Z a–z 0–9 - _ ., not starting with .)"
            ),
        })
    }
}

/// The times the log accepts, Unix seconds: from 1970-01-01T00:00:00Z (inclusive) to
/// 2200-01-01T00:00:00Z (exclusive). A time outside is a mistake (a wrong unit, a
/// wrong start) that would name an absurd `date=` partition: inputs are checked
/// against it before anything is logged.
pub const UTC_RANGE_S: std::ops::Range<f64> = 0.0..7_258_118_400.0;

/// Why `t_s` is not a time the log accepts (see [`UTC_RANGE_S`]), if it is not.
pub fn utc_range_problem(t_s: f64) -> Option<String> {
    (!UTC_RANGE_S.contains(&t_s))
        .then(|| format!("{t_s} s (Unix time) is outside 1970-01-01 … 2200-01-01 UTC"))
}

/// UTC calendar date (YYYY-MM-DD) of a Unix time in seconds: the `date=` partition.
pub fn utc_date(t_s: f64) -> String {
    let days = (t_s / 86_400.0).floor() as i64;
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}-{m:02}-{d:02}")
}

/// A Unix time as RFC 3339 UTC to the second (`2009-03-31T12:00:00Z`), the form
/// [`parse_utc_s`] reads.
pub fn utc_rfc3339(t_s: f64) -> String {
    let whole = t_s.floor() as i64;
    let (days, secs) = (whole.div_euclid(86_400), whole.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs % 3600 / 60,
        secs % 60
    )
}

/// Parses a UTC time: Unix seconds (`1238500800.5`) or RFC 3339 in UTC
/// (`2009-03-31T12:00:00Z`, fractional seconds allowed). None when malformed.
pub fn parse_utc_s(text: &str) -> Option<f64> {
    if let Ok(v) = text.parse::<f64>() {
        return v.is_finite().then_some(v);
    }
    let text = text
        .strip_suffix('Z')
        .or_else(|| text.strip_suffix("+00:00"))?;
    let (date, time) = text.split_once('T')?;
    let mut d = date.splitn(3, '-');
    let y: i64 = d.next()?.parse().ok()?;
    let m: u32 = d.next()?.parse().ok()?;
    let day: u32 = d.next()?.parse().ok()?;
    let mut t = time.splitn(3, ':');
    let hh: u32 = t.next()?.parse().ok()?;
    let mm: u32 = t.next()?.parse().ok()?;
    let ss: f64 = t.next()?.parse().ok()?;
    // RFC 3339 years have four digits; beyond them the day count would overflow.
    let valid = (0..=9999).contains(&y)
        && (1..=12).contains(&m)
        && (1..=31).contains(&day)
        && hh < 24
        && mm < 60
        && (0.0..61.0).contains(&ss);
    if !valid {
        return None;
    }
    let days = days_from_civil(y, m, day);
    if civil_from_days(days) != (y, m, day) {
        return None; // e.g. 31 February
    }
    Some(days as f64 * 86_400.0 + f64::from(hh * 3600 + mm * 60) + ss)
}

/// Howard Hinnant's civil-to-days algorithm (proleptic Gregorian, UTC).
/// The UTC time a file name carries, by a strftime-style `pattern` matched anywhere in
/// `name`: `%Y` (four digits), `%m`, `%d`, `%H`, `%M`, `%S` (two digits), `%f` (fraction
/// digits after a second, 1–9), `%%`; any other character matches itself. The first
/// position where the pattern matches a valid time wins. `None` when it matches nowhere.
/// A pattern without `%Y`, `%m` and `%d` is refused by [`check_name_pattern`].
pub fn parse_time_in_name(name: &str, pattern: &str) -> Option<f64> {
    let bytes = name.as_bytes();
    (0..bytes.len()).find_map(|start| match_time_at(&bytes[start..], pattern))
}

/// Why `pattern` cannot give a file's time (`None`: it can).
pub fn check_name_pattern(pattern: &str) -> Option<String> {
    let mut chars = pattern.chars();
    let mut seen = Vec::new();
    while let Some(c) = chars.next() {
        if c == '%' {
            match chars.next() {
                Some(f @ ('Y' | 'm' | 'd' | 'H' | 'M' | 'S' | 'f' | '%')) => seen.push(f),
                Some(f) => return Some(format!("%{f} is not one of %Y %m %d %H %M %S %f %%")),
                None => return Some("ends with a lone %".to_string()),
            }
        }
    }
    let missing: Vec<String> = ['Y', 'm', 'd']
        .iter()
        .filter(|f| !seen.contains(f))
        .map(|f| format!("%{f}"))
        .collect();
    (!missing.is_empty()).then(|| format!("has no {} (a date needs all three)", missing.join(", ")))
}

fn match_time_at(text: &[u8], pattern: &str) -> Option<f64> {
    let (mut y, mut mo, mut d, mut h, mut mi, mut s, mut frac) = (None, None, None, 0, 0, 0, 0.0);
    let mut at = 0usize;
    let digits = |at: &mut usize, n: usize| -> Option<u32> {
        let field = text.get(*at..*at + n)?;
        if !field.iter().all(u8::is_ascii_digit) {
            return None;
        }
        *at += n;
        std::str::from_utf8(field).ok()?.parse().ok()
    };
    let mut chars = pattern.chars();
    while let Some(c) = chars.next() {
        if c != '%' {
            let mut buf = [0u8; 4];
            let lit = c.encode_utf8(&mut buf).as_bytes();
            if text.get(at..at + lit.len())? != lit {
                return None;
            }
            at += lit.len();
            continue;
        }
        match chars.next()? {
            'Y' => y = Some(digits(&mut at, 4)?),
            'm' => mo = Some(digits(&mut at, 2)?),
            'd' => d = Some(digits(&mut at, 2)?),
            'H' => h = digits(&mut at, 2)?,
            'M' => mi = digits(&mut at, 2)?,
            'S' => s = digits(&mut at, 2)?,
            'f' => {
                let n = text[at..]
                    .iter()
                    .take(9)
                    .take_while(|b| b.is_ascii_digit())
                    .count();
                if n == 0 {
                    return None;
                }
                let v = digits(&mut at, n)?;
                frac = f64::from(v) / 10f64.powi(n as i32);
            }
            '%' => {
                if text.get(at) != Some(&b'%') {
                    return None;
                }
                at += 1;
            }
            _ => return None,
        }
    }
    let (y, mo, d) = (y?, mo?, d?);
    if !((1..=12).contains(&mo) && (1..=31).contains(&d) && h < 24 && mi < 60 && s < 60) {
        return None;
    }
    let days = days_from_civil(i64::from(y), mo, d);
    if civil_from_days(days) != (i64::from(y), mo, d) {
        return None;
    }
    Some(days as f64 * 86_400.0 + f64::from(h * 3600 + mi * 60 + s) + frac)
}

fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y.rem_euclid(400);
    let mp = i64::from((m + 9) % 12);
    let doy = (153 * mp + 2) / 5 + i64::from(d) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Howard Hinnant's days-to-civil algorithm (proleptic Gregorian, UTC): days since
/// 1970-01-01 → (year, month, day).
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

/// Schema of sealed `trajectory_points` segments (imported ground-plane tracks).
pub fn trajectory_points_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("point_id", DataType::Int64, false),
        Field::new("run_id", DataType::Int64, false),
        Field::new("site", DataType::Utf8, false),
        Field::new("object_id", DataType::Int64, false),
        Field::new("class", DataType::Utf8, false),
        Field::new("t_s", DataType::Float64, false),
        Field::new("x_m", DataType::Float64, false),
        Field::new("y_m", DataType::Float64, false),
        // Added after the first release: nullable, so older segments read as NULL.
        Field::new("run_key", DataType::Utf8, true),
        // The id the source gave the track (a CSV's `track_id`, a tracker's number):
        // added later still, NULL in older segments.
        Field::new("source_track_id", DataType::Utf8, true),
    ]))
}

/// Schema of sealed `world_points` segments (fused ground-plane positions).
pub fn world_points_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("world_point_id", DataType::Int64, false),
        Field::new("run_id", DataType::Int64, false),
        Field::new("site", DataType::Utf8, false),
        Field::new("object_id", DataType::Int64, false),
        Field::new("class", DataType::Utf8, false),
        Field::new("t_s", DataType::Float64, false),
        Field::new("x_m", DataType::Float64, false),
        Field::new("y_m", DataType::Float64, false),
        Field::new("sigma", DataType::Float64, false),
        Field::new("cameras", DataType::Utf8, false),
        Field::new("calibration_id", DataType::Int64, true),
        // Added after the first release: nullable, so older segments read as NULL.
        Field::new("run_key", DataType::Utf8, true),
        // The id the source gave the track (a CSV's `track_id`, a tracker's number):
        // added later still, NULL in older segments.
        Field::new("source_track_id", DataType::Utf8, true),
    ]))
}

/// Schema of a sealed table by name.
pub fn sealed_schema(table: &str) -> Option<SchemaRef> {
    match table {
        "trajectory_points" => Some(trajectory_points_schema()),
        "world_points" => Some(world_points_schema()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_time_is_found_anywhere_in_a_file_name() {
        let t = |name, pattern| parse_time_in_name(name, pattern);
        assert_eq!(
            t("cam1_20090331_120000.mp4", "%Y%m%d_%H%M%S"),
            Some(1_238_500_800.0)
        );
        assert_eq!(
            t("north-2009-03-31T12-00-07.250.avi", "%Y-%m-%dT%H-%M-%S.%f"),
            Some(1_238_500_807.25)
        );
        assert_eq!(
            t("cam1_20090231_120000.mp4", "%Y%m%d_%H%M%S"),
            None,
            "31 February"
        );
        assert_eq!(t("cam1.mp4", "%Y%m%d_%H%M%S"), None);
        // The first valid position wins: "2" + "0090331…" is no date, "20090331…" is.
        assert_eq!(t("v2_20090331.avi", "%Y%m%d"), Some(1_238_457_600.0));
        assert_eq!(utc_rfc3339(1_238_500_807.25), "2009-03-31T12:00:07Z");
        assert!(check_name_pattern("%Y%m%d_%H%M%S").is_none());
        assert!(check_name_pattern("%H%M%S").unwrap().contains("%Y, %m, %d"));
        assert!(check_name_pattern("%Y%m%d%q").unwrap().contains("%q"));
    }

    #[test]
    fn the_accepted_time_range() {
        assert!(utc_range_problem(0.0).is_none());
        assert!(utc_range_problem(7_258_118_399.9).is_none());
        assert_eq!(utc_date(7_258_118_399.0), "2199-12-31");
        for bad in [-0.001, 7_258_118_400.0, 1e24, f64::NAN, f64::INFINITY] {
            assert!(utc_range_problem(bad).is_some(), "{bad}");
        }
    }

    #[test]
    fn utc_dates() {
        assert_eq!(utc_date(0.0), "1970-01-01");
        assert_eq!(utc_date(86_399.9), "1970-01-01");
        assert_eq!(utc_date(951_782_400.0), "2000-02-29");
        assert_eq!(utc_date(1_796_256_000.0), "2026-12-03");
        assert_eq!(utc_date(-1.0), "1969-12-31");
    }

    #[test]
    fn utc_parsing() {
        assert_eq!(parse_utc_s("0"), Some(0.0));
        assert_eq!(parse_utc_s("2000-02-29T00:00:00Z"), Some(951_782_400.0));
        assert_eq!(
            parse_utc_s("2026-12-03T01:02:03.5Z"),
            Some(1_796_256_000.0 + 3723.5)
        );
        assert_eq!(parse_utc_s("2026-02-31T00:00:00Z"), None);
        assert_eq!(parse_utc_s("2026-12-03 00:00:00"), None);
        assert_eq!(parse_utc_s("NaN"), None);
        // Found by the utc_time fuzz target: a 19-digit year overflowed the day count.
        assert_eq!(parse_utc_s("2004444444444444449-03-3T12:0:0Z"), None);
        assert_eq!(parse_utc_s("10000-01-01T00:00:00Z"), None);
        assert_eq!(parse_utc_s("9999-12-31T00:00:00Z"), Some(253_402_214_400.0));
    }

    #[test]
    fn segment_and_manifest_paths() {
        let key = "0123456789abcdef0123456789abcdef";
        assert_eq!(
            segment_path(
                "trajectory_points",
                "s",
                "2009-03-31",
                NO_CAMERA,
                key,
                "00ff00ff00ff00ff",
                1,
                20
            ),
            "table=trajectory_points/site=s/date=2009-03-31/camera=_none/part-0123456789abcdef-w00ff00ff00ff00ff-000000000001-000000000020.parquet"
        );
        assert_eq!(
            manifest_path("world_points", key),
            "_manifest/world_points-0123456789abcdef0123456789abcdef.json"
        );
        assert_eq!(camera_partition(None).unwrap(), NO_CAMERA);
        assert_eq!(camera_partition(Some("view_001")).unwrap(), "view_001");
        assert!(camera_partition(Some("_none")).is_err());
        assert!(camera_partition(Some("a/b")).is_err());
    }

    #[test]
    fn site_names() {
        assert!(validate_site_name("pets-2009_s2.l1").is_ok());
        for bad in ["", "../x", "a/b", ".hidden", "a b", "é"] {
            assert!(validate_site_name(bad).is_err(), "{bad:?}");
        }
    }
}
