//! The site views on real data: the PETS 2009 S2.L1 world ground truth derived with
//! the scene's site file (`examples/pets2009/site.toml`), checked against zones and
//! crossings computed here, independently, from the CSV; and the zone picture that
//! shows the zones on the scene (written to the test's temp dir; `scripts/demo.sh`
//! writes it to `crosswatch-export/pets_zones.png`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::*;

fn repo(relative: &str) -> PathBuf {
    Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join(relative)
}

/// A zone of the site file, read with the TOML crate only.
struct Zone {
    name: String,
    kind: String,
    label: String,
    ring: Vec<[f64; 2]>,
}

/// The zones and the count-line names of a site file.
fn zones(site_file: &Path) -> (Vec<Zone>, Vec<String>) {
    let v: toml::Table = toml::from_str(&std::fs::read_to_string(site_file).unwrap()).unwrap();
    let pt = |p: &toml::Value| [p[0].as_float().unwrap(), p[1].as_float().unwrap()];
    let zones = v
        .get("zones")
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .map(|z| {
            let name = z["name"].as_str().unwrap().to_owned();
            Zone {
                label: z
                    .get("approach")
                    .and_then(|a| a.as_str())
                    .unwrap_or(&name)
                    .to_owned(),
                name,
                kind: z["kind"].as_str().unwrap().to_owned(),
                ring: z["polygon"].as_array().unwrap().iter().map(pt).collect(),
            }
        })
        .collect();
    let lines = v
        .get("count_lines")
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["name"].as_str().unwrap().to_owned())
        .collect();
    (zones, lines)
}

/// Even–odd rule.
fn inside(ring: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut c = false;
    let mut j = ring.len() - 1;
    for i in 0..ring.len() {
        let (a, b) = (ring[i], ring[j]);
        if (a[1] > p[1]) != (b[1] > p[1])
            && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0]
        {
            c = !c;
        }
        j = i;
    }
    c
}

/// The CSV's tracks: id → samples (x, y) in time order.
fn csv_tracks() -> BTreeMap<i64, Vec<[f64; 2]>> {
    let text = std::fs::read_to_string(shared_data("pets2009/s2l1_world_gt.csv")).unwrap();
    let mut rows: Vec<(i64, f64, [f64; 2])> = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f[1], "pedestrian");
            let n = |i: usize| f[i].parse::<f64>().unwrap();
            (f[0].parse().unwrap(), n(2), [n(3), n(4)])
        })
        .collect();
    rows.sort_by(|a, b| (a.0, a.1).partial_cmp(&(b.0, b.1)).unwrap());
    let mut out: BTreeMap<i64, Vec<[f64; 2]>> = BTreeMap::new();
    for (id, _, p) in rows {
        out.entry(id).or_default().push(p);
    }
    out
}

/// Runs (zone index, first, last sample) of consecutive samples in one of `zs`.
fn runs(track: &[[f64; 2]], zs: &[&Zone]) -> Vec<(usize, usize, usize)> {
    let mut out: Vec<(usize, usize, usize)> = Vec::new();
    let mut prev = None;
    for (k, &p) in track.iter().enumerate() {
        let z = zs.iter().position(|z| inside(&z.ring, p));
        match (z, prev) {
            (Some(z), Some(q)) if z == q => out.last_mut().unwrap().2 = k,
            (Some(z), _) => out.push((z, k, k)),
            _ => {}
        }
        prev = z;
    }
    out
}

fn s(v: &serde_json::Value, k: &str) -> String {
    v[k].as_str()
        .unwrap_or_else(|| panic!("{k} in {v}"))
        .to_owned()
}

#[test]
fn pets_pedestrians_move_through_the_scene_zones() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let site_file = repo("examples/pets2009/site.toml");
    import_pets(&store, "2009-03-31T12:00:00Z");
    let out = ok(&crosswatch(
        &store,
        &["derive", "--site", site_file.to_str().unwrap()],
    ));
    assert!(
        out.contains("movements") && out.contains("line_counts"),
        "{out}"
    );

    // The zone picture, with the trajectories under it, for a reader to look at.
    let png = dir.path().join("pets_zones.png");
    let camera = repo("examples/pets2009/view001.toml");
    let video = shared_data("video/vtest.avi");
    let out = ok(&crosswatch(
        &store,
        &[
            "report",
            "zones",
            "--site",
            site_file.to_str().unwrap(),
            "--over",
            camera.to_str().unwrap(),
            "--background",
            video.to_str().unwrap(),
            "--trajectories",
            "--out",
            png.to_str().unwrap(),
        ],
    ));
    assert!(out.contains("7 of 7 zones drawn"), "{out}");
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");

    // Store object ids ↔ CSV track ids, by each object's first position.
    let tracks = csv_tracks();
    let firsts = query_json(
        &store,
        "SELECT object_id, first_value(x_m ORDER BY t_s) AS x0, first_value(y_m ORDER BY t_s) AS y0 \
         FROM positions GROUP BY object_id",
    );
    let mut track_of: BTreeMap<i64, i64> = BTreeMap::new();
    for r in &firsts {
        let p = [r["x0"].as_f64().unwrap(), r["y0"].as_f64().unwrap()];
        let id = tracks
            .iter()
            .find(|(_, t)| (t[0][0] - p[0]).abs() < 1e-9 && (t[0][1] - p[1]).abs() < 1e-9)
            .map(|(id, _)| *id)
            .unwrap_or_else(|| panic!("no CSV track starts at {p:?}"));
        track_of.insert(r["object_id"].as_i64().unwrap(), id);
    }
    assert_eq!(track_of.len(), 19);

    let (zs, lines) = zones(&site_file);
    let legs: Vec<&Zone> = zs
        .iter()
        .filter(|z| z.kind == "approach" || z.kind == "exit")
        .collect();
    let crosswalks: Vec<&Zone> = zs.iter().filter(|z| z.kind == "crosswalk").collect();
    let rows = query_json(
        &store,
        "SELECT object_id, class, origin, destination, movement, turn FROM movements \
         ORDER BY object_id, t_enter_s",
    );
    let mut leg_movement: BTreeMap<i64, (String, String, String)> = BTreeMap::new();
    let mut crossings: BTreeMap<(i64, String), usize> = BTreeMap::new();
    for r in &rows {
        assert_eq!(s(r, "class"), "pedestrian", "{r}");
        let id = track_of[&r["object_id"].as_i64().unwrap()];
        if s(r, "turn") == "crossing" {
            *crossings.entry((id, s(r, "movement"))).or_default() += 1;
        } else {
            let old = leg_movement.insert(id, (s(r, "origin"), s(r, "destination"), s(r, "turn")));
            assert!(old.is_none(), "track {id}: two leg movements");
        }
    }

    // Origins and destinations: the first and last in-zone positions, computed here.
    let label_zone = |label: &str| legs.iter().find(|z| z.label == label).unwrap();
    for (id, t) in &tracks {
        let in_leg: Vec<[f64; 2]> = t
            .iter()
            .copied()
            .filter(|&p| legs.iter().any(|z| inside(&z.ring, p)))
            .collect();
        let visits = runs(t, &legs).len();
        match leg_movement.get(id) {
            Some((origin, destination, _)) => {
                assert!(
                    inside(&label_zone(origin.as_str()).ring, in_leg[0]),
                    "track {id}: first in-zone position {:?} not in origin {origin}",
                    in_leg[0]
                );
                let last = *in_leg.last().unwrap();
                assert!(
                    inside(&label_zone(destination.as_str()).ring, last),
                    "track {id}: last in-zone position {last:?} not in destination {destination}"
                );
                assert!(visits >= 2);
            }
            None => assert!(
                visits < 2,
                "track {id} visits {visits} legs but has no movement"
            ),
        }
    }

    // Crossings: the in-zone runs whose entry and exit points lie at least half the
    // crossing zone's length apart along its longest edge.
    let mut expected: BTreeMap<(i64, String), usize> = BTreeMap::new();
    for (id, t) in &tracks {
        for (z, k0, k1) in runs(t, &crosswalks) {
            let ring = &crosswalks[z].ring;
            let n = ring.len();
            let edge = (0..n)
                .map(|i| {
                    [
                        ring[(i + 1) % n][0] - ring[i][0],
                        ring[(i + 1) % n][1] - ring[i][1],
                    ]
                })
                .max_by(|a, b| a[0].hypot(a[1]).total_cmp(&b[0].hypot(b[1])))
                .unwrap();
            let l = edge[0].hypot(edge[1]);
            let along = |p: [f64; 2]| (p[0] * edge[0] + p[1] * edge[1]) / l;
            let proj: Vec<f64> = ring.iter().map(|&p| along(p)).collect();
            let length = proj.iter().copied().fold(f64::MIN, f64::max)
                - proj.iter().copied().fold(f64::MAX, f64::min);
            let (a, b) = (t[k0.saturating_sub(1)], t[(k1 + 1).min(t.len() - 1)]);
            if (along(b) - along(a)).abs() >= 0.5 * length {
                *expected
                    .entry((*id, crosswalks[z].label.clone()))
                    .or_default() += 1;
            }
        }
    }
    assert_eq!(crossings, expected);

    // By eye on the zone picture: 10 and 16 walk along the road from the right edge
    // out at the left edge, traversing the road walkway; 11 and 12 come in at the
    // right edge, walk up the branch road towards the building and come back out at
    // the right edge (a u-turn); 6 comes in at the left edge and walks up into the
    // branch road (and back out of it before the video ends); 4 comes in at the
    // lawn's bottom edge and cuts across the lawn.
    let m = |id: i64| {
        leg_movement
            .get(&id)
            .map(|(o, d, t)| format!("{o}→{d} {t}"))
    };
    // (10's turn is not checked: its entry heading, one step of a pedestrian, is
    // 61° off its path; 16 walks straight.)
    assert!(
        m(10).is_some_and(|s| s.starts_with("right→left ")),
        "{:?}",
        m(10)
    );
    assert_eq!(m(16).as_deref(), Some("right→left through"));
    assert_eq!(m(11).as_deref(), Some("right→right u_turn"));
    assert_eq!(m(12).as_deref(), Some("right→right u_turn"));
    assert!(
        m(6).is_some_and(|s| s.starts_with("left→branch ")),
        "{:?}",
        m(6)
    );
    for id in [10, 16] {
        assert_eq!(
            crossings.get(&(id, String::from("road walkway"))),
            Some(&1),
            "{id}"
        );
    }
    assert_eq!(crossings.get(&(4, String::from("lawn path"))), Some(&1));

    // The lamp-post screen line: everyone walking right → left crosses it right_to_left,
    // 6 on its way to the branch road left_to_right.
    assert_eq!(lines, vec!["lamp post".to_owned()]);
    let lc = query_json(
        &store,
        "SELECT object_id, direction FROM line_crossings WHERE line = 'lamp post'",
    );
    let crossed: BTreeSet<(i64, String)> = lc
        .iter()
        .map(|r| {
            (
                track_of[&r["object_id"].as_i64().unwrap()],
                s(r, "direction"),
            )
        })
        .collect();
    let right_to_left: Vec<i64> = leg_movement
        .iter()
        .filter(|(_, (o, d, _))| o == "right" && d == "left")
        .map(|(id, _)| *id)
        .collect();
    assert!(right_to_left.len() >= 4, "{right_to_left:?}");
    for id in right_to_left {
        assert!(
            crossed.contains(&(id, String::from("right_to_left"))),
            "track {id}"
        );
    }
    assert!(crossed.contains(&(6, String::from("left_to_right"))));

    // Conflicts (pedestrians passing close) carry the junction's name exactly when
    // they lie in it.
    let junction = zs.iter().find(|z| z.kind == "conflict_area").unwrap();
    for r in query_json(&store, "SELECT x_m, y_m, zone FROM conflicts") {
        let p = [r["x_m"].as_f64().unwrap(), r["y_m"].as_f64().unwrap()];
        let labelled = r["zone"].as_str() == Some(junction.name.as_str());
        assert_eq!(labelled, inside(&junction.ring, p), "{r}");
        assert!(labelled || r["zone"].is_null(), "{r}");
    }
}
