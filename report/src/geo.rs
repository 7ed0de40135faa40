//! GeoJSON of the occupancy grid, in the site's metric frame or in WGS84.
//!
//! # Geo-reference
//!
//! A [`GeoReference`] places the site's metric frame on the Earth as a local tangent
//! plane: the site origin (0, 0) is at (`origin_lat_deg`, `origin_lon_deg`), and
//! `bearing_deg` is the bearing of the site's **+y axis, measured clockwise from
//! true north** (0: +y points north and +x east; 90: +y points east and +x south).
//! A point (x, y) is first rotated into east/north metres,
//!
//! ```text
//! east  = x·cos β + y·sin β
//! north = −x·sin β + y·cos β
//! ```
//!
//! then converted to degrees with the WGS84 radii of curvature at the origin's
//! latitude φ (a = 6 378 137 m, e² = 6.694 379 990 14 × 10⁻³):
//!
//! ```text
//! M = a(1 − e²) / (1 − e² sin²φ)^{3/2}   (meridian)     Δlat = north / M
//! N = a / (1 − e² sin²φ)^{1/2}           (prime vertical) Δlon = east / (N cos φ)
//! ```
//!
//! The tangent-plane error grows with the square of the distance from the origin:
//! well under a centimetre across an intersection, ≈ 1 cm at 1 km.

use crosswatch_query::Session;
use crosswatch_schema::RoadUserClass;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};

use crate::data;
use crate::{ReportError, Result};

/// WGS84 semi-major axis, m.
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS84 first eccentricity squared.
pub const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// Where the site's metric frame is on the Earth (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoReference {
    /// WGS84 latitude of the site origin, degrees north.
    pub origin_lat_deg: f64,
    /// WGS84 longitude of the site origin, degrees east.
    pub origin_lon_deg: f64,
    /// Bearing of the site's +y axis, degrees clockwise from true north.
    pub bearing_deg: f64,
}

impl GeoReference {
    /// Checks the values: finite, latitude within ±89.9° (the tangent plane
    /// degenerates at the poles), longitude within ±180°.
    pub fn check(&self) -> Result<()> {
        let bad = |problem: String| Err(ReportError::invalid("geo-reference", problem));
        if ![self.origin_lat_deg, self.origin_lon_deg, self.bearing_deg]
            .iter()
            .all(|v| v.is_finite())
        {
            return bad(format!("has a non-finite value: {self:?}"));
        }
        if self.origin_lat_deg.abs() > 89.9 {
            return bad(format!(
                "origin latitude {} ° is outside ±89.9 °",
                self.origin_lat_deg
            ));
        }
        if self.origin_lon_deg.abs() > 180.0 {
            return bad(format!(
                "origin longitude {} ° is outside ±180 °",
                self.origin_lon_deg
            ));
        }
        Ok(())
    }

    /// (east, north) metres of a site point.
    pub fn east_north_m(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let (s, c) = self.bearing_deg.to_radians().sin_cos();
        (x_m * c + y_m * s, -x_m * s + y_m * c)
    }

    /// (longitude, latitude) in degrees of a site point — GeoJSON's order.
    pub fn lon_lat_deg(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let (east, north) = self.east_north_m(x_m, y_m);
        let phi = self.origin_lat_deg.to_radians();
        let w = 1.0 - WGS84_E2 * phi.sin().powi(2);
        let meridian_m = WGS84_A_M * (1.0 - WGS84_E2) / w.powf(1.5);
        let prime_vertical_m = WGS84_A_M / w.sqrt();
        (
            self.origin_lon_deg + (east / (prime_vertical_m * phi.cos())).to_degrees(),
            self.origin_lat_deg + (north / meridian_m).to_degrees(),
        )
    }
}

/// The occupancy cells of `site` (every class of the session's formula version) as a
/// GeoJSON FeatureCollection: one Polygon feature per non-empty cell, its ring
/// closed (first vertex = last) and counter-clockwise, with properties
/// `cell_x`, `cell_y`, `cell_m`, `users`, `observations` (all classes) and
/// `users_CLASS`, `observations_CLASS` for each of the four classes (0 when absent).
///
/// Without a geo-reference the coordinates are the site's metres (x, y) — not
/// RFC 7946 WGS84, so say so to the GIS that reads them; with one they are
/// (longitude, latitude) degrees. The collection's foreign member `crosswatch`
/// records the site, formula version, frame (`site_metres` or `wgs84`), cell size
/// and geo-reference; `bbox` is in the coordinates' frame.
pub async fn geojson(
    session: &Session,
    site: &str,
    georef: Option<&GeoReference>,
) -> Result<Value> {
    if let Some(g) = georef {
        g.check()?;
    }
    let version = data::derived_version(session)?;
    let grid = data::load_grid(session, site, None, None).await?;
    if grid.cells.is_empty() {
        return Err(data::no_data(session, site, "no occupancy cells").await);
    }
    let c = grid.cell_m;
    let to = |x: f64, y: f64| -> [f64; 2] {
        match georef {
            Some(g) => {
                let (lon, lat) = g.lon_lat_deg(x, y);
                [lon, lat]
            }
            None => [x, y],
        }
    };
    let mut bbox = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut features = Vec::with_capacity(grid.cells.len());
    for (&(cx, cy), counts) in &grid.cells {
        let (x0, y0) = (cx as f64 * c, cy as f64 * c);
        let (x1, y1) = ((cx + 1) as f64 * c, (cy + 1) as f64 * c);
        let ring = [to(x0, y0), to(x1, y0), to(x1, y1), to(x0, y1), to(x0, y0)];
        for p in &ring {
            bbox[0] = bbox[0].min(p[0]);
            bbox[1] = bbox[1].min(p[1]);
            bbox[2] = bbox[2].max(p[0]);
            bbox[3] = bbox[3].max(p[1]);
        }
        let mut props = Map::new();
        props.insert("cell_x".into(), json!(cx));
        props.insert("cell_y".into(), json!(cy));
        props.insert("cell_m".into(), json!(c));
        props.insert("users".into(), json!(counts.users.iter().sum::<u64>()));
        props.insert(
            "observations".into(),
            json!(counts.observations.iter().sum::<u64>()),
        );
        for class in RoadUserClass::ALL {
            let k = data::class_index(class);
            props.insert(format!("users_{class}"), json!(counts.users[k]));
            props.insert(
                format!("observations_{class}"),
                json!(counts.observations[k]),
            );
        }
        features.push(json!({
            "type": "Feature",
            "id": format!("{cx},{cy}"),
            "geometry": { "type": "Polygon", "coordinates": [ring] },
            "properties": Value::Object(props),
        }));
    }
    Ok(json!({
        "type": "FeatureCollection",
        "bbox": bbox,
        "crosswatch": {
            "site": site,
            "formula_version": version,
            "frame": if georef.is_some() { "wgs84" } else { "site_metres" },
            "cell_m": c,
            "georeference": georef,
            "bearing": "of the site's +y axis, degrees clockwise from true north",
        },
        "features": features,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bearing_rotates_the_frame_clockwise() {
        let g = GeoReference {
            origin_lat_deg: 0.0,
            origin_lon_deg: 0.0,
            bearing_deg: 90.0,
        };
        let (e, n) = g.east_north_m(0.0, 1.0);
        assert!((e - 1.0).abs() < 1e-12 && n.abs() < 1e-12);
        let (e, n) = g.east_north_m(1.0, 0.0);
        assert!(e.abs() < 1e-12 && (n + 1.0).abs() < 1e-12);
    }
}
