//! The SDK's intensity convention: every reader returns [`super::Point::intensity`] as
//! reflectivity scaled to **0..1** ([`INTENSITY_CONVENTION`]), whatever the file stores.
//!
//! A reader divides the stored value by the format's *full scale*, the stored value that means
//! full reflectivity, and records it in [`super::PointCloud::intensity_full_scale`]:
//!
//! | format | stored | full scale |
//! |---|---|---|
//! | nuScenes `.pcd.bin` | f32, 0..255 | 255 |
//! | Argoverse 2 `.feather` | u8 (or f32 on the same 0..255 scale) | 255 |
//! | KITTI `.bin` | f32, 0..1 (KITTI); other sensors' 0..255 converted to KITTI's layout | by range, below |
//! | PCD, field TYPE U or I of SIZE 1 | 0..255 | 255 |
//! | PCD, field TYPE U or I of SIZE 2 | 0..65535 | 65535 |
//! | PCD, TYPE F, or integers of SIZE 4 / 8 | any | by range, below |
//!
//! **By range**: the smallest of 1, 255 and 65535 that is at least the file's largest finite
//! intensity (the largest itself above 65535). So a KITTI scan (0..0.99) stays as stored, a
//! Velodyne PCD written by PCL with float intensity 0..215 is divided by 255, and a 16-bit
//! reflectivity channel by 65535. A file whose points are all dark cannot be told apart from a
//! 0..1 file; it is read as one (the values are small either way).
//!
//! Points given directly to the SDK (Rust [`super::Point`] slices, C point buffers) must
//! follow the convention too; the C ABI's point buffer names its full scale
//! (`intensity_full_scale`).

use std::borrow::Cow;

use super::Point;

/// The convention's name, as written into a model's `lidar2map.intensity` metadata.
pub const INTENSITY_CONVENTION: &str = "reflectivity_0_1";

/// Full scale of 8-bit intensities (nuScenes, Argoverse 2, 8-bit PCD fields).
pub const FULL_SCALE_U8: f32 = 255.0;

/// Full scale of 16-bit intensities.
pub const FULL_SCALE_U16: f32 = 65_535.0;

/// The full scale "by range" (see the [module docs](self)) of `points`' stored intensities.
pub fn full_scale_by_range(points: &[Point]) -> f32 {
    let max = points.iter().map(|p| p.intensity).filter(|v| v.is_finite()).fold(0.0f32, f32::max);
    if max <= 1.0 {
        1.0
    } else if max <= FULL_SCALE_U8 {
        FULL_SCALE_U8
    } else if max <= FULL_SCALE_U16 {
        FULL_SCALE_U16
    } else {
        max
    }
}

/// The points with their intensity multiplied by a model's `feature_scale`
/// ([`crate::model_meta::IntensitySpec`]): what training pillarizes and what the engine
/// pillarizes, so both give a model the same features. Borrowed when the scale is 1.
pub fn scaled_for_model(points: Cow<'_, [Point]>, feature_scale: f32) -> Cow<'_, [Point]> {
    if feature_scale == 1.0 {
        return points;
    }
    let mut owned = points.into_owned();
    for p in &mut owned {
        p.intensity *= feature_scale;
    }
    Cow::Owned(owned)
}

/// Divides every point's intensity by `full_scale` (nothing to do for 1).
pub fn normalise(points: &mut [Point], full_scale: f32) {
    if full_scale != 1.0 {
        // A division, not a multiplication by the inverse: full scale reads as exactly 1.
        for p in points {
            p.intensity /= full_scale;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(values: &[f32]) -> Vec<Point> {
        values.iter().map(|&intensity| Point { intensity, ..Point::default() }).collect()
    }

    #[test]
    fn full_scale_follows_the_largest_finite_value() {
        assert_eq!(full_scale_by_range(&cloud(&[0.0, 0.99, f32::NAN])), 1.0);
        assert_eq!(full_scale_by_range(&cloud(&[0.2, 1.0])), 1.0);
        assert_eq!(full_scale_by_range(&cloud(&[3.0, 215.0, f32::INFINITY])), 255.0);
        assert_eq!(full_scale_by_range(&cloud(&[255.0])), 255.0);
        assert_eq!(full_scale_by_range(&cloud(&[256.0])), 65_535.0);
        assert_eq!(full_scale_by_range(&cloud(&[70_000.0])), 70_000.0);
        assert_eq!(full_scale_by_range(&[]), 1.0);
    }

    #[test]
    fn scaling_for_a_model_multiplies_and_borrows_at_1() {
        let points = cloud(&[0.5, 1.0]);
        assert!(matches!(scaled_for_model(Cow::Borrowed(&points), 1.0), Cow::Borrowed(_)));
        let scaled = scaled_for_model(Cow::Borrowed(&points), 255.0);
        assert_eq!(scaled.iter().map(|p| p.intensity).collect::<Vec<_>>(), [127.5, 255.0]);
    }

    #[test]
    fn normalising_divides_by_the_full_scale() {
        let mut points = cloud(&[0.0, 51.0, 255.0]);
        normalise(&mut points, 255.0);
        let values: Vec<f32> = points.iter().map(|p| p.intensity).collect();
        assert_eq!(values, [0.0, 51.0 / 255.0, 1.0]);
    }
}
