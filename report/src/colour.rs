//! Colours: perceptual colour maps for counts and fixed colours per road-user class.

use crosswatch_schema::RoadUserClass;
use serde::{Deserialize, Serialize};

/// A perceptually uniform colour map (matplotlib's, sampled at 17 evenly spaced
/// points and interpolated linearly in sRGB between them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColourMap {
    /// Dark purple → blue → green → yellow (`#440154` … `#fde725`).
    #[default]
    Viridis,
    /// Black → purple → orange → pale yellow (`#000004` … `#fcffa4`).
    Inferno,
}

/// RGB samples at t = 0, 1/16, …, 1.
const VIRIDIS: [[u8; 3]; 17] = [
    [68, 1, 84],
    [72, 24, 106],
    [71, 45, 123],
    [66, 64, 134],
    [59, 82, 139],
    [51, 99, 141],
    [44, 114, 142],
    [38, 130, 142],
    [33, 145, 140],
    [31, 160, 136],
    [40, 174, 128],
    [63, 188, 115],
    [94, 201, 98],
    [132, 212, 75],
    [173, 220, 48],
    [216, 226, 25],
    [253, 231, 37],
];

const INFERNO: [[u8; 3]; 17] = [
    [0, 0, 4],
    [11, 7, 36],
    [33, 12, 74],
    [61, 9, 101],
    [87, 16, 110],
    [113, 25, 110],
    [138, 34, 106],
    [163, 44, 97],
    [188, 55, 84],
    [210, 70, 68],
    [228, 90, 49],
    [241, 115, 29],
    [249, 142, 9],
    [252, 172, 17],
    [249, 203, 53],
    [242, 234, 105],
    [252, 255, 164],
];

impl ColourMap {
    fn table(self) -> &'static [[u8; 3]; 17] {
        match self {
            ColourMap::Viridis => &VIRIDIS,
            ColourMap::Inferno => &INFERNO,
        }
    }

    /// The colour at `t` ∈ [0, 1] (clamped; NaN → 0), as RGB.
    pub fn rgb(self, t: f64) -> [u8; 3] {
        let table = self.table();
        let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
        let pos = t * (table.len() - 1) as f64;
        let i = (pos.floor() as usize).min(table.len() - 2);
        let f = pos - i as f64;
        let (a, b) = (table[i], table[i + 1]);
        std::array::from_fn(|k| {
            (f64::from(a[k]) + (f64::from(b[k]) - f64::from(a[k])) * f).round() as u8
        })
    }

    /// The colour at `t`, as OpenCV's BGR.
    pub fn bgr(self, t: f64) -> [u8; 3] {
        let [r, g, b] = self.rgb(t);
        [b, g, r]
    }

    /// The colour of the scale's top (t = 1), RGB.
    pub fn top_rgb(self) -> [u8; 3] {
        self.table()[16]
    }

    /// The colour of the scale's bottom (t = 0), RGB.
    pub fn bottom_rgb(self) -> [u8; 3] {
        self.table()[0]
    }
}

/// The fixed colour of a class in trajectory plots, RGB (Okabe–Ito colour-blind-safe
/// palette):
///
/// | class | colour | hex |
/// |---|---|---|
/// | pedestrian | blue | `#0072B2` |
/// | cyclist | bluish green | `#009E73` |
/// | vehicle | vermillion | `#D55E00` |
/// | heavy_vehicle | reddish purple | `#CC79A7` |
pub fn class_rgb(class: RoadUserClass) -> [u8; 3] {
    match class {
        RoadUserClass::Pedestrian => [0x00, 0x72, 0xB2],
        RoadUserClass::Cyclist => [0x00, 0x9E, 0x73],
        RoadUserClass::Vehicle => [0xD5, 0x5E, 0x00],
        RoadUserClass::HeavyVehicle => [0xCC, 0x79, 0xA7],
    }
}

/// [`class_rgb`] as OpenCV's BGR.
pub fn class_bgr(class: RoadUserClass) -> [u8; 3] {
    let [r, g, b] = class_rgb(class);
    [b, g, r]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_of_the_maps_are_the_table_ends() {
        assert_eq!(ColourMap::Viridis.rgb(1.0), [253, 231, 37]);
        assert_eq!(ColourMap::Viridis.rgb(0.0), [68, 1, 84]);
        assert_eq!(ColourMap::Inferno.rgb(2.0), [252, 255, 164]);
        assert_eq!(ColourMap::Viridis.rgb(0.5), [33, 145, 140]);
        assert_eq!(ColourMap::Viridis.bgr(1.0), [37, 231, 253]);
    }
}
