//! The bench's point cloud: a file read every frame, or a synthetic sweep made once.

use std::borrow::Cow;
use std::path::PathBuf;

use lidar2map::points::{read_points, Point, PointFormat};
use lidar2map::{Error, Result};

use super::BenchArgs;

/// Points of the synthetic sweep used without `--points`.
pub const SYNTHETIC_POINTS: usize = 34_688;

/// Where each frame's points come from.
#[derive(Debug)]
pub enum PointSource {
    /// Read from a file every frame (the read is a timed stage).
    File { path: PathBuf, format: PointFormat },
    /// Generated once.
    Synthetic(Vec<Point>),
}

impl PointSource {
    /// The source `--points` / `--format` ask for.
    pub fn from_args(args: &BenchArgs) -> Result<PointSource> {
        Ok(match (&args.points, &args.format) {
            (Some(path), Some(name)) => PointSource::File { path: path.clone(), format: parse_format(name)? },
            (Some(path), None) => {
                PointSource::File { path: path.clone(), format: PointFormat::from_path(path)? }
            }
            (None, _) => PointSource::Synthetic(synthetic_sweep(SYNTHETIC_POINTS)),
        })
    }

    /// One frame's points (read now from a file).
    pub fn frame(&self) -> Result<Cow<'_, [Point]>> {
        match self {
            PointSource::File { path, format } => Ok(Cow::Owned(read_points(path, *format)?.points)),
            PointSource::Synthetic(points) => Ok(Cow::Borrowed(points)),
        }
    }

    /// Whether a file is read each frame.
    pub fn is_file(&self) -> bool {
        matches!(self, PointSource::File { .. })
    }

    /// What the report names as the input.
    pub fn describe(&self) -> String {
        match self {
            PointSource::File { path, .. } => path.display().to_string(),
            PointSource::Synthetic(_) => "synthetic 32-beam sweep".to_string(),
        }
    }
}

fn parse_format(name: &str) -> Result<PointFormat> {
    match name.to_ascii_lowercase().as_str() {
        "nuscenes" => Ok(PointFormat::NuScenesBin),
        "kitti" => Ok(PointFormat::KittiBin),
        "pcd" => Ok(PointFormat::Pcd),
        "av2" => Ok(PointFormat::Av2Feather),
        other => Err(Error::InvalidArgument(format!(
            "bench --format: expected nuscenes, kitti, pcd or av2, found {other:?}"
        ))),
    }
}

/// A deterministic synthetic sweep in the ego frame: 32 beams from 1.84 m height hitting a
/// flat ground or a wall ring at 25 m, intensities varying with azimuth.
pub fn synthetic_sweep(num_points: usize) -> Vec<Point> {
    const BEAMS: usize = 32;
    const SENSOR_HEIGHT_M: f32 = 1.84;
    let per_beam = num_points.div_ceil(BEAMS);
    (0..num_points)
        .map(|i| {
            let beam = i % BEAMS;
            let azimuth_rad = (i / BEAMS) as f32 / per_beam as f32 * std::f32::consts::TAU;
            // Beams from -30 deg to +10 deg elevation, like an HDL-32E.
            let elevation_rad = (-30.0 + 40.0 * beam as f32 / (BEAMS - 1) as f32).to_radians();
            let range_m = if elevation_rad < -0.02 { SENSOR_HEIGHT_M / -elevation_rad.tan() } else { 25.0 };
            let range_m = range_m.min(25.0);
            let z_m = SENSOR_HEIGHT_M + range_m * elevation_rad.tan();
            Point {
                x_m: range_m * azimuth_rad.cos(),
                y_m: range_m * azimuth_rad.sin(),
                z_m,
                intensity: (azimuth_rad * 7.0).sin().abs() * 0.4,
                time_lag_s: 0.0,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_sweep_lies_in_the_map_grid() {
        let points = synthetic_sweep(SYNTHETIC_POINTS);
        assert_eq!(points.len(), SYNTHETIC_POINTS);
        let grid = lidar2map::GridSpec::MAP_SETTING;
        let inside = points.iter().filter(|p| grid.cell_of(p.x_m, p.y_m, p.z_m).is_some()).count();
        assert!(inside > points.len() / 2, "{inside}");
    }
}
