//! CLEAR MOT and identity (IDF1) metrics.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;

use crate::error::Result;
use crate::mot::{MotBox, iou};
use crate::sparse::{Edge, assign_by_component, candidate_pairs};

/// Result of [`evaluate`]: counts and scores of one sequence.
///
/// Ratios whose denominator is zero (e.g. MOTA without ground truth,
/// precision without predictions) are `NaN`; [`MotMetrics::to_json`] writes
/// them as `null` and the [`Display`](fmt::Display) table as `n/a`.
#[derive(Debug, Clone, PartialEq)]
pub struct MotMetrics {
    /// IoU threshold used for matching (a pair matches when IoU ≥ this).
    pub iou_threshold: f64,
    /// Frames that hold at least one ground-truth or predicted box.
    pub num_frames: u64,
    /// Ground-truth boxes ("GT", MOTA's denominator).
    pub num_gt: u64,
    /// Predicted boxes.
    pub num_predictions: u64,
    /// Distinct ground-truth ids.
    pub num_gt_ids: u64,
    /// Distinct predicted ids.
    pub num_pred_ids: u64,
    /// Matched (GT, prediction) pairs, ID switches included ("TP").
    pub true_positives: u64,
    /// Unmatched predictions ("FP").
    pub false_positives: u64,
    /// Unmatched ground-truth boxes ("FN", misses).
    pub false_negatives: u64,
    /// ID switches ("IDSW"): a GT id matched to a different predicted id
    /// than at its previous match, also when frames without a match lie between.
    pub id_switches: u64,
    /// Fragmentations: times a GT track goes from matched to unmatched and
    /// is matched again later (gaps inside its matched span).
    pub fragmentations: u64,
    /// GT ids matched in ≥ 80 % of the frames they appear in.
    pub mostly_tracked: u64,
    /// GT ids that are neither mostly tracked nor mostly lost.
    pub partially_tracked: u64,
    /// GT ids matched in ≤ 20 % of the frames they appear in.
    pub mostly_lost: u64,
    /// MOTA = 1 − (FN + FP + IDSW) / GT. Can be negative.
    pub mota: f64,
    /// MOTP as **mean IoU of the matched pairs** (1 = perfect), the
    /// MOTChallenge devkit's convention (which prints it in %).
    pub motp: f64,
    /// 1 − [`motp`](Self::motp): the mean IoU *distance* of matched pairs
    /// (0 = perfect) — what py-motmetrics reports as `motp`.
    pub motp_distance: f64,
    /// TP / (TP + FP).
    pub precision: f64,
    /// TP / GT.
    pub recall: f64,
    /// 1 − recall = FN / GT.
    pub miss_rate: f64,
    /// The thesis's "FPPI": FP / (TP + FP), i.e. the fraction of predictions
    /// that are false positives (= 1 − precision). Not false positives per image.
    pub fppi: f64,
    /// Identity true positives: box pairs (IoU ≥ threshold) whose ids are
    /// paired by the global one-to-one id assignment maximising IDTP.
    pub idtp: u64,
    /// Identity false positives: predicted boxes − IDTP.
    pub idfp: u64,
    /// Identity false negatives: GT boxes − IDTP.
    pub idfn: u64,
    /// IDF1 = 2·IDTP / (2·IDTP + IDFP + IDFN).
    pub idf1: f64,
    /// Identity precision IDTP / (IDTP + IDFP).
    pub idp: f64,
    /// Identity recall IDTP / (IDTP + IDFN).
    pub idr: f64,
}

/// Per-GT-id bookkeeping for mostly tracked / lost and fragmentations.
#[derive(Default)]
struct TrackStats {
    occurrences: u64,
    matched: u64,
    ever_matched: bool,
    in_gap: bool,
    fragmentations: u64,
}

impl TrackStats {
    fn hit(&mut self) {
        self.occurrences += 1;
        self.matched += 1;
        if self.in_gap {
            self.fragmentations += 1;
            self.in_gap = false;
        }
        self.ever_matched = true;
    }

    fn miss(&mut self) {
        self.occurrences += 1;
        if self.ever_matched {
            self.in_gap = true;
        }
    }
}

/// `num / den`, `NaN` when `den` is 0.
fn ratio(num: u64, den: u64) -> f64 {
    if den == 0 {
        f64::NAN
    } else {
        num as f64 / den as f64
    }
}

/// Evaluates predicted tracks against ground truth with CLEAR MOT and
/// identity metrics, following py-motmetrics (`MOTAccumulator` with an IoU
/// distance) and the MOTChallenge devkit.
///
/// Frames are processed in increasing order; only frames that hold a GT or
/// predicted box are visited. In each frame:
///
/// 1. Correspondences from the previously visited frame are kept: a GT id
///    matched to predicted id `h` there is matched to `h` again if `h` is
///    present and their IoU ≥ `iou_threshold`.
/// 2. The remaining boxes are matched with the Hungarian algorithm on cost
///    1 − IoU, allowing only pairs with IoU ≥ `iou_threshold`; the number of
///    matches is maximised first, then the total cost minimised.
/// 3. A match in step 2 is an ID switch if the GT id's most recent match (in
///    any earlier frame, gaps included) was to a different predicted id.
///
/// Unmatched GT boxes are false negatives, unmatched predictions false
/// positives. IDF1 uses a global one-to-one assignment between GT ids and
/// predicted ids maximising IDTP, where a (GT id, predicted id) pair scores
/// one per frame in which their boxes have IoU ≥ `iou_threshold`.
///
/// A pair exactly at the threshold matches. IoU is compared as
/// `iou >= iou_threshold` (py-motmetrics compares `1 − iou <= 1 − threshold`,
/// which can differ in the last bit). A NaN threshold matches nothing.
///
/// Every box is used: filter out GT entries flagged "do not consider"
/// (`score == 0`) beforehand if wanted. Ids should be unique within a frame
/// (as MOTChallenge requires); duplicates give well-defined but not
/// meaningful numbers.
///
/// Mostly tracked / lost use ≥ 80 % / ≤ 20 % of a GT id's frames matched
/// (py-motmetrics: ≥ 0.8 / < 0.2; TrackEval: > 0.8 / < 0.2).
///
/// Memory follows the pairs of boxes that overlap, not the product of the box counts; a
/// frame (or a group of mutually overlapping boxes) too dense to solve is an
/// [`EvalError::TooDense`] naming the frame.
pub fn evaluate(gt: &[MotBox], pred: &[MotBox], iou_threshold: f64) -> Result<MotMetrics> {
    // IoU > 0 needs the boxes to intersect; a threshold ≤ 0 lets any pair match (NaN:
    // nothing matches).
    let reach = if iou_threshold > 0.0 || iou_threshold.is_nan() {
        0.0
    } else {
        f64::INFINITY
    };
    Ok(clear_mot(gt, pred, iou_threshold, reach, iou)?.0)
}

/// Something tracked: a frame number, an id (a box, a ground point) and its extent.
pub(crate) trait Tracked {
    fn frame(&self) -> u32;
    fn id(&self) -> i64;
    /// `[x_min, y_min, x_max, y_max]`.
    fn extent(&self) -> [f64; 4];
}

impl Tracked for MotBox {
    fn frame(&self) -> u32 {
        self.frame
    }
    fn id(&self) -> i64 {
        self.id
    }
    fn extent(&self) -> [f64; 4] {
        [
            self.left_px,
            self.top_px,
            self.left_px + self.width_px,
            self.top_px + self.height_px,
        ]
    }
}

/// The CLEAR MOT / identity machinery of [`evaluate`] for any similarity: a pair
/// matches when `similarity ≥ threshold`, the Hungarian cost is `1 − similarity`
/// (so a similarity may be negative, e.g. minus a distance) and `motp` is the mean
/// similarity of matched pairs. Also returns the similarity of every match.
///
/// `reach` bounds the similarity by the entries' extents: a pair whose extents, each grown
/// by `reach` on every side, do not intersect never reaches the threshold (infinite: no
/// bound). Errs when one frame or one group of possible matches is too dense to solve
/// (see [`crate::sparse`]).
pub(crate) fn clear_mot<T: Tracked>(
    gt: &[T],
    pred: &[T],
    iou_threshold: f64,
    reach: f64,
    similarity: impl Fn(&T, &T) -> f64,
) -> Result<(MotMetrics, Vec<f64>)> {
    let mut frames: BTreeMap<u32, (Vec<&T>, Vec<&T>)> = BTreeMap::new();
    for b in gt {
        frames.entry(b.frame()).or_default().0.push(b);
    }
    for b in pred {
        frames.entry(b.frame()).or_default().1.push(b);
    }

    // GT id -> (predicted id, frame) of its most recent match.
    let mut last_match: HashMap<i64, (i64, u32)> = HashMap::new();
    let mut tracks: HashMap<i64, TrackStats> = HashMap::new();
    // (GT id, predicted id) -> frames in which they overlap enough.
    let mut pair_frames: HashMap<(i64, i64), u64> = HashMap::new();
    let mut prev_frame: Option<u32> = None;

    let (mut tp, mut fp, mut fn_, mut idsw) = (0_u64, 0_u64, 0_u64, 0_u64);
    let mut iou_sum = 0.0_f64;
    let mut matched = Vec::new();

    let sim = &similarity;
    for (&frame, (g, p)) in &frames {
        let np = p.len();
        // Similarities of the pairs whose extents say they can match: sparse, so that
        // memory follows the overlaps, not the product of the box counts.
        let what = || format!("frame {frame}");
        let g_extents: Vec<[f64; 4]> = g.iter().map(|t| t.extent()).collect();
        let p_extents: Vec<[f64; 4]> = p.iter().map(|t| t.extent()).collect();
        let mut ious: HashMap<(usize, usize), f64> = HashMap::new();
        for (a, b) in candidate_pairs(&g_extents, &p_extents, reach, &what)? {
            let s = sim(g[a], p[b]);
            if s >= iou_threshold {
                ious.insert((a, b), s);
            }
        }
        let overlaps = |a: usize, b: usize| ious.contains_key(&(a, b));

        let mut seen: HashSet<(i64, i64)> = HashSet::new();
        let mut overlapping: Vec<(usize, usize)> = ious.keys().copied().collect();
        overlapping.sort_unstable();
        for &(a, b) in &overlapping {
            let key = (g[a].id(), p[b].id());
            if seen.insert(key) {
                *pair_frames.entry(key).or_default() += 1;
            }
        }

        let mut g_done = vec![false; g.len()];
        let mut p_done = vec![false; np];
        // (GT index, prediction index, is an ID switch)
        let mut matches: Vec<(usize, usize, bool)> = Vec::new();

        // 1. Keep correspondences from the previous frame.
        let mut pred_of_id: HashMap<i64, Vec<usize>> = HashMap::new();
        for (b, t) in p.iter().enumerate() {
            pred_of_id.entry(t.id()).or_default().push(b);
        }
        for a in 0..g.len() {
            let Some(&(hid, matched_in)) = last_match.get(&g[a].id()) else {
                continue;
            };
            if g_done[a] || Some(matched_in) != prev_frame {
                continue;
            }
            if let Some(b) = pred_of_id
                .get(&hid)
                .and_then(|bs| bs.iter().copied().find(|&b| !p_done[b]))
                && overlaps(a, b)
            {
                g_done[a] = true;
                p_done[b] = true;
                matches.push((a, b, false));
            }
        }

        // 2. Hungarian on what is left, one group of possible matches at a time.
        let edges: Vec<Edge> = overlapping
            .iter()
            .filter(|&&(a, b)| !g_done[a] && !p_done[b])
            .map(|&(a, b)| (a, b, 1.0 - ious[&(a, b)]))
            .collect();
        let pairs = assign_by_component(g.len(), np, &edges, None, &what)?;
        for (a, b) in pairs {
            g_done[a] = true;
            p_done[b] = true;
            let switch = last_match
                .get(&g[a].id())
                .is_some_and(|&(hid, _)| hid != p[b].id());
            matches.push((a, b, switch));
        }

        for &(a, b, switch) in &matches {
            tp += 1;
            idsw += u64::from(switch);
            iou_sum += ious[&(a, b)];
            matched.push(ious[&(a, b)]);
            last_match.insert(g[a].id(), (p[b].id(), frame));
            tracks.entry(g[a].id()).or_default().hit();
        }
        for (a, _) in g_done.iter().enumerate().filter(|(_, done)| !**done) {
            fn_ += 1;
            tracks.entry(g[a].id()).or_default().miss();
        }
        fp += p_done.iter().filter(|done| !**done).count() as u64;
        prev_frame = Some(frame);
    }

    // Identity metrics: global id assignment maximising IDTP.
    let (idtp, num_pred_ids) = {
        let mut gt_ids: Vec<i64> = pair_frames.keys().map(|k| k.0).collect();
        let mut pred_ids: Vec<i64> = pair_frames.keys().map(|k| k.1).collect();
        gt_ids.sort_unstable();
        gt_ids.dedup();
        pred_ids.sort_unstable();
        pred_ids.dedup();
        let gt_index: HashMap<i64, usize> =
            gt_ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let pred_index: HashMap<i64, usize> = pred_ids
            .iter()
            .enumerate()
            .map(|(j, &id)| (id, j))
            .collect();
        let mut edges: Vec<Edge> = pair_frames
            .iter()
            .map(|(&(g, p), &n)| (gt_index[&g], pred_index[&p], -(n as f64)))
            .collect();
        edges.sort_unstable_by_key(|x| (x.0, x.1));
        // Every pair of a group may be assigned (a pair that never overlaps adds 0), so
        // the assignment maximises the total count.
        let idtp: u64 =
            assign_by_component(gt_ids.len(), pred_ids.len(), &edges, Some(0.0), &|| {
                "the identity assignment".to_string()
            })?
            .into_iter()
            .map(|(r, c)| {
                pair_frames
                    .get(&(gt_ids[r], pred_ids[c]))
                    .copied()
                    .unwrap_or(0)
            })
            .sum();
        let all_pred_ids: HashSet<i64> = pred.iter().map(|b| b.id()).collect();
        (idtp, all_pred_ids.len() as u64)
    };

    let num_gt = gt.len() as u64;
    let num_predictions = pred.len() as u64;
    let idfp = num_predictions.saturating_sub(idtp);
    let idfn = num_gt.saturating_sub(idtp);

    let (mut mostly_tracked, mut partially_tracked, mut mostly_lost, mut fragmentations) =
        (0_u64, 0_u64, 0_u64, 0_u64);
    for t in tracks.values() {
        fragmentations += t.fragmentations;
        // Exact integer comparisons: matched/occurrences ≥ 0.8, ≤ 0.2.
        if 5 * t.matched >= 4 * t.occurrences {
            mostly_tracked += 1;
        } else if 5 * t.matched <= t.occurrences {
            mostly_lost += 1;
        } else {
            partially_tracked += 1;
        }
    }

    let recall = ratio(tp, num_gt);
    let motp = if tp == 0 {
        f64::NAN
    } else {
        iou_sum / tp as f64
    };
    let metrics = MotMetrics {
        iou_threshold,
        num_frames: frames.len() as u64,
        num_gt,
        num_predictions,
        num_gt_ids: tracks.len() as u64,
        num_pred_ids,
        true_positives: tp,
        false_positives: fp,
        false_negatives: fn_,
        id_switches: idsw,
        fragmentations,
        mostly_tracked,
        partially_tracked,
        mostly_lost,
        mota: 1.0 - ratio(fn_ + fp + idsw, num_gt),
        motp,
        motp_distance: 1.0 - motp,
        precision: ratio(tp, tp + fp),
        recall,
        miss_rate: 1.0 - recall,
        fppi: ratio(fp, tp + fp),
        idtp,
        idfp,
        idfn,
        idf1: ratio(2 * idtp, 2 * idtp + idfp + idfn),
        idp: ratio(idtp, idtp + idfp),
        idr: ratio(idtp, idtp + idfn),
    };
    Ok((metrics, matched))
}

enum Value {
    Count(u64),
    Score(f64),
}

impl MotMetrics {
    /// All fields as (name, value), in declaration order.
    fn fields(&self) -> [(&'static str, Value); 27] {
        use Value::{Count, Score};
        [
            ("iou_threshold", Score(self.iou_threshold)),
            ("num_frames", Count(self.num_frames)),
            ("num_gt", Count(self.num_gt)),
            ("num_predictions", Count(self.num_predictions)),
            ("num_gt_ids", Count(self.num_gt_ids)),
            ("num_pred_ids", Count(self.num_pred_ids)),
            ("true_positives", Count(self.true_positives)),
            ("false_positives", Count(self.false_positives)),
            ("false_negatives", Count(self.false_negatives)),
            ("id_switches", Count(self.id_switches)),
            ("fragmentations", Count(self.fragmentations)),
            ("mostly_tracked", Count(self.mostly_tracked)),
            ("partially_tracked", Count(self.partially_tracked)),
            ("mostly_lost", Count(self.mostly_lost)),
            ("mota", Score(self.mota)),
            ("motp", Score(self.motp)),
            ("motp_distance", Score(self.motp_distance)),
            ("precision", Score(self.precision)),
            ("recall", Score(self.recall)),
            ("miss_rate", Score(self.miss_rate)),
            ("fppi", Score(self.fppi)),
            ("idtp", Count(self.idtp)),
            ("idfp", Count(self.idfp)),
            ("idfn", Count(self.idfn)),
            ("idf1", Score(self.idf1)),
            ("idp", Score(self.idp)),
            ("idr", Score(self.idr)),
        ]
    }

    /// One JSON object with every field under its Rust name. Counts are integers, scores
    /// shortest round-trip decimals; `NaN` (undefined ratios) becomes `null`.
    pub fn to_json(&self) -> String {
        let object: serde_json::Map<String, serde_json::Value> = self
            .fields()
            .iter()
            .map(|(name, value)| {
                let value = match value {
                    Value::Count(n) => serde_json::Value::from(*n),
                    Value::Score(x) => serde_json::Number::from_f64(*x)
                        .map_or(serde_json::Value::Null, serde_json::Value::Number),
                };
                ((*name).to_owned(), value)
            })
            .collect();
        serde_json::Value::Object(object).to_string()
    }
}

/// A two-column `metric  value` table; scores with 4 decimals, `n/a` when
/// undefined.
impl fmt::Display for MotMetrics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<18} {:>12}", "metric", "value")?;
        for (name, value) in self.fields().iter() {
            match value {
                Value::Count(n) => writeln!(f, "{name:<18} {n:>12}")?,
                Value::Score(x) if x.is_finite() => writeln!(f, "{name:<18} {x:>12.4}")?,
                Value::Score(_) => writeln!(f, "{name:<18} {:>12}", "n/a")?,
            }
        }
        Ok(())
    }
}
