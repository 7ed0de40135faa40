//! Synthetic multi-camera scenes with ground truth (issue: the thesis's missing
//! evaluation data): a textured ground plane (asphalt noise, lane lines, zebra
//! crossings, paving) with road users as shaded boxes and cylinders of realistic
//! sizes on straight and turning paths, rendered through 2–4 calibrated cameras with
//! barrel distortion into MJPG videos, plus the camera files, a site file, per-camera
//! MOTChallenge ground truth and world trajectories.
//!
//! - [`scene`]: the named scenes ([`SCENES`]: `crossing`, `intersection`, `plaza`); the
//!   seed varies texture and colours, the choreography is fixed so that occlusions happen.
//! - [`PersonCrops`]: real people's walking sequences cut from a video by its ground
//!   truth; with them, pedestrians are drawn as billboards of those images (a detector
//!   trained on photographs detects them), other road users stay shaded solids.
//! - [`write_scene`]: renders and writes everything (see [`write`] for the layout).
//!
//! World frame: metres, x east, y north, z up, ground at z = 0 (the log's frame).
//! Rendering is deterministic for a seed (OpenCV's MJPG encoder is deterministic too).

pub mod crops;
pub mod error;
pub mod render;
pub mod scene;
pub mod write;

pub use crops::{Crop, CropOptions, CropSequence, PersonCrops};
pub use error::{Result, SynthError};
pub use scene::{Actor, Body, GroundPath, Pose, SCENES, Scene, Shape, SynthCamera, scene};
pub use write::{CameraFiles, SceneFiles, camera_toml, mot_class, site_toml, write_scene};
