//! GeoJSON parsed back: closed counter-clockwise cells whose counts add up to the
//! grid's; the WGS84 tangent-plane conversion against known values.

use crosswatch_report::{GeoReference, geojson};
use serde_json::Value;

use crate::*;

#[test]
fn a_kilometre_north_is_about_nine_thousandths_of_a_degree() {
    for lat in [0.0, 45.0, -36.85] {
        let g = GeoReference {
            origin_lat_deg: lat,
            origin_lon_deg: 174.76,
            bearing_deg: 0.0,
        };
        let (lon, lat1) = g.lon_lat_deg(0.0, 1000.0);
        assert!((lat1 - lat - 0.009).abs() < 5e-5, "Δlat {}", lat1 - lat);
        assert!(lat1 > lat, "north");
        assert_eq!(lon, 174.76);
    }
    // Exact values from the WGS84 radii of curvature (a = 6378137 m,
    // e² = 0.00669437999014): M(45°) = 6 367 381.8 m, N(45°)·cos 45° = 4 517 590.9 m.
    let g = GeoReference {
        origin_lat_deg: 45.0,
        origin_lon_deg: 10.0,
        bearing_deg: 0.0,
    };
    let (_, lat) = g.lon_lat_deg(0.0, 1000.0);
    assert!((lat - 45.0 - 0.008_998_326_340_746_914).abs() < 1e-12);
    let (lon, lat) = g.lon_lat_deg(1000.0, 0.0);
    assert!((lon - 10.0 - 0.012_682_817_246_983_89).abs() < 1e-12 && lat == 45.0);
    // Bearing: the site's +y axis points this many degrees clockwise from north.
    let east = GeoReference {
        bearing_deg: 90.0,
        ..g
    };
    let (lon, lat) = east.lon_lat_deg(0.0, 1000.0);
    assert!((lon - 10.0 - 0.012_682_817_246_983_89).abs() < 1e-9 && (lat - 45.0).abs() < 1e-12);
    let south = GeoReference {
        bearing_deg: 180.0,
        ..g
    };
    let (_, lat) = south.lon_lat_deg(0.0, 1000.0);
    assert!((lat - 45.0 + 0.008_998_326_340_746_914).abs() < 1e-12);
}

/// Shoelace area of a closed ring (positive: counter-clockwise).
fn signed_area(ring: &[Value]) -> f64 {
    ring.windows(2)
        .map(|w| {
            let (a, b) = (&w[0], &w[1]);
            a[0].as_f64().unwrap() * b[1].as_f64().unwrap()
                - b[0].as_f64().unwrap() * a[1].as_f64().unwrap()
        })
        .sum::<f64>()
        / 2.0
}

fn check_collection(v: &Value, session: &Session) {
    assert_eq!(v["type"], "FeatureCollection");
    let features = v["features"].as_array().unwrap();
    let b = sql(
        session,
        "SELECT class, sum(users) AS users, sum(observations) AS obs \
         FROM occupancy_grid WHERE site = 'crossroads' GROUP BY class",
    );
    let (cls, users, obs) = (strs(&b, "class"), i64s(&b, "users"), i64s(&b, "obs"));
    let b = sql(
        session,
        "SELECT count(*) AS n FROM (SELECT DISTINCT cell_x, cell_y FROM occupancy_grid WHERE site = 'crossroads')",
    );
    assert_eq!(features.len() as i64, i64s(&b, "n")[0].unwrap());
    let mut total_users = 0;
    for f in features {
        assert_eq!(f["type"], "Feature");
        assert_eq!(f["geometry"]["type"], "Polygon");
        let rings = f["geometry"]["coordinates"].as_array().unwrap();
        assert_eq!(rings.len(), 1);
        let ring = rings[0].as_array().unwrap();
        assert_eq!(ring.len(), 5);
        assert_eq!(ring[0], ring[4], "closed ring");
        assert!(signed_area(ring) > 0.0, "counter-clockwise");
        let p = &f["properties"];
        let per_class: u64 = RoadUserClass::ALL
            .iter()
            .map(|c| p[format!("users_{c}")].as_u64().unwrap())
            .sum();
        assert_eq!(p["users"].as_u64().unwrap(), per_class);
        total_users += per_class;
    }
    assert_eq!(
        total_users as i64,
        users.iter().map(|u| u.unwrap()).sum::<i64>()
    );
    for k in 0..cls.len() {
        let u: u64 = features
            .iter()
            .map(|f| {
                f["properties"][format!("users_{}", cls[k])]
                    .as_u64()
                    .unwrap()
            })
            .sum();
        let o: u64 = features
            .iter()
            .map(|f| {
                f["properties"][format!("observations_{}", cls[k])]
                    .as_u64()
                    .unwrap()
            })
            .sum();
        assert_eq!(
            (u as i64, o as i64),
            (users[k].unwrap(), obs[k].unwrap()),
            "{}",
            cls[k]
        );
    }
}

#[test]
fn cells_are_closed_polygons_whose_counts_add_up() {
    let (_d, _store, session) = derived(&[("crossroads", crossroads()), ("star", star())]);
    let (_keep, dir) = samples_dir();

    let v = rt()
        .block_on(geojson(&session, "crossroads", None))
        .unwrap();
    let text = serde_json::to_string(&v).unwrap();
    std::fs::write(dir.join("crossroads_cells.geojson"), &text).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    check_collection(&v, &session);
    assert_eq!(v["crosswatch"]["frame"], "site_metres");
    // In metres each ring is its cell: corner (cell_x·c, cell_y·c), area c².
    for f in v["features"].as_array().unwrap() {
        let c = f["properties"]["cell_m"].as_f64().unwrap();
        let ring = f["geometry"]["coordinates"][0].as_array().unwrap();
        assert_eq!(
            ring[0][0].as_f64().unwrap(),
            f["properties"]["cell_x"].as_f64().unwrap() * c
        );
        assert_eq!(
            ring[0][1].as_f64().unwrap(),
            f["properties"]["cell_y"].as_f64().unwrap() * c
        );
        assert!((signed_area(ring) - c * c).abs() < 1e-9);
    }

    let g = GeoReference {
        origin_lat_deg: -36.8485,
        origin_lon_deg: 174.7633,
        bearing_deg: 30.0,
    };
    let v = rt()
        .block_on(geojson(&session, "crossroads", Some(&g)))
        .unwrap();
    let text = serde_json::to_string(&v).unwrap();
    std::fs::write(dir.join("crossroads_cells_wgs84.geojson"), &text).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    check_collection(&v, &session);
    assert_eq!(v["crosswatch"]["frame"], "wgs84");
    for f in v["features"].as_array().unwrap() {
        let c = f["properties"]["cell_m"].as_f64().unwrap();
        let (cx, cy) = (
            f["properties"]["cell_x"].as_f64().unwrap(),
            f["properties"]["cell_y"].as_f64().unwrap(),
        );
        let ring = f["geometry"]["coordinates"][0].as_array().unwrap();
        let (lon, lat) = g.lon_lat_deg(cx * c, cy * c);
        let close = |a: &Value, b: f64| (a.as_f64().unwrap() - b).abs() < 1e-12;
        assert!(
            close(&ring[0][0], lon) && close(&ring[0][1], lat),
            "{ring:?} vs {lon}, {lat}"
        );
        // Within 100 m of the origin (the scene spans ±40 m).
        assert!((lat - g.origin_lat_deg).abs() < 0.001 && (lon - g.origin_lon_deg).abs() < 0.0015);
    }
    let bbox = v["bbox"].as_array().unwrap();
    assert!(bbox[0].as_f64() < bbox[2].as_f64() && bbox[1].as_f64() < bbox[3].as_f64());

    let bad = GeoReference {
        origin_lat_deg: 91.0,
        ..g
    };
    let e = rt()
        .block_on(geojson(&session, "crossroads", Some(&bad)))
        .unwrap_err();
    assert!(e.to_string().contains("latitude"), "{e}");
}
