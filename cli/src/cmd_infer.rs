//! `lidar2map infer`: one LiDAR sweep through a student model to a local-map picture.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use lidar2map::engine::{Engine, Provider};
use lidar2map::metrics::IouAccumulator;
use lidar2map::points::{read_points, PointFormat};
use lidar2map::pose::Pose;
use lidar2map::render::{render_comparison, render_local_map, write_labels_png};
use lidar2map::sweeps::{accumulate_sweeps, Sweep};
use lidar2map::{Error, Result};
use lidar2map_export::data::geojson::read_polygons;
use lidar2map_export::data::rasterize::{rasterize_ego_patch, MapGeometry, RasterOptions};

/// Arguments of `lidar2map infer`.
#[derive(Debug, Args)]
pub struct InferArgs {
    /// The student model (`.onnx` exported by `lidar2map export`).
    #[arg(long)]
    pub model: PathBuf,
    /// The LiDAR sweep.
    #[arg(long)]
    pub points: PathBuf,
    /// Point format: nuscenes, kitti, pcd or av2 (default: from the file name).
    #[arg(long)]
    pub format: Option<String>,
    /// The LiDAR's pose in the ego frame: `x,y,z,yaw_deg`, or 16 comma-separated numbers of a
    /// row-major 4 x 4 matrix (nuScenes `lidar2ego`). Default: identity (points already in
    /// the ego frame), except for Argoverse 2 files, whose rear-axle frame is lifted onto the
    /// road by 0.33 m (`0,0,0.33,0`).
    #[arg(long, allow_hyphen_values = true)]
    pub ego_from_sensor: Option<String>,
    /// The picture to write (PNG, with legend and scale bar).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the labels as an 8-bit PNG of class indices (grid layout, row 0 = y_min).
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Intra-op threads of ONNX Runtime.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Execution provider: cpu, cuda or tensorrt (falls back to cpu when unavailable).
    #[arg(long, default_value = "cpu")]
    pub provider: String,
    /// Score the local map against a drivable-area GeoJSON (`Polygon` / `MultiPolygon` in the
    /// world frame, metres, e.g. the nuScenes devkit's `drivable_area` layer): the polygons'
    /// contours are the boundary class, rasterised as in training. Prints the boundary IoU and
    /// writes a prediction-vs-truth picture (`--comparison`). Needs `--world-from-ego`.
    #[arg(long)]
    pub truth_geojson: Option<PathBuf>,
    /// The ego pose in that world frame: `x,y,z,yaw_deg` or 16 numbers of a row-major 4 x 4
    /// matrix (nuScenes `ego2global`).
    #[arg(long, allow_hyphen_values = true)]
    pub world_from_ego: Option<String>,
    /// Where `--truth-geojson` writes its picture (default: `<OUT>` with `.vs_truth.png`).
    #[arg(long)]
    pub comparison: Option<PathBuf>,
}

/// The truth `--truth-geojson` asks for: the polygons' contours rasterised on the model's grid
/// around the ego, as the boundary class.
fn geojson_truth(args: &InferArgs, grid: &lidar2map::GridSpec) -> Result<Option<(PathBuf, Vec<u8>)>> {
    let Some(path) = &args.truth_geojson else {
        if args.world_from_ego.is_some() || args.comparison.is_some() {
            return Err(Error::InvalidArgument(
                "--world-from-ego and --comparison are for --truth-geojson, which was not given".into(),
            ));
        }
        return Ok(None);
    };
    let Some(pose) = &args.world_from_ego else {
        return Err(Error::InvalidArgument(format!(
            "--truth-geojson {}: needs --world-from-ego (the ego pose in the GeoJSON's frame, e.g. nuScenes ego2global)",
            path.display()
        )));
    };
    let world_from_ego = parse_pose("--world-from-ego", pose)?;
    let areas = read_polygons(path)?;
    let map = MapGeometry { boundary_areas: areas, ..MapGeometry::default() };
    let truth = rasterize_ego_patch(
        &map,
        &world_from_ego.to_bev(),
        grid,
        &RasterOptions::for_resolution(grid.resolution_m),
    )?;
    let comparison = args.comparison.clone().unwrap_or_else(|| args.out.with_extension("vs_truth.png"));
    Ok(Some((comparison, truth.labels)))
}

/// Runs the inference and writes the pictures.
pub fn run(args: &InferArgs) -> Result<()> {
    let format = match &args.format {
        Some(name) => name.parse::<PointFormat>()?,
        None => PointFormat::from_path(&args.points)?,
    };
    let ego_from_sensor = match &args.ego_from_sensor {
        Some(text) => parse_pose("--ego-from-sensor", text)?,
        None if format == PointFormat::Av2Feather => {
            Pose::from_translation_m([0.0, 0.0, lidar2map::points::AV2_EGO_ORIGIN_HEIGHT_M])
        }
        None => Pose::identity(),
    };
    let provider = Provider::parse(&args.provider)?;

    let t = Instant::now();
    let mut builder = Engine::builder(&args.model).with_provider(provider).with_provider_fallback(true);
    if let Some(n) = args.threads {
        builder = builder.with_threads(n);
    }
    let engine = builder.commit()?;
    let load = t.elapsed();
    let meta = engine.meta();
    let truth = geojson_truth(args, &meta.grid)?;
    println!(
        "model: {} ({}, intensity feature {} x {}{}, {} classes, {} x {} cells at {} m, provider {}{})",
        args.model.display(),
        meta.precision.as_str(),
        meta.intensity.points,
        meta.intensity.feature_scale,
        meta.intensity.ground_level.map(|l| format!(", ground brought to {l}")).unwrap_or_default(),
        meta.classes.len(),
        meta.grid.rows(),
        meta.grid.cols(),
        meta.grid.resolution_m,
        engine.provider(),
        engine
            .fallback_reason()
            .map(|r| format!(", fell back from {}: {r}", engine.requested_provider()))
            .unwrap_or_default()
    );

    let t = Instant::now();
    let cloud = read_points(&args.points, format)?;
    let sweep = Sweep {
        points_in_sensor: &cloud.points,
        ego_from_sensor,
        world_from_ego: Pose::identity(),
        timestamp_s: 0.0,
    };
    let accumulated = accumulate_sweeps(&[sweep], &meta.sweeps)?;
    let read = t.elapsed();
    if cloud.dropped_points > 0 {
        println!(
            "note: {} of {} points dropped by the reader (a ring value that is not a laser index)",
            cloud.dropped_points,
            cloud.dropped_points + cloud.len()
        );
    }
    println!(
        "intensity: stored values divided by {} (read as reflectivity 0..1)",
        cloud.intensity_full_scale
    );
    if args.ego_from_sensor.is_none() {
        if format == PointFormat::Av2Feather {
            println!(
                "note: Argoverse 2 points are in its rear-axle frame; lifted by {} m onto the road-level ego frame models use",
                lidar2map::points::AV2_EGO_ORIGIN_HEIGHT_M
            );
        } else {
            println!("note: {format} points are in the sensor frame; without --ego-from-sensor they are taken as ego-frame points");
        }
    }

    let (map, timings) = engine.infer_points(&accumulated.points_in_ego)?;
    if let Some(level) = meta.intensity.ground_level {
        match timings.stats.levelling {
            Some(l) => println!(
                "intensity: ground level {:.4} (median of the returns near z = 0), brought to the model's {:.4} (x {:.2})",
                l.ground_median, level, l.gain
            ),
            None => println!(
                "intensity: too few ground returns for a ground level (fewer than {} near z = 0, or all dark): used as read",
                lidar2map::points::intensity::MIN_GROUND_POINTS
            ),
        }
    }
    let t = Instant::now();
    render_local_map(&map, Some(&accumulated.points_in_ego)).save_png(&args.out)?;
    if let Some(labels) = &args.labels {
        write_labels_png(&map, labels)?;
    }
    let render = t.elapsed();

    let a = accumulated.stats;
    let p = timings.stats.pillarization;
    println!(
        "points: read {}, dropped {} (near sensor {}, non-finite {}, outside the grid {}, over the {}-point budget {}), used {}",
        cloud.len(),
        cloud.len().saturating_sub(p.kept),
        a.dropped_near_sensor,
        a.dropped_non_finite + p.dropped_non_finite,
        p.dropped_outside_grid + timings.stats.points_cropped,
        meta.sweeps.max_points,
        timings.stats.points_trimmed,
        p.kept
    );
    println!("pillars: {}", timings.stats.pillars);
    let cells = map.labels().len().max(1);
    let shares: Vec<String> = map
        .class_names()
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let n = map.labels().iter().filter(|&&l| l as usize == i).count();
            format!("{name} {:.1}%", 100.0 * n as f64 / cells as f64)
        })
        .collect();
    println!("cells: {}", shares.join(", "));
    println!(
        "time: load {}, read {}, pillarize {}, run {}, softmax/argmax {}, render {}",
        ms(load),
        ms(read),
        ms(timings.pillarize),
        ms(timings.run),
        ms(timings.softmax_argmax),
        ms(render)
    );
    match &args.labels {
        Some(labels) => println!("wrote {} and {}", args.out.display(), labels.display()),
        None => println!("wrote {}", args.out.display()),
    }
    if let (Some((picture, labels)), Some(geojson)) = (truth, &args.truth_geojson) {
        score_against(&map, &labels, &accumulated.points_in_ego, geojson, &picture)?;
    }
    Ok(())
}

/// Prints the boundary IoU of `map` against the GeoJSON's contours and writes the picture.
fn score_against(
    map: &lidar2map::local_map::LocalMap,
    truth: &[u8],
    points_in_ego: &[lidar2map::points::Point],
    geojson: &std::path::Path,
    picture: &std::path::Path,
) -> Result<()> {
    let classes = map.class_names();
    let boundary = classes.iter().position(|c| c == "boundary").ok_or_else(|| {
        Error::InvalidArgument(format!(
            "--truth-geojson: the model has no boundary class (its classes: {})",
            classes.join(", ")
        ))
    })?;
    let mut iou = IouAccumulator::new(classes.len());
    iou.add(map.labels(), truth, None)?;
    let report = iou.report();
    // Undefined (no boundary cell in the prediction or the truth) is "n/a", not 0.
    let value = report.iou[boundary].map_or_else(|| "n/a".to_string(), |v| format!("{:.1} %", 100.0 * v));
    let truth_cells = truth.iter().filter(|&&l| usize::from(l) == boundary).count();
    let predicted = map.labels().iter().filter(|&&l| usize::from(l) == boundary).count();
    println!(
        "boundary IoU {value} against the contours of {} ({truth_cells} truth cells, {predicted} predicted; the other classes are not in a drivable area)",
        geojson.display()
    );
    let caption = format!("truth: drivable-area contours of {}\nboundary IoU {value}", geojson.display());
    render_comparison(map, truth, points_in_ego, &caption)?.save_png(picture)?;
    println!("wrote {}", picture.display());
    Ok(())
}

fn ms(d: Duration) -> String {
    format!("{:.1} ms", d.as_secs_f64() * 1e3)
}

/// Parses the value of `flag`: `x,y,z,yaw_deg` or a row-major 4 x 4 matrix of 16 numbers.
fn parse_pose(flag: &str, text: &str) -> Result<Pose> {
    let values: std::result::Result<Vec<f64>, _> = text.split(',').map(|s| s.trim().parse::<f64>()).collect();
    let bad = || {
        Error::InvalidArgument(format!(
            "{flag}: expected x,y,z,yaw_deg or 16 comma-separated numbers (row-major 4 x 4), found {text:?}"
        ))
    };
    let values = values.map_err(|_| bad())?;
    match values.as_slice() {
        [x, y, z, yaw_deg] => {
            let half = yaw_deg.to_radians() / 2.0;
            Pose::from_translation_quaternion([*x, *y, *z], [half.cos(), 0.0, 0.0, half.sin()])
        }
        v if v.len() == 16 => {
            let mut m = [[0f64; 4]; 4];
            for (i, value) in v.iter().enumerate() {
                m[i / 4][i % 4] = *value;
            }
            Pose::from_matrix_row_major(&m)
        }
        _ => Err(bad()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_parse_in_both_forms() {
        let p = parse_pose("--ego-from-sensor", "1,2,3,90").unwrap();
        let q = p.transform_point([1.0, 0.0, 0.0]);
        assert!((q[0] - 1.0).abs() < 1e-9 && (q[1] - 3.0).abs() < 1e-9 && (q[2] - 3.0).abs() < 1e-9, "{q:?}");
        let m = parse_pose("--ego-from-sensor", "1,0,0,5, 0,1,0,6, 0,0,1,7, 0,0,0,1").unwrap();
        assert_eq!(m.translation_m(), [5.0, 6.0, 7.0]);
        let e = parse_pose("--world-from-ego", "1,2").unwrap_err().to_string();
        assert!(e.contains("--world-from-ego") && e.contains("x,y,z,yaw_deg"), "{e}");
        assert!(parse_pose("--ego-from-sensor", "a,b,c,d").is_err());
    }
}
