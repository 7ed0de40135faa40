//! Screen-line counts: road users crossing each named count line of a site, by
//! direction, class and interval. Definitions are in `docs/movements.md`; in short:
//!
//! - A line runs from `from` to `to`. A point's **side** is the sign of
//!   cross(to − from, p − from): positive is the line's left (looking from `from`
//!   towards `to`, y-up), negative its right.
//! - **Hysteresis**: a sample is on a side only when it is further than the line's
//!   `hysteresis_m` (default 0.5 m) from the line's infinite extension; samples in
//!   the band in between leave the user's side unchanged. A user's first sample
//!   outside the band sets its side. A crossing is counted when the user's side
//!   changes *and* its path between the last sample on the old side and the first
//!   on the new side meets the line segment itself (a user going round the end of
//!   the line changes side without crossing). So jitter within ±`hysteresis_m` of
//!   the line is never counted, and each real passage is counted once.
//! - Direction `right_to_left` or `left_to_right`; the crossing's time and point are
//!   where that stretch of path first meets the segment (linear in time between
//!   samples).

use std::collections::{BTreeMap, BTreeSet};

use crosswatch_geometry::{CountLine, SiteGeometry};

use crate::pet::Trajectory;

/// The direction a user crossed a count line in, relative to its orientation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum LineDirection {
    /// From the line's left side to its right side.
    LeftToRight,
    /// From the line's right side to its left side.
    RightToLeft,
}

impl LineDirection {
    pub fn as_str(self) -> &'static str {
        match self {
            LineDirection::LeftToRight => "left_to_right",
            LineDirection::RightToLeft => "right_to_left",
        }
    }
}

/// One row of `line_crossings`.
#[derive(Debug, Clone, PartialEq)]
pub struct LineCrossing {
    pub site: String,
    pub line: String,
    pub object_id: i64,
    pub class: String,
    pub direction: LineDirection,
    /// When and where the path met the line.
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

/// Where the path segment a→b meets the segment c→d: (fraction along a→b, point).
fn meet(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> Option<(f64, [f64; 2])> {
    let r = [b[0] - a[0], b[1] - a[1]];
    let s = [d[0] - c[0], d[1] - c[1]];
    let denom = r[0] * s[1] - r[1] * s[0];
    if denom == 0.0 {
        return None; // parallel: such a step never changes side on its own
    }
    let q = [c[0] - a[0], c[1] - a[1]];
    let t = (q[0] * s[1] - q[1] * s[0]) / denom;
    let u = (q[0] * r[1] - q[1] * r[0]) / denom;
    ((0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u))
        .then(|| (t, [a[0] + r[0] * t, a[1] + r[1] * t]))
}

/// The crossings of one trajectory over one line, in time order.
pub fn crossings_of(line: &CountLine, tr: &Trajectory) -> Vec<LineCrossing> {
    let d = [line.to[0] - line.from[0], line.to[1] - line.from[1]];
    let length = d[0].hypot(d[1]);
    let h = line.hysteresis_m();
    let side = |k: usize| {
        let (px, py) = (tr.x_m[k] - line.from[0], tr.y_m[k] - line.from[1]);
        let s = (d[0] * py - d[1] * px) / length; // signed distance, + left
        if s > h {
            Some(Side::Left)
        } else if s < -h {
            Some(Side::Right)
        } else {
            None
        }
    };
    let mut out = Vec::new();
    let mut state: Option<(Side, usize)> = None; // committed side, its last sample
    for k in 0..tr.t_s.len() {
        let Some(now) = side(k) else { continue };
        match state {
            Some((was, anchor)) if was != now => {
                let hit = (anchor..k).find_map(|j| {
                    let a = [tr.x_m[j], tr.y_m[j]];
                    let b = [tr.x_m[j + 1], tr.y_m[j + 1]];
                    meet(a, b, line.from, line.to)
                        .map(|(f, p)| (tr.t_s[j] + f * (tr.t_s[j + 1] - tr.t_s[j]), p))
                });
                if let Some((t_s, p)) = hit {
                    out.push(LineCrossing {
                        site: tr.site.clone(),
                        line: line.name.clone(),
                        object_id: tr.object_id,
                        class: tr.class.clone(),
                        direction: if now == Side::Left {
                            LineDirection::RightToLeft
                        } else {
                            LineDirection::LeftToRight
                        },
                        t_s,
                        x_m: p[0],
                        y_m: p[1],
                    });
                }
                state = Some((now, k));
            }
            _ => state = Some((now, k)),
        }
    }
    out
}

/// Every crossing of every count line of `site` by the site's trajectories, ordered
/// by line (file order), time and object.
pub fn line_crossings(site: &SiteGeometry, trajs: &[Trajectory]) -> Vec<LineCrossing> {
    let mut out = Vec::new();
    for line in &site.count_lines {
        let mut rows: Vec<LineCrossing> = trajs
            .iter()
            .filter(|t| t.site == site.site)
            .flat_map(|t| crossings_of(line, t))
            .collect();
        rows.sort_by(|a, b| a.t_s.total_cmp(&b.t_s).then(a.object_id.cmp(&b.object_id)));
        out.extend(rows);
    }
    out
}

/// One row of `line_counts`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LineCount {
    pub site: String,
    pub line: String,
    pub class: String,
    pub direction: String,
    pub interval_start_s: i64,
    /// Distinct users that crossed in this direction in the interval.
    pub users: i64,
    /// Crossings (a user walking back and forth crosses more than once).
    pub crossings: i64,
}

/// Crossings per line, class, direction and interval of `t_s` (`interval_s`,
/// aligned to the Unix epoch).
pub fn line_counts(crossings: &[LineCrossing], interval_s: f64) -> Vec<LineCount> {
    type Key = (String, String, String, &'static str, i64);
    let mut acc: BTreeMap<Key, (BTreeSet<i64>, i64)> = BTreeMap::new();
    for c in crossings {
        let start = ((c.t_s / interval_s).floor() * interval_s).round() as i64;
        let e = acc
            .entry((
                c.site.clone(),
                c.line.clone(),
                c.class.clone(),
                c.direction.as_str(),
                start,
            ))
            .or_default();
        e.0.insert(c.object_id);
        e.1 += 1;
    }
    acc.into_iter()
        .map(
            |((site, line, class, direction, interval_start_s), (users, n))| LineCount {
                site,
                line,
                class,
                direction: direction.to_owned(),
                interval_start_s,
                users: users.len() as i64,
                crossings: n,
            },
        )
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(points: &[(f64, f64)]) -> Trajectory {
        Trajectory {
            site: "s".into(),
            object_id: 7,
            class: "pedestrian".into(),
            t_s: (0..points.len()).map(|k| k as f64).collect(),
            x_m: points.iter().map(|p| p.0).collect(),
            y_m: points.iter().map(|p| p.1).collect(),
        }
    }

    /// The x axis from (0, 0) to (10, 0): north (+y) is its left.
    fn x_axis(h: Option<f64>) -> CountLine {
        CountLine {
            name: "l".into(),
            from: [0.0, 0.0],
            to: [10.0, 0.0],
            hysteresis_m: h,
        }
    }

    #[test]
    fn a_passage_is_counted_once_despite_jitter() {
        // South to north with jitter of ±0.3 m around the line on the way.
        let t = track(&[
            (5.0, -3.0),
            (5.0, -0.2),
            (5.0, 0.3),
            (5.0, -0.3),
            (5.0, 0.2),
            (5.0, 3.0),
        ]);
        let c = crossings_of(&x_axis(None), &t);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!(c[0].direction, LineDirection::RightToLeft);
        // The first time the path meets the line: between t = 1 (−0.2) and t = 2 (0.3).
        assert!((c[0].t_s - 1.4).abs() < 1e-12, "{}", c[0].t_s);
        assert!((c[0].x_m - 5.0).abs() < 1e-12 && c[0].y_m.abs() < 1e-12);
        // Without hysteresis every jitter is a crossing.
        assert_eq!(crossings_of(&x_axis(Some(0.0)), &t).len(), 3);
    }

    #[test]
    fn back_and_forth_and_round_the_end() {
        // North → south → north: two crossings, one each way.
        let t = track(&[(2.0, 2.0), (2.0, -2.0), (3.0, 2.0)]);
        let dirs: Vec<_> = crossings_of(&x_axis(None), &t)
            .iter()
            .map(|c| c.direction)
            .collect();
        assert_eq!(
            dirs,
            vec![LineDirection::LeftToRight, LineDirection::RightToLeft]
        );
        // Round the end of the line (x > 10): side changes, no crossing.
        let round = track(&[(8.0, 2.0), (12.0, 2.0), (12.0, -2.0), (8.0, -2.0)]);
        assert!(crossings_of(&x_axis(None), &round).is_empty());
        // Starting inside the band and leaving it is not a crossing.
        let start = track(&[(5.0, 0.1), (5.0, -0.4), (5.0, -3.0)]);
        assert!(crossings_of(&x_axis(None), &start).is_empty());
    }

    #[test]
    fn counts_distinct_users_and_crossings() {
        let mut a = track(&[(2.0, 2.0), (2.0, -2.0), (3.0, 2.0), (3.0, -2.0)]);
        a.t_s = vec![0.0, 100.0, 200.0, 1000.0];
        let mut b = track(&[(4.0, 2.0), (4.0, -2.0)]);
        b.object_id = 8;
        let c: Vec<LineCrossing> = [a, b]
            .iter()
            .flat_map(|t| crossings_of(&x_axis(None), t))
            .collect();
        let n = line_counts(&c, 900.0);
        let rows: Vec<(&str, i64, i64, i64)> = n
            .iter()
            .map(|r| {
                (
                    r.direction.as_str(),
                    r.interval_start_s,
                    r.users,
                    r.crossings,
                )
            })
            .collect();
        // a: l→r at 50, r→l at 150, l→r at 600 (interval 0); b: l→r at 0.5.
        assert_eq!(
            rows,
            vec![("left_to_right", 0, 2, 3), ("right_to_left", 0, 1, 1)]
        );
    }
}
