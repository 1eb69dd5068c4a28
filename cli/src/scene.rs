//! One dataset scene (a nuScenes scene or an Argoverse 2 log, see [`Dataset`]) through the SDK:
//! each frame's sweeps (a nuScenes keyframe, an AV2 sweep) accumulated into its ego frame,
//! the student model run by the [`Engine`], the local maps scored against the ground truth and
//! fused into a [`GlobalMap`] with the keyframes' ego poses; then the fused map scored against
//! the ground truth of the world rectangle the drive covered.
//!
//! Used by `lidar2map map`, `lidar2map eval` and by the demo's last stage.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::engine::Engine;
use lidar2map::global_map::{
    GlobalMap, GlobalMapConfig, LocalMapView, Raster, Storage, WorldRect, UNOBSERVED_LABEL,
};
use lidar2map::metrics::{IouAccumulator, IouReport};
use lidar2map::pose::BevPose;
use lidar2map::render::{
    render_comparison, render_local_map, render_world_comparison, write_label_raster_png, write_labels_png,
};
use lidar2map::sweeps::{accumulate_sweeps, Sweep};
use lidar2map::{Error, GridSpec, Result};
use lidar2map_export::data::geometry::Rect;
use lidar2map_export::data::rasterize::{rasterize_world_rect, MapGeometry, RasterOptions};
use lidar2map_export::data::sample::{LidarSweep, SampleOptions, TrainingSample};
use lidar2map_export::data::source::Dataset;
use serde::Serialize;

/// What to write besides the fused map.
#[derive(Clone, Debug, Default)]
pub struct SceneOptions {
    /// Write, for every keyframe, `NNN.pred.png` and `NNN.truth.png` (8-bit class indices, the
    /// layout of [`write_labels_png`]) and `NNN.png` (LiDAR, prediction, ground truth side by
    /// side) into this folder.
    pub frames_dir: Option<PathBuf>,
    /// Show a progress bar.
    pub progress: bool,
    /// Global map storage (f16 by default).
    pub storage: Option<Storage>,
    /// Log-odds clamping bounds (min, max); the SDK's defaults when `None`.
    pub clamp: Option<(f32, f32)>,
    /// Integrate only local-map cells within this range of the ego (metres).
    pub max_range_m: Option<f64>,
}

/// One keyframe's result.
#[derive(Clone, Debug, Serialize)]
pub struct FrameResult {
    /// Position in the scene (0-based).
    pub index: usize,
    /// Sample token.
    pub token: String,
    /// Points given to the engine (accumulated sweeps).
    pub points: usize,
    /// Non-empty pillars.
    pub pillars: usize,
    /// IoU of this keyframe's local map against its ground truth.
    pub iou: IouReport,
    /// Engine time (pillarization, ONNX Runtime, softmax), seconds.
    pub engine_s: f64,
}

/// A scene's result.
#[derive(Debug)]
pub struct SceneResult {
    /// Per keyframe.
    pub frames: Vec<FrameResult>,
    /// Single-frame IoU, intersections and unions summed over all keyframes (the reference's
    /// validation metric).
    pub single_frame: IouReport,
    /// The counts behind [`SceneResult::single_frame`] (to pool several scenes).
    pub single_frame_counts: IouAccumulator,
    /// Mean over keyframes of each keyframe's own mIoU.
    pub mean_frame_miou: f64,
    /// IoU of the fused global map against the ground truth, over the observed cells.
    pub fused: IouReport,
    /// The fused map.
    pub map: GlobalMap,
    /// The fused map rasterised over the drive's rectangle.
    pub fused_raster: Raster,
    /// The ground truth of the same cells.
    pub truth_raster: Vec<u8>,
    /// Keyframes per second of the engine alone (pillarization + inference + softmax).
    pub engine_fps: f64,
    /// Keyframes per second of warping and fusing the local maps.
    pub fuse_fps: f64,
}

fn bar(len: u64, what: &str) -> ProgressBar {
    ProgressBar::new(len).with_style(
        ProgressStyle::with_template(&format!(
            "{what} {{bar:30}} {{pos}}/{{len}} [{{elapsed}} < {{eta}}] {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    )
}

/// The world rectangle the local grids of `poses` cover, snapped outwards to whole cells of
/// `resolution_m` (so a raster of it and the global map's cells coincide).
fn drive_rect(grid: &GridSpec, poses: &[BevPose], resolution_m: f64) -> Result<(WorldRect, usize, usize)> {
    let corners = [
        (grid.x_min_m, grid.y_min_m),
        (grid.x_max_m, grid.y_min_m),
        (grid.x_min_m, grid.y_max_m),
        (grid.x_max_m, grid.y_max_m),
    ];
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in poses {
        let (s, c) = p.yaw_rad.sin_cos();
        for &(x, y) in &corners {
            let (x, y) = (f64::from(x), f64::from(y));
            let (wx, wy) = (p.x_m + c * x - s * y, p.y_m + s * x + c * y);
            (x0, y0, x1, y1) = (x0.min(wx), y0.min(wy), x1.max(wx), y1.max(wy));
        }
    }
    if poses.is_empty() || !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
        return Err(Error::InvalidArgument("scene: no finite keyframe pose".into()));
    }
    let (gx0, gy0) = ((x0 / resolution_m).floor() as i64, (y0 / resolution_m).floor() as i64);
    let (gx1, gy1) = ((x1 / resolution_m).ceil() as i64, (y1 / resolution_m).ceil() as i64);
    let (cols, rows) = ((gx1 - gx0) as usize, (gy1 - gy0) as usize);
    let rect = WorldRect {
        x_min_m: gx0 as f64 * resolution_m,
        y_min_m: gy0 as f64 * resolution_m,
        x_max_m: gx1 as f64 * resolution_m,
        y_max_m: gy1 as f64 * resolution_m,
    };
    Ok((rect, rows, cols))
}

/// The map ground truth on exactly the cells of `rect` (`rows` x `cols` of `resolution_m`,
/// row 0 = southern edge), from the rasteriser's world-rectangle placement.
fn truth_of_rect(
    map: &MapGeometry,
    rect: &WorldRect,
    rows: usize,
    cols: usize,
    resolution_m: f32,
) -> Result<Vec<u8>> {
    let rect = Rect { x_min: rect.x_min_m, y_min: rect.y_min_m, x_max: rect.x_max_m, y_max: rect.y_max_m };
    let (labels, grid, _) =
        rasterize_world_rect(map, &rect, resolution_m, &RasterOptions::for_resolution(resolution_m))?;
    if grid.rows() != rows || grid.cols() != cols {
        return Err(Error::Internal(format!(
            "ground-truth grid {} x {} for a {rows} x {cols} raster",
            grid.rows(),
            grid.cols()
        )));
    }
    Ok(labels.labels)
}

/// Runs `engine` over the frames of `scene` (see the [module docs](self)). The frames hold
/// the sweeps the dataset was set to ([`Dataset::set_sweeps_per_frame`]); the engine's sweep
/// spec decides how many are accumulated.
pub fn run_scene(
    engine: &Engine,
    dataset: &Dataset,
    scene: &str,
    options: &SceneOptions,
) -> Result<SceneResult> {
    let meta = engine.meta();
    let grid = meta.grid;
    let frames = dataset.scene_frames(scene)?;
    if frames.is_empty() {
        return Err(Error::InvalidArgument(format!("scene {scene}: no keyframes")));
    }
    let map_geometry = dataset.scene_map(scene)?;
    if let Some(dir) = &options.frames_dir {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let mut config = GlobalMapConfig::new(meta.classes.clone(), f64::from(grid.resolution_m));
    if let Some(storage) = options.storage {
        config.storage = storage;
    }
    if let Some((min, max)) = options.clamp {
        (config.log_odds_min, config.log_odds_max) = (min, max);
    }
    config.max_range_m = options.max_range_m;
    let mut global = GlobalMap::new(config)?;
    let sample_options = SampleOptions {
        load_points: true,
        map_grid: Some(grid),
        raster: RasterOptions::for_resolution(grid.resolution_m),
        ..SampleOptions::default()
    };

    let progress = if options.progress { bar(frames.len() as u64, scene) } else { ProgressBar::hidden() };
    let (mut engine_time, mut fuse_time) = (Duration::ZERO, Duration::ZERO);
    let mut single = IouAccumulator::new(meta.classes.len());
    let mut results = Vec::with_capacity(frames.len());
    let mut poses = Vec::with_capacity(frames.len());
    for (index, frame) in frames.iter().enumerate() {
        let sample = TrainingSample::load(frame, Some(&map_geometry), &sample_options)?;
        let truth = sample
            .map
            .as_ref()
            .map(|m| m.labels.clone())
            .ok_or_else(|| Error::Internal("map ground truth not rasterised".into()))?;
        let sweeps: Vec<Sweep<'_>> = sample.sweeps.iter().map(LidarSweep::as_sweep).collect();
        let accumulated = accumulate_sweeps(&sweeps, &meta.sweeps)?;
        let (local, timings) = engine.infer_points(&accumulated.points_in_ego)?;
        engine_time += timings.total();

        let t = Instant::now();
        global.integrate(LocalMapView::from(&local), &frame.world_from_ego)?;
        fuse_time += t.elapsed();
        poses.push(frame.world_from_ego.to_bev());

        let mut frame_iou = IouAccumulator::new(meta.classes.len());
        frame_iou.add(local.labels(), &truth, None)?;
        single.merge(&frame_iou)?;
        let iou = frame_iou.report();
        if let Some(dir) = &options.frames_dir {
            let stem = format!("{index:03}");
            write_labels_png(&local, dir.join(format!("{stem}.pred.png")))?;
            write_label_raster_png(
                &truth,
                local.rows(),
                local.cols(),
                dir.join(format!("{stem}.truth.png")),
            )?;
            let caption = format!(
                "{scene} keyframe {index} ({})\nmIoU {:.1} %: {}",
                frame.token,
                100.0 * iou.miou,
                class_ious(&meta.classes, &iou)
            );
            render_comparison(&local, &truth, &accumulated.points_in_ego, &caption)?
                .save_png(dir.join(format!("{stem}.png")))?;
            if index == 0 {
                render_local_map(&local, Some(&accumulated.points_in_ego))
                    .save_png(dir.join(format!("{stem}.local_map.png")))?;
            }
        }
        progress.set_message(format!("mIoU {:.1} %", 100.0 * single.report().miou));
        progress.inc(1);
        results.push(FrameResult {
            index,
            token: frame.token.clone(),
            points: accumulated.points_in_ego.len(),
            pillars: timings.stats.pillars,
            iou,
            engine_s: timings.total().as_secs_f64(),
        });
    }
    progress.finish_and_clear();

    let resolution_m = global.config().resolution_m;
    let (rect, rows, cols) = drive_rect(&grid, &poses, resolution_m)?;
    let fused_raster = global.rasterize(&rect)?;
    if fused_raster.rows != rows || fused_raster.cols != cols {
        return Err(Error::Internal(format!(
            "fused raster {} x {} for a {rows} x {cols} rectangle",
            fused_raster.rows, fused_raster.cols
        )));
    }
    let truth_raster = truth_of_rect(&map_geometry, &rect, rows, cols, grid.resolution_m)?;
    let observed: Vec<bool> = fused_raster.observations.iter().map(|&n| n > 0).collect();
    let mut fused = IouAccumulator::new(meta.classes.len());
    // Unobserved cells are masked out; give them a valid class so the accumulator accepts them.
    let fused_labels: Vec<u8> =
        fused_raster.labels.iter().map(|&l| if l == UNOBSERVED_LABEL { 0 } else { l }).collect();
    fused.add(&fused_labels, &truth_raster, Some(&observed))?;
    let n = results.len().max(1) as f64;
    let mean_frame_miou = results.iter().map(|r| r.iou.miou).sum::<f64>() / n;
    Ok(SceneResult {
        single_frame: single.report(),
        single_frame_counts: single,
        mean_frame_miou,
        fused: fused.report(),
        engine_fps: results.len() as f64 / engine_time.as_secs_f64().max(1e-9),
        fuse_fps: results.len() as f64 / fuse_time.as_secs_f64().max(1e-9),
        frames: results,
        map: global,
        fused_raster,
        truth_raster,
    })
}

/// `divider 40.1, ped_crossing 12.0, ...` (percent) for the foreground classes.
pub fn class_ious(classes: &[String], report: &IouReport) -> String {
    classes
        .iter()
        .zip(&report.iou)
        .skip(1)
        .map(|(name, iou)| match iou {
            Some(v) => format!("{name} {:.1}", 100.0 * v),
            None => format!("{name} n/a"),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Writes the fused map of `result`: its tiles (`dir/map/`), `dir/global_map.png` (the map
/// with the ego path) and `dir/global_vs_truth.png` (fused map next to the ground truth).
pub fn write_scene_map(result: &mut SceneResult, scene: &str, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    result.map.save(&dir.join("map"))?;
    result.map.render_png(&dir.join("global_map.png"))?;
    let path: Vec<(f64, f64)> = result
        .map
        .trajectory()
        .iter()
        .map(|p| {
            let t = p.translation_m();
            (t[0], t[1])
        })
        .collect();
    let caption = format!(
        "{scene}: {} keyframes fused\nmIoU fused {:.1} % vs single frame {:.1} %\nfused: {}",
        result.frames.len(),
        100.0 * result.fused.miou,
        100.0 * result.single_frame.miou,
        class_ious(result.map.config().class_names.as_slice(), &result.fused)
    );
    render_world_comparison(
        &result.fused_raster,
        &result.truth_raster,
        &result.map.config().class_names,
        &path,
        &caption,
    )?
    .save_png(dir.join("global_vs_truth.png"))?;
    Ok(())
}
