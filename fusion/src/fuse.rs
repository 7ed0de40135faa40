//! One frame of several cameras → one ground point per road user ([`fuse_frame`]).

use crosswatch_assign::min_cost_assignment;
use crosswatch_geometry::{
    CameraModel, bottom_centre_px, fundamental_matrix, triangulate_dlt_views,
    viewing_direction_on_ground,
};
use crosswatch_schema::RoadUserClass;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use crate::correspondence::{
    SearchSegment, box_size_m, class_by_size, epipolar_search_segment, footprint_centre,
    ground_covariance, image_from_ground, pixel_covariance_of_ground, sees_ground,
};
use crate::error::{FusionError, Result};
use crate::ncc::{Template, best_ncc_along};
use crate::params::{TYPICAL_HEIGHT_M, class_index};
use crate::{
    FusedFrame, FusedPoint, FusionCamera, FusionParams, GrayImage, Observation, camera_bits,
};

/// What fusion knows about one observation.
struct View {
    /// Its index in the slice given to [`fuse_frame`].
    observation: usize,
    camera: usize,
    class: RoadUserClass,
    height_px: f64,
    decision_px: [f64; 2],
    /// `ground_m` projected into this camera's undistorted image (for the epipolar gate).
    undistorted_px: [f64; 2],
    /// The footprint centre on the ground ([`footprint_centre`] of the decision point).
    ground_m: [f64; 2],
    covariance_m2: Matrix2<f64>,
    /// Standard deviation (px) of the decision point's image: the box's own and the
    /// camera's calibration error together.
    pixel_std_px: f64,
    heading_rad: Option<f64>,
}

/// One contribution to a fused point.
struct Member {
    /// Index of its [`View`].
    view: usize,
    camera: usize,
    /// The pixel used for triangulation: the NCC correspondence when there is one, else the
    /// observation's decision point.
    pixel_px: [f64; 2],
    /// `ground_m` projected into the member's undistorted image (for the epipolar gate).
    undistorted_px: [f64; 2],
    ground_m: [f64; 2],
    covariance_m2: Matrix2<f64>,
}

/// A fused point under construction; `members[0]` is its seed.
struct Cluster {
    members: Vec<Member>,
    fused_m: [f64; 2],
    covariance_m2: Matrix2<f64>,
}

impl Cluster {
    fn new(member: Member) -> Self {
        let (fused_m, covariance_m2) = (member.ground_m, member.covariance_m2);
        Cluster {
            members: vec![member],
            fused_m,
            covariance_m2,
        }
    }

    /// Ground-constrained weighted least squares over the members: the point x minimising
    /// Σ (gᵢ − x)ᵀ Cᵢ⁻¹ (gᵢ − x), i.e. x = (Σ Cᵢ⁻¹)⁻¹ Σ Cᵢ⁻¹ gᵢ with covariance (Σ Cᵢ⁻¹)⁻¹.
    fn refit(&mut self) -> Result<()> {
        let mut information = Matrix2::zeros();
        let mut weighted = Vector2::zeros();
        for m in &self.members {
            let inverse = m.covariance_m2.try_inverse().ok_or_else(|| {
                FusionError::Internal("a view's ground covariance is singular".into())
            })?;
            information += inverse;
            weighted += inverse * Vector2::from(m.ground_m);
        }
        let covariance = information
            .try_inverse()
            .ok_or_else(|| FusionError::Internal("singular fused information matrix".into()))?;
        let fused = covariance * weighted;
        self.fused_m = [fused[0], fused[1]];
        self.covariance_m2 = covariance;
        Ok(())
    }
}

/// Fuses one frame: every observation ends up in exactly one [`FusedPoint`], but for those
/// whose box does not map to the ground ([`FusedFrame::unmapped`]).
///
/// Method (thesis 3.4 / DESIGN.md §2 step 6, generalised to any camera seeing a point):
/// 1. Every observation's decision point (bottom centre of the box) is mapped to the ground
///    through its camera, with a covariance that grows with distance and obliqueness
///    (see [`FusionParams::decision_point_std_px`]).
/// 2. Cameras are visited reference first, then in index order. Each observation of the
///    reference camera seeds a fused point. For each further camera, the fused points that
///    this camera sees (camera correspondence: the fused ground position projects into its
///    image, in front of it) and its observations are assigned one-to-one (Hungarian) on a
///    cost made of the ground distance, the epipolar distance to every member's epipolar
///    line and, with images, the distance to the NCC peak; a candidate must lie inside the
///    circle of radius max(d·θ, floor) around the seed's warped point x̂. Unassigned
///    observations seed new fused points (seen first by that camera).
/// 3. With images, the α×α template around the seed's decision point is correlated along
///    the epipolar segment in the other camera; the best peak ≥ `ncc_min` is the
///    correspondence x′ and replaces the box's decision point as that view's measurement.
/// 4. The fused position is the ground-constrained weighted least-squares point of the
///    members' ground points (each weighted by the inverse of its covariance). A foot point
///    lies on the ground, so this uses the constraint z = 0 that the DLT ignores, and a far,
///    oblique view counts less than a near one; the DLT point of the members
///    ([`FusedPoint::triangulated_m`]) is kept as a diagnostic (its height measures how
///    consistent the correspondence is). The thesis's midpoint is the unweighted special case
///    for two views.
///
/// `images`, when given, holds one 8-bit image per camera (same order and size as
/// `cameras`); `None` matches by geometry only. An observation whose decision point does
/// not map to the ground (above its camera's horizon, outside its lens model) is left out
/// and listed in [`FusedFrame::unmapped`]: one such box never fails a frame. Errors name
/// the camera or observation at fault: an observation of an unknown camera, a non-finite or
/// empty box, images that do not fit their cameras.
pub fn fuse_frame(
    cameras: &[FusionCamera],
    observations: &[Observation],
    images: Option<&[GrayImage<'_>]>,
    params: &FusionParams,
) -> Result<FusedFrame> {
    if cameras.is_empty() {
        return Err(FusionError::invalid_input("cameras", "no camera given"));
    }
    params.validate(cameras.len())?;
    validate_cameras(cameras)?;
    if let Some(images) = images {
        validate_images(cameras, images)?;
    }
    let n = cameras.len();
    // Each camera's boxes, grouped once (the hidden-feet and contradiction tests).
    let mut boxes_of_camera: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (i, o) in observations.iter().enumerate() {
        if let Some(boxes) = boxes_of_camera.get_mut(o.camera) {
            boxes.push(i);
        }
    }
    let mut views = Vec::with_capacity(observations.len());
    let mut unmapped = Vec::new();
    for (i, o) in observations.iter().enumerate() {
        let same_camera = boxes_of_camera.get(o.camera).map_or(&[][..], Vec::as_slice);
        let hidden = bottom_hidden(i, same_camera, observations);
        match view_of(cameras, i, o, hidden, params) {
            Ok(view) => views.push(view),
            Err(FusionError::Geometry { .. }) => unmapped.push(i),
            Err(e) => return Err(e),
        }
    }

    let mut fundamental = vec![Matrix3::zeros(); n * n];
    let mut has_baseline = vec![false; n * n];
    for a in 0..n {
        for b in 0..n {
            if a == b {
                continue;
            }
            let (ca, cb) = (
                cameras[a].model.centre_in_world(),
                cameras[b].model.centre_in_world(),
            );
            let baseline_m = (Vector3::from(ca) - Vector3::from(cb)).norm();
            has_baseline[a * n + b] = baseline_m >= params.min_baseline_m;
            fundamental[a * n + b] = fundamental_matrix(&cameras[a].model, &cameras[b].model);
        }
    }

    let mut order = vec![params.reference_camera];
    order.extend((0..n).filter(|&c| c != params.reference_camera));
    let mut clusters: Vec<Cluster> = Vec::new();
    for &camera in &order {
        let candidates: Vec<usize> = (0..views.len())
            .filter(|&i| views[i].camera == camera)
            .collect();
        if candidates.is_empty() {
            continue;
        }
        let open: Vec<usize> = (0..clusters.len())
            .filter(|&k| {
                clusters[k].members.iter().all(|m| m.camera != camera)
                    && sees_ground(
                        &cameras[camera],
                        clusters[k].fused_m,
                        params.image_margin_px,
                    )
            })
            .collect();
        let searches: Vec<Search> = open
            .iter()
            .map(|&k| {
                search_for(
                    cameras,
                    &views,
                    &clusters[k],
                    camera,
                    images,
                    params,
                    &has_baseline,
                )
            })
            .collect();
        let pairs = min_cost_assignment(open.len(), candidates.len(), |r, c| {
            let (cluster, search) = (&clusters[open[r]], &searches[r]);
            match_cost(
                &views,
                cluster,
                search,
                candidates[c],
                params,
                &fundamental,
                &has_baseline,
                n,
            )
        });
        let mut taken = vec![false; candidates.len()];
        for (r, c) in pairs {
            taken[c] = true;
            let view = &views[candidates[c]];
            // The NCC peak replaces the box's decision point, unless it does not map to
            // the ground (then the box's own point is the measurement).
            let member = searches[r]
                .ncc_peak_px
                .and_then(|peak_px| {
                    let camera_ref = &cameras[camera];
                    // The peak is the seed's decision point (the near edge as the
                    // seed's camera sees it) found in this camera's image: its footprint
                    // centre lies along the seed camera's viewing direction.
                    let near_m = camera_ref.model.pixel_to_ground(peak_px).ok()?;
                    let seed = &clusters[open[r]].members[0];
                    let seed_view = &views[seed.view];
                    let seed_model = &cameras[seed.camera].model;
                    let (half_depth_m, half_depth_std_m) = half_depth(
                        params,
                        seed_view.class,
                        seed_model,
                        near_m,
                        seed_view.heading_rad,
                    );
                    let (ground_m, depth_covariance_m2) =
                        footprint_centre(seed_model, near_m, half_depth_m, half_depth_std_m);
                    let undistorted_px = undistorted_of_ground(&camera_ref.model, ground_m);
                    let covariance_m2 = ground_covariance(camera_ref, peak_px, view.pixel_std_px)
                        .ok()?
                        + depth_covariance_m2
                        + floor_covariance(params);
                    Some(Member {
                        view: candidates[c],
                        camera,
                        pixel_px: peak_px,
                        undistorted_px,
                        ground_m,
                        covariance_m2,
                    })
                })
                .unwrap_or_else(|| member_of(candidates[c], view));
            let cluster = &mut clusters[open[r]];
            cluster.members.push(member);
            cluster.refit()?;
        }
        for (c, &view) in candidates.iter().enumerate() {
            if !taken[c] {
                clusters.push(Cluster::new(member_of(view, &views[view])));
            }
        }
    }

    let mut points = clusters
        .into_iter()
        .map(|cluster| fused_point(cameras, observations, &views, cluster, &has_baseline))
        .collect::<Result<Vec<_>>>()?;
    // Each box with the point it is a member of (one box, one road user).
    let mut owner = vec![usize::MAX; observations.len()];
    for (k, point) in points.iter().enumerate() {
        for &i in &point.observations {
            owner[i] = k;
        }
    }
    let boxes_of_camera: Vec<Vec<(&Observation, usize)>> = boxes_of_camera
        .iter()
        .map(|boxes| {
            boxes
                .iter()
                .map(|&i| (&observations[i], owner[i]))
                .collect()
        })
        .collect();
    for (k, point) in points.iter_mut().enumerate() {
        point.contradicted_by = contradicting_cameras(cameras, &boxes_of_camera, k, point, params);
    }
    Ok(FusedFrame { points, unmapped })
}

/// The search of one fused point in one more camera: the seed's epipolar segment and, with
/// images, the NCC peak along it.
struct Search {
    segment: Option<SearchSegment>,
    ncc_peak_px: Option<[f64; 2]>,
}

fn search_for(
    cameras: &[FusionCamera],
    views: &[View],
    cluster: &Cluster,
    camera: usize,
    images: Option<&[GrayImage<'_>]>,
    params: &FusionParams,
    has_baseline: &[bool],
) -> Search {
    let seed = &cluster.members[0];
    let seed_view = &views[seed.view];
    let n = cameras.len();
    if !has_baseline[seed.camera * n + camera] {
        return Search {
            segment: None,
            ncc_peak_px: None,
        };
    }
    let class = seed_view.class;
    // A segment that cannot be computed (the point is the epipole, the line is at
    // infinity on the ground) leaves the ground and epipolar gates to decide.
    let segment = epipolar_search_segment(
        &cameras[seed.camera],
        &cameras[camera],
        seed_view.decision_px,
        params.theta(camera, class),
        params.min_search_radius_m[class_index(class)],
    )
    .ok()
    .flatten();
    let ncc_peak_px = match (images, &segment) {
        (Some(images), Some(segment)) => Template::cut(
            &images[seed.camera],
            seed_view.decision_px,
            params.template_size_px,
        )
        .and_then(|template| best_ncc_along(&template, &images[camera], &segment.samples_px))
        .filter(|(_, score)| *score >= params.ncc_min)
        .map(|(index, _)| segment.samples_px[index]),
        _ => None,
    };
    Search {
        segment,
        ncc_peak_px,
    }
}

/// The cost of adding observation `candidate` to `cluster`, or `None` when a gate forbids it.
#[allow(clippy::too_many_arguments)]
fn match_cost(
    views: &[View],
    cluster: &Cluster,
    search: &Search,
    candidate: usize,
    params: &FusionParams,
    fundamental: &[Matrix3<f64>],
    has_baseline: &[bool],
    n: usize,
) -> Option<f64> {
    let view = &views[candidate];
    let seed_view = &views[cluster.members[0].view];
    let gate_m = params.ground_gate_m[class_index(view.class)]
        .max(params.ground_gate_m[class_index(seed_view.class)]);
    // Within the metric gate, or within `ground_gate_sigma` under both covariances (which
    // hold the calibrations' errors: far views disagree by metres).
    let sigma2 = params.ground_gate_sigma.powi(2);
    let ground_m = distance(view.ground_m, cluster.fused_m);
    let metric = (ground_m / gate_m).powi(2);
    let statistical = mahalanobis2(
        view.ground_m,
        &view.covariance_m2,
        cluster.fused_m,
        &cluster.covariance_m2,
    ) / sigma2;
    if metric > 1.0 && statistical > 1.0 {
        return None;
    }
    let mut cost = metric.min(statistical);
    // The d·θ circle is centred on the seed's warped point x̂; both that point and the
    // candidate's are moved to their footprint centres, so compare those. A candidate
    // within the seed's own uncertainty passes too.
    let seed_member = &cluster.members[0];
    if let Some(segment) = &search.segment
        && distance(view.ground_m, seed_view.ground_m) > segment.radius_m
        && mahalanobis2(
            view.ground_m,
            &view.covariance_m2,
            seed_member.ground_m,
            &seed_member.covariance_m2,
        ) > sigma2
    {
        return None;
    }
    let base_gate_px =
        params.epipolar_gate_px + params.epipolar_gate_height_fraction * view.height_px;
    let (mut epipolar_sum, mut epipolar_count) = (0.0, 0usize);
    for member in &cluster.members {
        if !has_baseline[member.camera * n + view.camera] {
            continue;
        }
        let epipolar_gate_px = base_gate_px
            + params.ground_gate_sigma
                * params
                    .calibration_std(member.camera)
                    .hypot(params.calibration_std(view.camera));
        let f = fundamental[member.camera * n + view.camera];
        let member_undistorted = member.undistorted_px;
        let line = f * Vector3::new(member_undistorted[0], member_undistorted[1], 1.0);
        let norm = line[0].hypot(line[1]);
        if norm <= 0.0 {
            continue;
        }
        let distance_px =
            (line[0] * view.undistorted_px[0] + line[1] * view.undistorted_px[1] + line[2]).abs()
                / norm;
        if distance_px > epipolar_gate_px {
            return None;
        }
        epipolar_sum += (distance_px / epipolar_gate_px).powi(2);
        epipolar_count += 1;
    }
    if epipolar_count > 0 {
        cost += epipolar_sum / epipolar_count as f64;
    }
    if let Some(peak_px) = search.ncc_peak_px {
        let gate_px =
            params.ncc_match_gate_px + params.ncc_match_gate_height_fraction * view.height_px;
        let distance_px = distance(view.decision_px, peak_px);
        if distance_px > gate_px {
            return None;
        }
        cost += (distance_px / gate_px).powi(2);
    }
    if view.class != seed_view.class {
        cost += params.class_mismatch_cost;
    }
    Some(cost)
}

fn member_of(index: usize, view: &View) -> Member {
    Member {
        view: index,
        camera: view.camera,
        pixel_px: view.decision_px,
        undistorted_px: view.undistorted_px,
        ground_m: view.ground_m,
        covariance_m2: view.covariance_m2,
    }
}

/// A ground point's pixel in a camera's undistorted image (`image_from_ground`).
fn undistorted_of_ground(model: &CameraModel, ground_m: [f64; 2]) -> [f64; 2] {
    let p = image_from_ground(model) * Vector3::new(ground_m[0], ground_m[1], 1.0);
    [p[0] / p[2], p[1] / p[2]]
}

/// The squared Mahalanobis distance between two ground points under the sum of their
/// covariances (infinite when that sum is singular).
fn mahalanobis2(a_m: [f64; 2], a_m2: &Matrix2<f64>, b_m: [f64; 2], b_m2: &Matrix2<f64>) -> f64 {
    let d = Vector2::from(a_m) - Vector2::from(b_m);
    (a_m2 + b_m2)
        .try_inverse()
        .map_or(f64::INFINITY, |inverse| {
            (d.transpose() * inverse * d)[(0, 0)]
        })
}

fn floor_covariance(params: &FusionParams) -> Matrix2<f64> {
    Matrix2::identity() * params.ground_std_floor_m.powi(2)
}

/// Whether the bottom of box `index` may be another road user's: it lies inside another
/// box of the same camera (`same_camera`: indices into `observations`) whose bottom is
/// lower (a road user nearer that camera, standing in front of its feet).
fn bottom_hidden(index: usize, same_camera: &[usize], observations: &[Observation]) -> bool {
    let o = &observations[index];
    let [bx, by] = bottom_centre_px(o.left_px, o.top_px, o.width_px, o.height_px);
    same_camera.iter().filter(|&&j| j != index).any(|&j| {
        let q = &observations[j];
        q.left_px <= bx
            && bx <= q.left_px + q.width_px
            && q.top_px < by
            && by < q.top_px + q.height_px
    })
}

fn view_of(
    cameras: &[FusionCamera],
    index: usize,
    observation: &Observation,
    bottom_hidden: bool,
    params: &FusionParams,
) -> Result<View> {
    let what = || {
        format!(
            "observation {index} (camera {}, track {})",
            observation.camera, observation.track_id
        )
    };
    let camera = cameras.get(observation.camera).ok_or_else(|| {
        FusionError::invalid_input(
            what(),
            format!("unknown camera index: there are {} cameras", cameras.len()),
        )
    })?;
    let values = [
        observation.left_px,
        observation.top_px,
        observation.width_px,
        observation.height_px,
    ];
    if values.iter().any(|v| !v.is_finite()) {
        return Err(FusionError::invalid_input(
            what(),
            format!("non-finite box {values:?} in camera {}", camera.camera_id),
        ));
    }
    if observation.width_px <= 0.0 || observation.height_px <= 0.0 {
        return Err(FusionError::invalid_input(
            what(),
            format!(
                "empty box ({} × {} px) in camera {}",
                observation.width_px, observation.height_px, camera.camera_id
            ),
        ));
    }
    let decision_px = bottom_centre_px(
        observation.left_px,
        observation.top_px,
        observation.width_px,
        observation.height_px,
    );
    let geometry = |what_failed: &str| {
        let what_failed = format!("{} of {}", what_failed, what());
        move |source| FusionError::Geometry {
            camera_id: camera.camera_id.clone(),
            what: what_failed,
            source,
        }
    };
    let near_m = camera
        .model
        .pixel_to_ground(decision_px)
        .map_err(geometry("decision point to ground"))?;
    let class = if params.classify_by_size {
        box_size_m(
            &camera.model,
            near_m,
            observation.width_px,
            observation.height_px,
        )
        .map_or(observation.class, class_by_size)
    } else {
        observation.class
    };
    let (half_depth_m, half_depth_std_m) = half_depth(
        params,
        class,
        &camera.model,
        near_m,
        observation.heading_rad,
    );
    let (ground_m, depth_covariance_m2) =
        footprint_centre(&camera.model, near_m, half_depth_m, half_depth_std_m);
    let undistorted_px = camera
        .model
        .undistort_pixel(decision_px)
        .map_err(geometry("undistorting the decision point"))?;
    // The feet are cut off by the image's lower edge, or may be hidden by a nearer road
    // user standing in front of them (the box ends inside that one's box).
    let clipped = decision_px[1] >= f64::from(camera.image_size_px[1]) - 2.0;
    let mut pixel_std_px = params.decision_point_std_px
        + params.decision_point_std_height_fraction * observation.height_px;
    if clipped {
        pixel_std_px *= params.clipped_box_std_factor;
    } else if bottom_hidden {
        pixel_std_px *= params.hidden_bottom_std_factor;
    }
    // The camera's calibration error moves the decision point's image independently.
    let pixel_std_px = pixel_std_px.hypot(params.calibration_std(observation.camera));
    let covariance_m2 = ground_covariance(camera, decision_px, pixel_std_px)?
        + depth_covariance_m2
        + floor_covariance(params);
    Ok(View {
        observation: index,
        camera: observation.camera,
        class,
        height_px: observation.height_px,
        decision_px,
        undistorted_px,
        ground_m,
        covariance_m2,
        pixel_std_px,
        heading_rad: observation.heading_rad,
    })
}

/// The half depth (m) of a road user along a camera's view at `near_m`, and its standard
/// deviation: from the heading for an elongated class whose heading is known, else the
/// class's heading-averaged value (see [`FusionParams::footprint_m`]).
fn half_depth(
    params: &FusionParams,
    class: RoadUserClass,
    model: &CameraModel,
    near_m: [f64; 2],
    heading_rad: Option<f64>,
) -> (f64, f64) {
    let k = class_index(class);
    let [length_m, width_m] = params.footprint_m[k];
    match (heading_rad, viewing_direction_on_ground(model, near_m)) {
        (Some(heading), Some([ux, uy])) if length_m > width_m => {
            let cos = (ux * heading.cos() + uy * heading.sin()).abs().min(1.0);
            let sin = (1.0 - cos * cos).sqrt();
            (
                0.5 * (length_m * cos + width_m * sin),
                0.5 * params.footprint_half_depth_std_m[k],
            )
        }
        _ => (
            params.footprint_half_depth_m[k],
            params.footprint_half_depth_std_m[k],
        ),
    }
}

fn validate_cameras(cameras: &[FusionCamera]) -> Result<()> {
    for (i, camera) in cameras.iter().enumerate() {
        if camera.image_size_px[0] == 0 || camera.image_size_px[1] == 0 {
            return Err(FusionError::invalid_input(
                format!("camera {i} ({})", camera.camera_id),
                format!(
                    "image size {} × {} px",
                    camera.image_size_px[0], camera.image_size_px[1]
                ),
            ));
        }
        if cameras[..i].iter().any(|c| c.camera_id == camera.camera_id) {
            return Err(FusionError::invalid_input(
                format!("camera {i} ({})", camera.camera_id),
                "camera id listed twice",
            ));
        }
    }
    Ok(())
}

fn validate_images(cameras: &[FusionCamera], images: &[GrayImage<'_>]) -> Result<()> {
    if images.len() != cameras.len() {
        return Err(FusionError::invalid_input(
            "images",
            format!(
                "{} images for {} cameras (one per camera, in camera order)",
                images.len(),
                cameras.len()
            ),
        ));
    }
    for (camera, image) in cameras.iter().zip(images) {
        let what = format!("image of camera {}", camera.camera_id);
        image.validate(&what)?;
        if [image.width_px, image.height_px]
            != [
                camera.image_size_px[0] as usize,
                camera.image_size_px[1] as usize,
            ]
        {
            return Err(FusionError::invalid_input(
                what,
                format!(
                    "{} × {} px but the camera's image size is {} × {} px",
                    image.width_px,
                    image.height_px,
                    camera.image_size_px[0],
                    camera.image_size_px[1]
                ),
            ));
        }
    }
    Ok(())
}

fn fused_point(
    cameras: &[FusionCamera],
    observations: &[Observation],
    views: &[View],
    cluster: Cluster,
    has_baseline: &[bool],
) -> Result<FusedPoint> {
    let n = cameras.len();
    let seed_class = views[cluster.members[0].view].class;
    let mut votes = [0usize; 4];
    for m in &cluster.members {
        votes[class_index(views[m.view].class)] += 1;
    }
    let best_votes = votes.iter().copied().max().unwrap_or(0);
    let class = if votes[class_index(seed_class)] == best_votes {
        seed_class
    } else {
        RoadUserClass::ALL
            .into_iter()
            .find(|c| votes[class_index(*c)] == best_votes)
            .unwrap_or(seed_class)
    };
    let mut cameras_seen: Vec<usize> = cluster.members.iter().map(|m| m.camera).collect();
    cameras_seen.sort_unstable();
    cameras_seen.dedup();
    let any_baseline = cluster.members.iter().enumerate().any(|(i, a)| {
        cluster.members[i + 1..]
            .iter()
            .any(|b| has_baseline[a.camera * n + b.camera])
    });
    let triangulated_m = if any_baseline {
        let views_for_dlt: Vec<_> = cluster
            .members
            .iter()
            .map(|m| (&cameras[m.camera].model, m.pixel_px))
            .collect();
        triangulate_dlt_views(&views_for_dlt).ok()
    } else {
        None
    };
    let mut members: Vec<(usize, u64)> = cluster
        .members
        .iter()
        .map(|m| (m.camera, observations[views[m.view].observation].track_id))
        .collect();
    members.sort_unstable();
    let mut observation_indices: Vec<usize> = cluster
        .members
        .iter()
        .map(|m| views[m.view].observation)
        .collect();
    observation_indices.sort_unstable();
    let c = cluster.covariance_m2;
    Ok(FusedPoint {
        ground_m: cluster.fused_m,
        std_m: (0.5 * c.trace()).max(0.0).sqrt(),
        sigma: if cameras_seen.len() >= 2 { 1.0 } else { 0.0 },
        class,
        members,
        observations: observation_indices,
        covariance_m2: [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]],
        triangulated_m,
        contradicted_by: 0,
    })
}

/// [`FusedPoint::contradicted_by`]: the cameras outside the point's members that
/// reported at least one box this frame and see the point's ground position inside their
/// image, but have neither
/// - a box, not a member of another point of the frame (one box is one road user's),
///   whose decision point lies within `contradiction_gate_sigma` of where the road
///   user's would be (its near edge as that camera sees it: `footprint_half_depth_m` back
///   from the point along the view), under the point's ground covariance seen through that
///   camera, that camera's calibration error and a decision point's own deviation: the
///   road user, detected; nor
/// - a box that may hide it: one that covers that place in the image and stands no further
///   away (its bottom edge not above that place: a box whose road user stands behind
///   cannot hide it).
fn contradicting_cameras(
    cameras: &[FusionCamera],
    boxes_of_camera: &[Vec<(&Observation, usize)>],
    point_index: usize,
    point: &FusedPoint,
    params: &FusionParams,
) -> u128 {
    let members = camera_bits(&point.members);
    let k = class_index(point.class);
    let [x, y] = point.ground_m;
    let sigma2 = params.contradiction_gate_sigma.powi(2);
    let mut contradicting = 0u128;
    for (j, camera) in cameras.iter().enumerate() {
        if members & (1u128 << j.min(127)) != 0 {
            continue;
        }
        let boxes = &boxes_of_camera[j];
        if boxes.is_empty() || !sees_ground(camera, point.ground_m, 0.0) {
            continue;
        }
        let model = &camera.model;
        // A box's decision point is the road user's near edge as this camera sees it: the
        // footprint centre moved back along the view by the class's half depth.
        let [nx, ny] = viewing_direction_on_ground(model, point.ground_m).map_or([x, y], |u| {
            let depth_m = params.footprint_half_depth_m[k];
            [x - depth_m * u[0], y - depth_m * u[1]]
        });
        let (Some(foot_px), Some(head_px)) = (
            model.project([nx, ny, 0.0]),
            model.project([nx, ny, TYPICAL_HEIGHT_M[k]]),
        ) else {
            continue;
        };
        let Some(ground_px2) =
            pixel_covariance_of_ground(model, point.ground_m, &point.covariance_m2)
        else {
            continue;
        };
        let height_px = (foot_px[1] - head_px[1]).abs();
        let own_std_px =
            params.decision_point_std_px + params.decision_point_std_height_fraction * height_px;
        let covariance_px2 = ground_px2
            + Matrix2::identity() * (params.calibration_std(j).powi(2) + own_std_px.powi(2));
        let Some(information) = covariance_px2.try_inverse() else {
            continue;
        };
        let std_x_px = covariance_px2[(0, 0)].sqrt();
        let explained = boxes.iter().any(|&(o, owner)| {
            let [bx, by] = bottom_centre_px(o.left_px, o.top_px, o.width_px, o.height_px);
            let d = Vector2::new(bx - foot_px[0], by - foot_px[1]);
            // A box another point holds is that road user's: it detects this one no more.
            let free = owner == usize::MAX || owner == point_index;
            let detected = free && (d.transpose() * information * d)[(0, 0)] <= sigma2;
            let hides = o.left_px - std_x_px <= foot_px[0]
                && foot_px[0] <= o.left_px + o.width_px + std_x_px
                && o.top_px <= foot_px[1]
                && by >= foot_px[1];
            detected || hides
        });
        if !explained {
            contradicting |= 1u128 << j.min(127);
        }
    }
    contradicting
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}
