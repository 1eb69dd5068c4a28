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
//!
//! # What a model is given
//! A model's `intensity` feature is the points' reflectivity times the model's
//! [`IntensitySpec::feature_scale`], and, when the model was trained with a
//! [`IntensitySpec::ground_level`], divided first by the frame's own *ground level*: the median
//! reflectivity of its ground returns ([`ground_median`]: points within
//! [`GROUND_BAND_M`] of the ego frame's z = 0 and [`GROUND_RANGE_M`] of the ego, mostly road
//! surface), so that the road reads at the model's `ground_level` whatever the sensor's gain.
//! Real sensors disagree on the level by a factor of two and more (Argoverse 2's VLP-32Cs return
//! asphalt at about 7 of 255 where nuScenes' HDL-32E gives about 11), and a model that learnt
//! materials by their absolute reflectivity reads a real sidewalk as asphalt; the contrast
//! between materials is what the ground level keeps. A frame with fewer than
//! [`MIN_GROUND_POINTS`] ground returns, or a dark ground (median 0), is not normalised, and no
//! frame is scaled by more than [`MAX_LEVEL_GAIN`] either way.
//! [`for_model`] does all of it, in training and in the engine alike.

use std::borrow::Cow;

use super::Point;
use crate::model_meta::IntensitySpec;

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

/// A ground level for models ([`IntensitySpec::ground_level`]): 12 of 255, about what asphalt
/// returns to nuScenes' HDL-32E (the nuScenes sample's road: a median of 11) and to the synthetic
/// world's nominal sensor (11), so such a model sees nuScenes-like sweeps nearly as read.
pub const ASPHALT_LEVEL: f32 = 12.0 / 255.0;

/// Ground returns for [`ground_median`]: `|z_m|` below this, ego frame (m).
pub const GROUND_BAND_M: f32 = 0.3;

/// Ground returns for [`ground_median`]: horizontally within this of the ego (m).
pub const GROUND_RANGE_M: f32 = 40.0;

/// A frame with fewer ground returns than this is not normalised ([`for_model`]).
pub const MIN_GROUND_POINTS: usize = 200;

/// At most this many ground returns are sampled for [`ground_median`] (evenly, every k-th in
/// input order): a median of 8,192 samples is as good a level as the whole frame's (the readers'
/// intensities come in steps of 1/255, and the median of 8,192 rarely moves by one), and the
/// selection on a 120,000-point frame takes about 0.1 ms instead of 0.5.
pub const MAX_GROUND_SAMPLES: usize = 8192;

/// The frame's ground level: the median intensity of the points within [`GROUND_BAND_M`] of
/// z = 0 and [`GROUND_RANGE_M`] of the ego (the upper median for an even count; of every k-th
/// such point in input order when there are more than [`MAX_GROUND_SAMPLES`], k the smallest
/// that leaves at most that many), or `None` with fewer than [`MIN_GROUND_POINTS`] of them.
/// Points in the keyframe's ego frame.
pub fn ground_median(points_in_ego: &[Point]) -> Option<f32> {
    let range_sq = GROUND_RANGE_M * GROUND_RANGE_M;
    // One branch-free pass: every intensity is written, the count moves on for ground returns.
    let mut ground = vec![0.0f32; points_in_ego.len()];
    let mut count = 0;
    for p in points_in_ego {
        let is_ground = (p.z_m.abs() < GROUND_BAND_M)
            & (p.x_m * p.x_m + p.y_m * p.y_m < range_sq)
            & p.intensity.is_finite();
        ground[count] = p.intensity;
        count += is_ground as usize;
    }
    if count < MIN_GROUND_POINTS {
        return None;
    }
    let stride = count.div_ceil(MAX_GROUND_SAMPLES);
    let samples = count.div_ceil(stride);
    for i in 1..samples {
        ground[i] = ground[i * stride];
    }
    ground.truncate(samples);
    let middle = ground.len() / 2;
    let (_, median, _) = ground.select_nth_unstable_by(middle, f32::total_cmp);
    Some(*median)
}

/// The most a ground level changes a frame's intensities, up or down ([`Levelling::gain`]):
/// sensors differ in gain by a factor of two or three; a ground far darker than that (a 16-bit
/// channel whose road reads 3 of 65,535, say) would otherwise be multiplied into features an
/// FP16 model cannot hold.
pub const MAX_LEVEL_GAIN: f32 = 8.0;

/// How one frame was brought to a model's ground level ([`for_model_levelled`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Levelling {
    /// The frame's ground level as read ([`ground_median`], reflectivity 0..1).
    pub ground_median: f32,
    /// What the frame's intensities were multiplied by before the feature scale:
    /// `ground_level / ground_median`, kept within 1 / [`MAX_LEVEL_GAIN`] ..= [`MAX_LEVEL_GAIN`].
    pub gain: f32,
}

/// The points with their intensity as the model's `intensity` feature, and how the frame was
/// levelled: `feature_scale` times, when the model has a ground level and the frame a positive
/// [`ground_median`], the [`Levelling::gain`] (see the [module docs](self)); `None` when the
/// frame was not levelled. What training pillarizes and what the engine pillarizes, so both
/// give a model the same features. Borrowed when the factor is 1.
pub fn for_model_levelled<'a>(
    points_in_ego: Cow<'a, [Point]>,
    spec: &IntensitySpec,
) -> (Cow<'a, [Point]>, Option<Levelling>) {
    let levelling = spec.ground_level.and_then(|level| {
        let median = ground_median(&points_in_ego).filter(|&m| m > 0.0)?;
        let gain = (level / median).clamp(1.0 / MAX_LEVEL_GAIN, MAX_LEVEL_GAIN);
        Some(Levelling { ground_median: median, gain })
    });
    let factor = spec.feature_scale * levelling.map_or(1.0, |l| l.gain);
    if factor == 1.0 {
        return (points_in_ego, levelling);
    }
    let mut owned = points_in_ego.into_owned();
    for p in &mut owned {
        p.intensity *= factor;
    }
    (Cow::Owned(owned), levelling)
}

/// [`for_model_levelled`]'s points alone.
pub fn for_model<'a>(points_in_ego: Cow<'a, [Point]>, spec: &IntensitySpec) -> Cow<'a, [Point]> {
    for_model_levelled(points_in_ego, spec).0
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
        let unit = IntensitySpec::reflectivity(1.0);
        assert!(matches!(for_model(Cow::Borrowed(&points), &unit), Cow::Borrowed(_)));
        let scaled = for_model(Cow::Borrowed(&points), &IntensitySpec::reflectivity(255.0));
        assert_eq!(scaled.iter().map(|p| p.intensity).collect::<Vec<_>>(), [127.5, 255.0]);
        // Too few ground returns for a level: the plain scale.
        let levelled = IntensitySpec::reflectivity(255.0).with_ground_level(0.05);
        assert_eq!(for_model(Cow::Borrowed(&points), &levelled), scaled);
    }

    /// A road of 300 returns at `road` and 100 at `paint`, a wall of 50 at 0.9 above the band
    /// and 50 road returns beyond the range, all times `gain`.
    fn street(road: f32, paint: f32, gain: f32) -> Vec<Point> {
        let at = |x_m: f32, z_m: f32, intensity: f32| Point {
            x_m,
            y_m: 1.0,
            z_m,
            intensity: intensity * gain,
            time_lag_s: 0.0,
        };
        let mut points = Vec::new();
        for i in 0..300 {
            points.push(at(i as f32 * 0.1, -0.05 + (i % 7) as f32 * 0.02, road));
        }
        for i in 0..100 {
            points.push(at(i as f32 * 0.2, 0.0, paint));
        }
        for i in 0..50 {
            points.push(at(10.0, 0.5 + i as f32 * 0.1, 0.9));
            points.push(at(45.0 + i as f32, 0.0, 0.9));
        }
        points
    }

    #[test]
    fn the_ground_level_is_the_median_of_the_near_ground_returns() {
        assert_eq!(ground_median(&street(0.03, 0.4, 1.0)), Some(0.03));
        // Returns above the band and beyond the range do not count, however many.
        let mut road = street(0.03, 0.4, 1.0)[..300].to_vec();
        for i in 0..400 {
            road.push(Point { x_m: 3.0, z_m: 0.3 + i as f32 * 0.01, intensity: 0.9, ..Point::default() });
            road.push(Point { x_m: 28.3, y_m: -28.3, intensity: 0.9, ..Point::default() });
        }
        assert_eq!(ground_median(&road), Some(0.03));
        assert_eq!(ground_median(&street(0.03, 0.4, 1.0)[..150]), None);
        let mut nan = street(0.03, 0.4, 1.0);
        nan.iter_mut().take(250).for_each(|p| p.intensity = f32::NAN);
        assert_eq!(ground_median(&nan), None);
    }

    #[test]
    fn a_large_frame_is_sampled_to_nearly_the_same_level() {
        // 30,000 ground returns over 0..99 of 255 in a pseudo-random order, and 30,000 above the band.
        let mut points = Vec::new();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for i in 0..30_000u32 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let level = (state % 100) as f32 / 255.0;
            points.push(Point {
                x_m: (i % 50) as f32 * 0.5,
                y_m: 2.0,
                z_m: 0.0,
                intensity: level,
                time_lag_s: 0.0,
            });
            points.push(Point { x_m: 5.0, y_m: 2.0, z_m: 1.5, intensity: 1.0, time_lag_s: 0.0 });
        }
        let mut exact: Vec<f32> = points.iter().filter(|p| p.z_m == 0.0).map(|p| p.intensity).collect();
        exact.sort_by(f32::total_cmp);
        let sampled = ground_median(&points).unwrap();
        assert!(
            (sampled - exact[exact.len() / 2]).abs() <= 1.0 / 255.0 + 1e-6,
            "{sampled} vs {}",
            exact[exact.len() / 2]
        );
    }

    #[test]
    fn a_ground_level_makes_the_feature_independent_of_the_sensor_gain() {
        let spec = IntensitySpec::reflectivity(255.0).with_ground_level(0.05);
        let features = |gain: f32| -> Vec<f32> {
            for_model(Cow::Owned(street(0.03, 0.3, gain)), &spec).iter().map(|p| p.intensity).collect()
        };
        let (bright, dark) = (features(1.0), features(0.25));
        // The road reads at the level (x 255), paint keeps its contrast of 10 to the road.
        assert!((bright[0] - 0.05 * 255.0).abs() < 1e-3, "{}", bright[0]);
        assert!((bright[300] - 0.5 * 255.0).abs() < 1e-2, "{}", bright[300]);
        for (b, d) in bright.iter().zip(&dark) {
            assert!((b - d).abs() <= 1e-4 * b.abs().max(1.0), "{b} vs {d}");
        }
        // Without a level the gain passes through; a dark ground is left alone.
        let plain = for_model(Cow::Owned(street(0.03, 0.3, 0.25)), &IntensitySpec::reflectivity(255.0));
        assert!((plain[0].intensity - 0.03 * 0.25 * 255.0).abs() < 1e-4);
        let black = for_model(Cow::Owned(street(0.0, 0.0, 1.0)), &spec);
        assert_eq!(black[0].intensity, 0.0);
        assert_eq!(black[450].intensity, 0.9 * 255.0);
        // A ground 1,000 times darker than the level is raised by at most MAX_LEVEL_GAIN.
        let dark = for_model(Cow::Owned(street(0.05e-3, 0.3, 1.0)), &spec);
        assert_eq!(dark[450].intensity, 0.9 * 255.0 * MAX_LEVEL_GAIN);
        let bright = for_model(Cow::Owned(street(0.9, 0.3, 1.0)), &spec);
        assert_eq!(bright[0].intensity, 0.9 * 255.0 / MAX_LEVEL_GAIN);
    }

    #[test]
    fn normalising_divides_by_the_full_scale() {
        let mut points = cloud(&[0.0, 51.0, 255.0]);
        normalise(&mut points, 255.0);
        let values: Vec<f32> = points.iter().map(|p| p.intensity).collect();
        assert_eq!(values, [0.0, 51.0 / 255.0, 1.0]);
    }
}
