//! Site geometry: the zones planners count with, in the site's metric frame.
//!
//! A site file is TOML (documented in `docs/movements.md`):
//!
//! ```toml
//! site = "main_and_5th"
//!
//! [[zones]]
//! name = "north leg"
//! kind = "approach"          # approach | exit | crosswalk | conflict_area
//! approach = "N"             # optional label; movements are named by it (N→E)
//! polygon = [[-10.0, 10.0], [10.0, 10.0], [10.0, 40.0], [-10.0, 40.0]]
//!
//! [[count_lines]]            # optional
//! name = "stop bar N"
//! from = [-10.0, 10.0]
//! to = [10.0, 10.0]
//! hysteresis_m = 0.5         # optional (default 0.5)
//! ```
//!
//! Coordinates are metres, x east, y north (y-up), the same frame as the log's
//! `x_m`, `y_m`. Polygons are validated on load: at least 3 distinct vertices, every
//! coordinate finite, no self-intersection (proper crossings of non-adjacent edges,
//! or touching/overlapping edges), unique zone names. A polygon may be written open
//! or closed: if the last vertex repeats the first it is dropped, so the stored ring
//! is always open and implicitly closed (auto-closed).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result};

/// What a zone is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZoneKind {
    /// A leg users arrive by (and, for two-way legs, also leave by).
    Approach,
    /// A leg users only leave by.
    Exit,
    /// A pedestrian / cyclist crossing.
    Crosswalk,
    /// An area of interest inside the intersection: conflicts located in it are
    /// labelled with its name and counted per zone.
    ConflictArea,
}

impl ZoneKind {
    /// Approach and exit zones are the legs movements are counted between.
    pub fn is_leg(self) -> bool {
        matches!(self, ZoneKind::Approach | ZoneKind::Exit)
    }
}

/// One zone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Zone {
    pub name: String,
    pub kind: ZoneKind,
    /// Label for movements and TMC rows (`N`, `E`, …); the zone name when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub approach: Option<String>,
    /// Vertices `[x_m, y_m]`, open ring after loading.
    pub polygon: Vec<[f64; 2]>,
}

impl Zone {
    /// The label used in movement names.
    pub fn label(&self) -> &str {
        self.approach.as_deref().unwrap_or(&self.name)
    }

    /// Point in polygon (even-odd rule, crossing number). Points exactly on an edge
    /// may fall either way.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        point_in_polygon(&self.polygon, x, y)
    }
}

/// A screen line users are counted across, oriented from `from` to `to`: a user
/// passing from its right side to its left side (looking from `from` towards `to`,
/// y-up) crosses `right_to_left`, the other way `left_to_right`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CountLine {
    pub name: String,
    pub from: [f64; 2],
    pub to: [f64; 2],
    /// Half-width of the hysteresis band, m (default [`CountLine::DEFAULT_HYSTERESIS_M`]):
    /// a side change counts only once the user is further than this from the line.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hysteresis_m: Option<f64>,
}

impl CountLine {
    /// The hysteresis half-width when the file gives none.
    pub const DEFAULT_HYSTERESIS_M: f64 = 0.5;

    /// The hysteresis half-width in effect, m.
    pub fn hysteresis_m(&self) -> f64 {
        self.hysteresis_m.unwrap_or(Self::DEFAULT_HYSTERESIS_M)
    }
}

/// A validated site geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteGeometry {
    pub site: String,
    pub zones: Vec<Zone>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub count_lines: Vec<CountLine>,
    /// The cameras of a multi-camera site file (parsed and validated by
    /// [`crate::SiteCameras`] from the same file); not part of the geometry or its hash.
    #[serde(default, skip_serializing)]
    pub cameras: Vec<toml::Table>,
    #[serde(default, skip_serializing)]
    pub reference_camera: Option<String>,
}

impl SiteGeometry {
    /// Reads and validates a site file.
    pub fn load(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| GeometryError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml(&text, &name)
    }

    /// Parses and validates TOML; `origin` names the source in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let mut site: SiteGeometry =
            toml::from_str(text).map_err(|e| GeometryError::SiteParse {
                path: origin.into(),
                reason: e.to_string(),
            })?;
        site.normalise_and_validate(origin)?;
        Ok(site)
    }

    fn normalise_and_validate(&mut self, origin: &str) -> Result<()> {
        if self.site.trim().is_empty() {
            return Err(GeometryError::Site {
                path: origin.into(),
                reason: "`site` must not be empty".into(),
            });
        }
        let mut seen = std::collections::HashSet::new();
        for zone in &mut self.zones {
            let bad = |reason: String| GeometryError::SiteZone {
                path: origin.into(),
                zone: zone.name.clone(),
                reason,
            };
            if zone.name.trim().is_empty() {
                return Err(bad("zone name must not be empty".into()));
            }
            if !seen.insert(zone.name.clone()) {
                return Err(bad("duplicate zone name".into()));
            }
            if let Some(i) = zone
                .polygon
                .iter()
                .position(|p| !(p[0].is_finite() && p[1].is_finite()))
            {
                return Err(bad(format!("vertex {i} is not finite")));
            }
            if zone.polygon.len() >= 2 && zone.polygon.first() == zone.polygon.last() {
                zone.polygon.pop(); // written closed: store the open ring
            }
            if zone.polygon.len() < 3 {
                return Err(bad(format!(
                    "a polygon needs at least 3 distinct vertices, got {}",
                    zone.polygon.len()
                )));
            }
            if let Some((i, j)) = self_intersection(&zone.polygon) {
                return Err(bad(format!(
                    "polygon intersects itself (edges {i} and {j})"
                )));
            }
            if polygon_area(&zone.polygon).abs() < 1e-9 {
                return Err(bad("polygon has zero area".into()));
            }
        }
        let mut lines = std::collections::HashSet::new();
        for line in &self.count_lines {
            let bad = |reason: &str| GeometryError::Site {
                path: origin.into(),
                reason: format!("count line {:?}: {reason}", line.name),
            };
            if !lines.insert(line.name.clone()) {
                return Err(bad("duplicate count line name"));
            }
            if !line.from.iter().chain(&line.to).all(|v| v.is_finite()) {
                return Err(bad("coordinates must be finite"));
            }
            if line.from == line.to {
                return Err(bad("`from` and `to` are the same point"));
            }
            if let Some(h) = line.hysteresis_m
                && !(h.is_finite() && h >= 0.0)
            {
                return Err(bad("`hysteresis_m` must be finite and ≥ 0"));
            }
        }
        Ok(())
    }

    /// Canonical JSON of the validated geometry (open rings, field order).
    pub fn canonical_json(&self) -> String {
        serde_json::to_string(self).expect("site geometry always serialises")
    }

    /// sha256 of the canonical JSON: what identifies the geometry in a formula set.
    pub fn sha256(&self) -> String {
        {
            use sha2::{Digest, Sha256};
            hex::encode(Sha256::digest(self.canonical_json().as_bytes()))
        }
    }

    pub fn zone(&self, name: &str) -> Option<&Zone> {
        self.zones.iter().find(|z| z.name == name)
    }
}

/// Even-odd point-in-polygon test over an open ring.
pub fn point_in_polygon(ring: &[[f64; 2]], x: f64, y: f64) -> bool {
    let n = ring.len();
    let mut inside = false;
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (xi, yi) = (ring[i][0], ring[i][1]);
        let (xj, yj) = (ring[j][0], ring[j][1]);
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Signed area (positive counter-clockwise).
pub fn polygon_area(ring: &[[f64; 2]]) -> f64 {
    let n = ring.len();
    (0..n)
        .map(|i| {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

fn on_segment(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> bool {
    p[0] >= a[0].min(b[0])
        && p[0] <= a[0].max(b[0])
        && p[1] >= a[1].min(b[1])
        && p[1] <= a[1].max(b[1])
}

/// Whether closed segments p1q1 and p2q2 share a point (touching counts).
pub fn segments_intersect(p1: [f64; 2], q1: [f64; 2], p2: [f64; 2], q2: [f64; 2]) -> bool {
    let (d1, d2) = (orient(p2, q2, p1), orient(p2, q2, q1));
    let (d3, d4) = (orient(p1, q1, p2), orient(p1, q1, q2));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on_segment(p2, q2, p1))
        || (d2 == 0.0 && on_segment(p2, q2, q1))
        || (d3 == 0.0 && on_segment(p1, q1, p2))
        || (d4 == 0.0 && on_segment(p1, q1, q2))
}

/// The first pair of edges (i, j) that intersect, other than adjacent edges at their
/// shared vertex. Edge i runs from vertex i to vertex i + 1 (mod n). Also catches
/// repeated vertices and adjacent edges folding back on each other.
pub fn self_intersection(ring: &[[f64; 2]]) -> Option<(usize, usize)> {
    let n = ring.len();
    let edge = |i: usize| (ring[i], ring[(i + 1) % n]);
    for i in 0..n {
        let (a, b) = edge(i);
        if a == b {
            return Some((i, i));
        }
        for j in i + 1..n {
            let (c, d) = edge(j);
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if adjacent {
                // Adjacent edges share one vertex; they are bad only if collinear and
                // overlapping (folding back).
                let (shared, other_i, other_j) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                let collinear = orient(shared, other_i, other_j) == 0.0;
                let same_side = (other_i[0] - shared[0]) * (other_j[0] - shared[0])
                    + (other_i[1] - shared[1]) * (other_j[1] - shared[1])
                    > 0.0;
                if collinear && same_side {
                    return Some((i, j));
                }
                continue;
            }
            if segments_intersect(a, b, c, d) {
                return Some((i, j));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
site = "t"
[[zones]]
name = "N"
kind = "approach"
approach = "N"
polygon = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0], [0.0, 0.0]]
[[zones]]
name = "cw"
kind = "crosswalk"
polygon = [[0.0, 5.0], [4.0, 5.0], [4.0, 7.0]]
[[count_lines]]
name = "bar"
from = [0.0, 0.0]
to = [4.0, 0.0]
"#;

    #[test]
    fn loads_and_auto_closes() {
        let s = SiteGeometry::from_toml(GOOD, "good.toml").unwrap();
        assert_eq!(s.zones[0].polygon.len(), 4, "closing vertex dropped");
        assert_eq!(s.zones[0].label(), "N");
        assert_eq!(s.zones[1].kind, ZoneKind::Crosswalk);
        assert!(s.zones[0].contains(2.0, 2.0));
        assert!(!s.zones[0].contains(5.0, 2.0));
        // Open and closed spellings are the same geometry (same hash).
        let open = GOOD.replace(", [0.0, 4.0], [0.0, 0.0]]", ", [0.0, 4.0]]");
        assert_eq!(
            SiteGeometry::from_toml(&open, "o").unwrap().sha256(),
            s.sha256()
        );
        let moved = GOOD.replace("[4.0, 7.0]", "[4.0, 8.0]");
        assert_ne!(
            SiteGeometry::from_toml(&moved, "m").unwrap().sha256(),
            s.sha256()
        );
    }

    fn err(text: &str) -> String {
        SiteGeometry::from_toml(text, "bad.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn rejects_bad_site_files() {
        let two = GOOD.replace("[4.0, 5.0], [4.0, 7.0]]", "[4.0, 5.0]]");
        let e = err(&two);
        assert!(
            e.contains("bad.toml") && e.contains("\"cw\"") && e.contains("at least 3"),
            "{e}"
        );

        let bowtie = GOOD.replace(
            "[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0], [0.0, 0.0]]",
            "[[0.0, 0.0], [4.0, 4.0], [4.0, 0.0], [0.0, 4.0]]",
        );
        let e = err(&bowtie);
        assert!(
            e.contains("\"N\"") && e.contains("intersects itself"),
            "{e}"
        );

        let dup = GOOD.replace("name = \"cw\"", "name = \"N\"");
        let e = err(&dup);
        assert!(
            e.contains("duplicate zone name") && e.contains("bad.toml"),
            "{e}"
        );

        let inf = GOOD.replace("[4.0, 7.0]", "[4.0, inf]");
        assert!(err(&inf).contains("not finite"));

        let kind = GOOD.replace("kind = \"crosswalk\"", "kind = \"sidewalk\"");
        assert!(err(&kind).contains("not a valid site file"));

        let flat = GOOD.replace("[4.0, 7.0]", "[8.0, 5.0]");
        assert!(err(&flat).contains("\"cw\""));

        let line = GOOD.replace("to = [4.0, 0.0]", "to = [0.0, 0.0]");
        assert!(err(&line).contains("count line \"bar\""));

        let band = GOOD.replace("to = [4.0, 0.0]", "to = [4.0, 0.0]\nhysteresis_m = -1.0");
        let e = err(&band);
        assert!(
            e.contains("count line \"bar\"") && e.contains("hysteresis_m"),
            "{e}"
        );
    }

    #[test]
    fn segment_intersection_cases() {
        assert!(segments_intersect(
            [0.0, 0.0],
            [2.0, 2.0],
            [0.0, 2.0],
            [2.0, 0.0]
        ));
        assert!(!segments_intersect(
            [0.0, 0.0],
            [1.0, 0.0],
            [0.0, 1.0],
            [1.0, 1.0]
        ));
        assert!(segments_intersect(
            [0.0, 0.0],
            [2.0, 0.0],
            [1.0, 0.0],
            [3.0, 0.0]
        ));
        assert!(segments_intersect(
            [0.0, 0.0],
            [2.0, 0.0],
            [1.0, 0.0],
            [1.0, 5.0]
        ));
        // A square is simple; a repeated vertex is not.
        let sq = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        assert_eq!(self_intersection(&sq), None);
        let rep = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
        assert!(self_intersection(&rep).is_some());
    }
}
