//! Normalised cross-correlation of an α×α template along a search segment (plain Rust, no
//! OpenCV): the point correspondence of the thesis (3.4) when images are available.

use crate::GrayImage;
use crate::error::{FusionError, Result};

impl GrayImage<'_> {
    /// Checks that the buffer holds `width_px × height_px` bytes; `what` names the image.
    pub fn validate(&self, what: &str) -> Result<()> {
        let expected = self.width_px.checked_mul(self.height_px);
        if expected != Some(self.data.len()) || self.width_px == 0 || self.height_px == 0 {
            return Err(FusionError::invalid_input(
                what,
                format!(
                    "image of {} × {} px needs {} bytes, got {}",
                    self.width_px,
                    self.height_px,
                    expected.map_or_else(|| "too many".to_string(), |n| n.to_string()),
                    self.data.len()
                ),
            ));
        }
        Ok(())
    }

    /// The byte at a pixel (no bounds check beyond the slice's).
    fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width_px + x]
    }

    /// The top-left corner of the `size`×`size` window centred on the pixel nearest to
    /// `centre_px`, or `None` when the window is not entirely inside the image.
    fn window(&self, centre_px: [f64; 2], size: usize) -> Option<(usize, usize)> {
        let half = (size / 2) as i64;
        let (cx, cy) = (centre_px[0].round(), centre_px[1].round());
        if !(cx.is_finite() && cy.is_finite()) {
            return None;
        }
        let (left, top) = (cx as i64 - half, cy as i64 - half);
        let fits = left >= 0
            && top >= 0
            && left + size as i64 <= self.width_px as i64
            && top + size as i64 <= self.height_px as i64;
        fits.then_some((left as usize, top as usize))
    }
}

/// A zero-mean template cut from an image, ready for correlation.
#[derive(Debug, Clone)]
pub struct Template {
    size_px: usize,
    zero_mean: Vec<f64>,
    norm: f64,
}

impl Template {
    /// The α×α template centred on `centre_px` (nearest pixel). `None` when the window
    /// leaves the image or the patch has no texture (zero variance: NCC is undefined).
    pub fn cut(image: &GrayImage<'_>, centre_px: [f64; 2], size_px: usize) -> Option<Template> {
        let (left, top) = image.window(centre_px, size_px)?;
        let mut values = Vec::with_capacity(size_px * size_px);
        for y in top..top + size_px {
            for x in left..left + size_px {
                values.push(f64::from(image.at(x, y)));
            }
        }
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let zero_mean: Vec<f64> = values.iter().map(|v| v - mean).collect();
        let norm = zero_mean.iter().map(|v| v * v).sum::<f64>().sqrt();
        (norm > 1e-9).then_some(Template {
            size_px,
            zero_mean,
            norm,
        })
    }

    /// The normalised cross-correlation (in [−1, 1]) of the template with the window of
    /// `image` centred on `centre_px`; `None` when the window leaves the image or is flat.
    pub fn ncc_at(&self, image: &GrayImage<'_>, centre_px: [f64; 2]) -> Option<f64> {
        let size = self.size_px;
        let (left, top) = image.window(centre_px, size)?;
        let n = (size * size) as f64;
        let (mut sum, mut sum_sq, mut cross) = (0.0, 0.0, 0.0);
        let mut k = 0;
        for y in top..top + size {
            let row = &image.data[y * image.width_px + left..y * image.width_px + left + size];
            for &value in row {
                let v = f64::from(value);
                sum += v;
                sum_sq += v * v;
                // Σ t'·v = Σ t'·(v − v̄) because Σ t' = 0.
                cross += self.zero_mean[k] * v;
                k += 1;
            }
        }
        let variance_sum = sum_sq - sum * sum / n;
        if variance_sum <= 1e-9 {
            return None;
        }
        Some((cross / (self.norm * variance_sum.sqrt())).clamp(-1.0, 1.0))
    }
}

/// The best NCC peak of `template` along `samples_px` of `image`: (index of the sample,
/// score). `None` when no sample has a defined score.
pub fn best_ncc_along(
    template: &Template,
    image: &GrayImage<'_>,
    samples_px: &[[f64; 2]],
) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for (i, sample) in samples_px.iter().enumerate() {
        if let Some(score) = template.ncc_at(image, *sample)
            && best.is_none_or(|(_, b)| score > b)
        {
            best = Some((i, score));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn textured(width: usize, height: usize, seed: u64) -> Vec<u8> {
        // A deterministic pseudo-random texture (xorshift), smoothed over 2×2 so that
        // neighbouring pixels correlate a little as in real images.
        let mut state = seed.max(1);
        let mut raw = vec![0u8; width * height];
        for v in raw.iter_mut() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            *v = (state % 256) as u8;
        }
        let mut out = raw.clone();
        for y in 0..height - 1 {
            for x in 0..width - 1 {
                let s = u32::from(raw[y * width + x])
                    + u32::from(raw[y * width + x + 1])
                    + u32::from(raw[(y + 1) * width + x])
                    + u32::from(raw[(y + 1) * width + x + 1]);
                out[y * width + x] = (s / 4) as u8;
            }
        }
        out
    }

    #[test]
    fn a_template_matches_itself_with_score_one() {
        let data = textured(64, 48, 7);
        let image = GrayImage {
            width_px: 64,
            height_px: 48,
            data: &data,
        };
        let template = Template::cut(&image, [30.0, 20.0], 11).expect("textured");
        let score = template.ncc_at(&image, [30.0, 20.0]).unwrap();
        assert!((score - 1.0).abs() < 1e-12, "{score}");
        let other = template.ncc_at(&image, [40.0, 25.0]).unwrap();
        assert!(other < 0.5, "{other}");
    }

    #[test]
    fn flat_patches_and_windows_outside_have_no_score() {
        let data = vec![100u8; 32 * 32];
        let image = GrayImage {
            width_px: 32,
            height_px: 32,
            data: &data,
        };
        assert!(Template::cut(&image, [16.0, 16.0], 9).is_none());
        let textured_data = textured(32, 32, 3);
        let textured_image = GrayImage {
            width_px: 32,
            height_px: 32,
            data: &textured_data,
        };
        assert!(Template::cut(&textured_image, [2.0, 16.0], 9).is_none());
        let template = Template::cut(&textured_image, [16.0, 16.0], 9).unwrap();
        assert!(template.ncc_at(&image, [16.0, 16.0]).is_none());
    }

    #[test]
    fn brightness_and_contrast_changes_keep_the_peak() {
        let data = textured(80, 60, 11);
        let image = GrayImage {
            width_px: 80,
            height_px: 60,
            data: &data,
        };
        let template = Template::cut(&image, [40.0, 30.0], 15).unwrap();
        let brighter: Vec<u8> = data
            .iter()
            .map(|v| (f64::from(*v) * 0.5 + 60.0) as u8)
            .collect();
        let other = GrayImage {
            width_px: 80,
            height_px: 60,
            data: &brighter,
        };
        let samples: Vec<[f64; 2]> = (10..70).map(|x| [f64::from(x), 30.0]).collect();
        let (index, score) = best_ncc_along(&template, &other, &samples).unwrap();
        assert_eq!(samples[index], [40.0, 30.0]);
        assert!(score > 0.99, "{score}");
    }

    #[test]
    fn a_wrong_buffer_size_is_an_error_naming_the_image() {
        let data = vec![0u8; 10];
        let image = GrayImage {
            width_px: 4,
            height_px: 4,
            data: &data,
        };
        let message = image
            .validate("image of camera C2")
            .unwrap_err()
            .to_string();
        assert!(
            message.contains("C2") && message.contains("16"),
            "{message}"
        );
    }
}
