//! Prepared training samples: everything about a keyframe that does not change between epochs
//! (accumulated and pillarized points, ground-truth labels, resized camera images, the camera
//! frustum's BEV cells), computed once from a dataset (nuScenes layout or Argoverse 2, see
//! [`Dataset`]) and cached on disk.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::pillars::pillarize;
use lidar2map::points::budget::fit_to_budget;
use lidar2map::points::intensity::for_model;
use lidar2map::sweeps::{accumulate_sweeps, Sweep};
use lidar2map::{Error, Result};
use rayon::prelude::*;

use crate::data::rasterize::{MapGeometry, RasterOptions};
use crate::data::sample::{FrameRecord, LidarSweep, SampleOptions, TrainingSample};
use crate::data::source::Dataset;
use crate::data::split::split_scenes;
use crate::model::init::fnv1a;
use crate::teacher::{CameraGeometry, SplatIndex};

use super::config::TrainConfig;

/// One keyframe ready for training.
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedSample {
    /// Scene name.
    pub scene: String,
    /// Sample token.
    pub token: String,
    /// Per-point features, row-major `[N, 15]` (the SDK's pillarization).
    pub point_features: Vec<f32>,
    /// Flat cell per point, `row * cols + col`, `[N]`.
    pub cell_index: Vec<i64>,
    /// Class per cell, row-major `[rows, cols]`.
    pub labels: Vec<u8>,
    /// Camera images resized to the frustum's input size, `[cameras, 3, H, W]` RGB, 0..=255
    /// (empty without cameras).
    pub images: Vec<u8>,
    /// The BEV cell of every camera frustum point ([`SplatIndex::cell_of_point`]; empty
    /// without cameras).
    pub splat_cells: Vec<u32>,
}

impl PreparedSample {
    /// Number of points.
    pub fn num_points(&self) -> usize {
        self.cell_index.len()
    }
}

/// The shape every sample of a [`PreparedSet`] shares.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SampleLayout {
    /// Grid rows.
    pub rows: usize,
    /// Grid columns.
    pub cols: usize,
    /// Number of classes.
    pub classes: usize,
    /// Cameras per sample (0: no images).
    pub cameras: usize,
    /// Network input image `[height, width]`.
    pub image_size: [usize; 2],
    /// Depth bins of the frustum.
    pub depth_bins: usize,
    /// Image feature map `[h, w]`.
    pub feature_size: [usize; 2],
}

impl SampleLayout {
    /// The layout implied by a training configuration.
    pub fn of(config: &TrainConfig) -> Result<Self> {
        let frustum = &config.teacher.camera.frustum;
        Ok(SampleLayout {
            rows: config.student.grid.rows(),
            cols: config.student.grid.cols(),
            classes: config.student.classes.len(),
            cameras: config.camera_channels().len(),
            image_size: [frustum.image_height, frustum.image_width],
            depth_bins: frustum.depth_bins()?,
            feature_size: frustum.feature_size()?,
        })
    }

    /// Checks one sample against the layout.
    pub fn check(&self, s: &PreparedSample) -> Result<()> {
        let cells = self.rows * self.cols;
        let image_len = self.cameras * 3 * self.image_size[0] * self.image_size[1];
        let splat_len = self.cameras * self.depth_bins * self.feature_size[0] * self.feature_size[1];
        let problem = if s.point_features.len() != s.cell_index.len() * 15 {
            Some(format!("{} features for {} points", s.point_features.len(), s.cell_index.len()))
        } else if s.cell_index.is_empty() {
            Some("no points".to_string())
        } else if s.cell_index.iter().any(|&c| !(0..cells as i64).contains(&c)) {
            Some(format!("a cell index outside 0..{cells}"))
        } else if s.labels.len() != cells {
            Some(format!("{} labels, expected {cells}", s.labels.len()))
        } else if s.labels.iter().any(|&l| l as usize >= self.classes) {
            Some(format!("a label >= {} classes", self.classes))
        } else if s.images.len() != image_len {
            Some(format!("{} image bytes, expected {image_len}", s.images.len()))
        } else if s.splat_cells.len() != splat_len {
            Some(format!("{} frustum cells, expected {splat_len}", s.splat_cells.len()))
        } else {
            None
        };
        match problem {
            Some(p) => {
                Err(Error::InvalidArgument(format!("prepared sample {} (scene {}): {p}", s.token, s.scene)))
            }
            None => Ok(()),
        }
    }
}

/// Training and validation samples of a dataset.
#[derive(Clone, Debug)]
pub struct PreparedSet {
    /// What every sample looks like.
    pub layout: SampleLayout,
    /// Training keyframes.
    pub train: Vec<PreparedSample>,
    /// Validation keyframes (held-out scenes).
    pub val: Vec<PreparedSample>,
}

const MAGIC: &[u8; 8] = b"L2MPREP1";

/// Writes a sample in the cache format (little-endian, length-prefixed fields).
pub fn write_sample(path: &Path, s: &PreparedSample) -> Result<()> {
    let mut buf: Vec<u8> = Vec::with_capacity(16 + s.point_features.len() * 4 + s.cell_index.len() * 8);
    buf.extend_from_slice(MAGIC);
    for text in [&s.scene, &s.token] {
        buf.extend_from_slice(&(text.len() as u64).to_le_bytes());
        buf.extend_from_slice(text.as_bytes());
    }
    buf.extend_from_slice(&(s.point_features.len() as u64).to_le_bytes());
    s.point_features.iter().for_each(|v| buf.extend_from_slice(&v.to_le_bytes()));
    buf.extend_from_slice(&(s.cell_index.len() as u64).to_le_bytes());
    s.cell_index.iter().for_each(|v| buf.extend_from_slice(&v.to_le_bytes()));
    for bytes in [&s.labels, &s.images] {
        buf.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
        buf.extend_from_slice(bytes);
    }
    buf.extend_from_slice(&(s.splat_cells.len() as u64).to_le_bytes());
    s.splat_cells.iter().for_each(|v| buf.extend_from_slice(&v.to_le_bytes()));
    crate::onnx::write_atomic(path, &buf)
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    path: &'a Path,
}

impl Reader<'_> {
    fn take(&mut self, n: usize, what: &str) -> Result<&[u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or_else(|| {
            Error::format(
                self.path,
                format!("prepared sample: truncated in {what} (need {n} bytes at {})", self.at),
            )
        })?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn len(&mut self, what: &str, elem: usize) -> Result<usize> {
        let raw = self.take(8, what)?;
        let n =
            u64::from_le_bytes(raw.try_into().map_err(|_| Error::Internal("8-byte slice".into()))?) as usize;
        if n.saturating_mul(elem) > self.bytes.len() {
            return Err(Error::format(
                self.path,
                format!("prepared sample: {what} length {n} exceeds the file"),
            ));
        }
        Ok(n)
    }

    fn vec<T, const N: usize>(&mut self, what: &str, f: fn([u8; N]) -> T) -> Result<Vec<T>> {
        let n = self.len(what, N)?;
        let raw = self.take(n * N, what)?;
        Ok(raw.chunks_exact(N).map(|c| f(c.try_into().unwrap_or([0; N]))).collect())
    }

    fn text(&mut self, what: &str) -> Result<String> {
        let bytes = self.vec::<u8, 1>(what, |b| b[0])?;
        String::from_utf8(bytes)
            .map_err(|_| Error::format(self.path, format!("prepared sample: {what} is not UTF-8")))
    }
}

/// Reads a sample written by [`write_sample`].
pub fn read_sample(path: &Path) -> Result<PreparedSample> {
    let mut bytes = Vec::new();
    std::fs::File::open(path).and_then(|mut f| f.read_to_end(&mut bytes)).map_err(|e| Error::io(path, e))?;
    let mut r = Reader { bytes: &bytes, at: 0, path };
    if r.take(MAGIC.len(), "magic")? != MAGIC {
        return Err(Error::format(path, "prepared sample: bad magic (expected L2MPREP1)"));
    }
    let scene = r.text("scene")?;
    let token = r.text("token")?;
    let point_features = r.vec("point features", f32::from_le_bytes)?;
    let cell_index = r.vec("cell index", i64::from_le_bytes)?;
    let labels = r.vec::<u8, 1>("labels", |b| b[0])?;
    let images = r.vec::<u8, 1>("images", |b| b[0])?;
    let splat_cells = r.vec("frustum cells", u32::from_le_bytes)?;
    if r.at != bytes.len() {
        return Err(Error::format(path, format!("prepared sample: {} trailing bytes", bytes.len() - r.at)));
    }
    Ok(PreparedSample { scene, token, point_features, cell_index, labels, images, splat_cells })
}

/// The part of the configuration a prepared sample depends on, as a short hex key (the cache
/// folder's name).
pub fn cache_key(config: &TrainConfig, version: &str) -> String {
    let parts = serde_json::json!({
        "format": String::from_utf8_lossy(MAGIC),
        "version": version,
        "grid": config.student.grid,
        "classes": config.student.classes,
        "sweeps": config.sweeps,
        // The point budget's rule (`points::budget`): points outside the grid do not count, the
        // sweep that crosses it is thinned evenly (samples of the earlier rule were cut in
        // storage order).
        "point_budget": "grid-first-even-thinning",
        "cameras": config.camera_channels(),
        "frustum": config.teacher.camera.frustum,
        "raster": format!("{:?}", RasterOptions::for_resolution(config.student.grid.resolution_m)),
        "intensity": lidar2map::points::intensity::INTENSITY_CONVENTION,
        "intensity_feature_scale": config.student.intensity_feature_scale,
        "intensity_ground_level": config.student.intensity_ground_level,
        "mixed_sweep_counts": config.mixed_sweep_counts,
    });
    format!("{:016x}", fnv1a(parts.to_string().as_bytes()))
}

/// Prepares one keyframe: accumulates its sweeps into the keyframe's ego frame, pillarizes
/// them on the student's grid, rasterises the ground truth, resizes the camera images and
/// computes their frustum cells.
pub fn prepare_frame(
    frame: &FrameRecord,
    map: Option<&MapGeometry>,
    config: &TrainConfig,
    layout: &SampleLayout,
) -> Result<PreparedSample> {
    let grid = config.student.grid;
    let vehicles = config.student.classes.len() == 2;
    let opts = SampleOptions {
        load_points: true,
        raster: RasterOptions::for_resolution(grid.resolution_m),
        map_grid: (!vehicles).then_some(grid),
        vehicle_grid: vehicles.then_some(grid),
    };
    let sample = TrainingSample::load(frame, map, &opts)?;
    let sweeps: Vec<Sweep<'_>> = sample.sweeps.iter().map(LidarSweep::as_sweep).collect();
    let accumulated = accumulate_sweeps(&sweeps, &config.sweeps)?;
    let (kept, _) = fit_to_budget(&accumulated.points_in_ego, &grid, config.sweeps.max_points as usize);
    let points = for_model(kept, &config.student.intensity_spec());
    let pillars = pillarize(&points, &grid)?;
    let labels = match (sample.map, sample.vehicles) {
        (Some(map), _) => map.labels,
        (None, Some(v)) => v,
        (None, None) => return Err(Error::Internal("no ground truth rasterised".into())),
    };
    let (images, splat_cells) = camera_inputs(frame, config, layout)?;
    Ok(PreparedSample {
        scene: frame.scene.clone(),
        token: frame.token.clone(),
        point_features: pillars.features,
        cell_index: pillars.cell_index,
        labels,
        images,
        splat_cells,
    })
}

fn camera_inputs(
    frame: &FrameRecord,
    config: &TrainConfig,
    layout: &SampleLayout,
) -> Result<(Vec<u8>, Vec<u32>)> {
    let channels = config.camera_channels();
    if channels.is_empty() {
        return Ok((Vec::new(), Vec::new()));
    }
    let [h, w] = layout.image_size;
    let mut images = Vec::with_capacity(channels.len() * 3 * h * w);
    let mut geometry = Vec::with_capacity(channels.len());
    for channel in &channels {
        let camera = frame.cameras.iter().find(|c| c.channel == *channel).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "frame {} of scene {}: camera {channel} missing (has {:?}); use fewer cameras in the teacher config",
                frame.token,
                frame.scene,
                frame.cameras.iter().map(|c| c.channel.as_str()).collect::<Vec<_>>()
            ))
        })?;
        let decoded = image::open(&camera.path)
            .map_err(|e| Error::format(&camera.path, format!("camera image: {e}")))?
            .to_rgb8();
        let (src_w, src_h) = decoded.dimensions();
        let resized =
            image::imageops::resize(&decoded, w as u32, h as u32, image::imageops::FilterType::Triangle);
        for c in 0..3 {
            images.extend(resized.pixels().map(|p| p.0[c]));
        }
        let ego_from_camera = camera.keyframe_ego_from_camera(&frame.world_from_ego);
        let full = CameraGeometry::new(camera.intrinsics, ego_from_camera)?;
        geometry.push(full.resized(w as f64 / src_w.max(1) as f64, h as f64 / src_h.max(1) as f64));
    }
    let index = SplatIndex::new(
        &geometry,
        &config.teacher.camera.frustum,
        &config.student.grid,
        &burn::tensor::Device::flex(),
    )?;
    Ok((images, index.cell_of_point))
}

fn bar(len: u64, what: &str) -> ProgressBar {
    ProgressBar::new(len).with_style(
        ProgressStyle::with_template(&format!(
            "{what} {{bar:30}} {{pos}}/{{len}} [{{elapsed}} < {{eta}}] {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    )
}

/// Prepares (or reads from `cache_dir/<cache_key>/`) every keyframe (nuScenes) or sweep
/// (Argoverse 2) of `dataset`, split into training and validation scenes (AV2: logs) by
/// [`split_scenes`]. Frames hold the configuration's sweep count. Shows a progress bar.
///
/// # Errors
/// Besides the dataset's and the cache's own: [`Error::InvalidArgument`] when no training
/// scene is left after the split, or when the teacher needs cameras the dataset lacks
/// ([`Dataset::check_cameras`], before anything is prepared).
pub fn prepare_dataset(dataset: &mut Dataset, config: &TrainConfig, cache_dir: &Path) -> Result<PreparedSet> {
    config.validate()?;
    let layout = SampleLayout::of(config)?;
    dataset.set_sweeps_per_frame(config.sweeps.sweeps as usize);
    let dataset = &*dataset;
    dataset.check_cameras(&config.camera_channels())?;
    let root = dataset.root();
    let scenes = dataset.scene_names();
    let split = split_scenes(root, &scenes, config.val_fraction)?;
    if split.train.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "dataset {} ({}): no training scene after the split ({} scenes)",
            root.display(),
            dataset.describe(),
            scenes.len()
        )));
    }
    let dir = cache_dir.join(cache_key(config, &dataset.cache_name()));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let mut jobs: Vec<(bool, FrameRecord)> = Vec::new();
    for (is_val, names) in [(false, &split.train), (true, &split.val)] {
        for scene in names.iter() {
            for mut frame in dataset.scene_frames(scene)? {
                if config.mixed_sweep_counts && !is_val {
                    frame.sweeps.truncate(sweeps_for(&frame.token, config.sweeps.sweeps as usize));
                }
                jobs.push((is_val, frame));
            }
        }
    }
    // Maps by scene (each AV2 log has its own), each map read once (nuScenes: per location).
    let mut maps: HashMap<String, Arc<MapGeometry>> = HashMap::new();
    if config.student.classes.len() != 2 {
        let mut by_key: HashMap<String, Arc<MapGeometry>> = HashMap::new();
        for scene in split.train.iter().chain(&split.val) {
            let key = dataset.map_key(scene)?;
            let map = match by_key.get(&key) {
                Some(m) => m.clone(),
                None => {
                    let m = Arc::new(dataset.scene_map(scene)?);
                    by_key.insert(key, m.clone());
                    m
                }
            };
            maps.insert(scene.clone(), map);
        }
    }
    let progress = bar(jobs.len() as u64, "preparing frames");
    let results: Vec<Result<(bool, PreparedSample)>> = jobs
        .par_iter()
        .map(|(is_val, frame)| {
            let path: PathBuf = dir.join(format!("{}.bin", sanitize(&frame.token)));
            let sample = match read_sample(&path) {
                Ok(s) if s.token == frame.token && layout.check(&s).is_ok() => s,
                _ => {
                    let s = prepare_frame(frame, maps.get(&frame.scene).map(|m| &**m), config, &layout)?;
                    write_sample(&path, &s)?;
                    s
                }
            };
            progress.inc(1);
            Ok((*is_val, sample))
        })
        .collect();
    progress.finish_and_clear();
    let mut set = PreparedSet { layout, train: Vec::new(), val: Vec::new() };
    for r in results {
        let (is_val, sample) = r?;
        set.layout.check(&sample)?;
        if is_val {
            set.val.push(sample)
        } else {
            set.train.push(sample)
        }
    }
    Ok(set)
}

/// The number of sweeps a training keyframe carries under
/// [`TrainConfig::mixed_sweep_counts`]: 1 to `sweeps`, drawn evenly from the keyframe's token
/// (the same for every seed, so the prepared-sample cache serves them all).
pub fn sweeps_for(token: &str, sweeps: usize) -> usize {
    let sweeps = sweeps.max(1);
    1 + (fnv1a(token.as_bytes()) % sweeps as u64) as usize
}

/// File in a run folder naming the dataset the run was trained on ([`DatasetRecord`]).
pub const DATASET_RECORD_FILE: &str = "dataset.json";

/// Where a run's training frames came from: written by `lidar2map train` into the run folder,
/// read by `lidar2map export --int8` to calibrate on the run's own training frames.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DatasetRecord {
    /// The dataset root (nuScenes layout or Argoverse 2, see [`Dataset::open`]).
    pub data: PathBuf,
    /// The nuScenes table folder, e.g. `v1.0-mini`; empty for Argoverse 2 (and absent from
    /// the JSON of such a record).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub version: String,
    /// The prepared-sample cache.
    pub cache: PathBuf,
}

impl DatasetRecord {
    /// Writes the record into `run_dir` (atomically: a temporary file, then a rename).
    pub fn write(&self, run_dir: &Path) -> Result<()> {
        std::fs::create_dir_all(run_dir).map_err(|e| Error::io(run_dir, e))?;
        let path = run_dir.join(DATASET_RECORD_FILE);
        let tmp = run_dir.join(format!("{DATASET_RECORD_FILE}.tmp"));
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Internal(format!("dataset record: {e}")))?;
        std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))
    }

    /// The record of `dataset` (opened from its root) with the cache `cache`.
    pub fn of(dataset: &Dataset, cache: &Path) -> DatasetRecord {
        DatasetRecord {
            data: dataset.root().to_path_buf(),
            version: dataset.version().unwrap_or_default().to_string(),
            cache: cache.to_path_buf(),
        }
    }

    /// Opens the dataset the record names.
    pub fn open(&self) -> Result<Dataset> {
        Dataset::open(&self.data, (!self.version.is_empty()).then_some(self.version.as_str()))
    }

    /// Reads the record of `run_dir`.
    ///
    /// # Errors
    /// [`Error::Io`] naming the file when it is missing (a run trained before records were
    /// written, or not by `lidar2map train`), [`Error::Format`] when it is not a record.
    pub fn read(run_dir: &Path) -> Result<DatasetRecord> {
        let path = run_dir.join(DATASET_RECORD_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::format(&path, format!("expected {{data, version (nuScenes), cache}}: {e}")))
    }
}

fn sanitize(token: &str) -> String {
    token.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_file_round_trip_and_truncation_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.bin");
        let s = PreparedSample {
            scene: "scene-1".into(),
            token: "tok".into(),
            point_features: (0..30).map(|i| i as f32 * 0.5).collect(),
            cell_index: vec![3, 7],
            labels: vec![0, 1, 2, 3],
            images: vec![9; 6],
            splat_cells: vec![1, 2, 3],
        };
        write_sample(&path, &s).unwrap();
        assert_eq!(read_sample(&path).unwrap(), s);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        let e = read_sample(&path).unwrap_err().to_string();
        assert!(e.contains("s.bin") && e.contains("truncated"), "{e}");
    }

    #[test]
    fn dataset_record_reads_old_records_and_omits_an_empty_version() {
        let dir = tempfile::tempdir().unwrap();
        let old = r#"{"data": "/d", "version": "v1.0-mini", "cache": "/c"}"#;
        std::fs::write(dir.path().join(DATASET_RECORD_FILE), old).unwrap();
        let r = DatasetRecord::read(dir.path()).unwrap();
        assert_eq!(r, DatasetRecord { data: "/d".into(), version: "v1.0-mini".into(), cache: "/c".into() });
        let av2 = DatasetRecord { data: "/logs".into(), version: String::new(), cache: "/c".into() };
        av2.write(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join(DATASET_RECORD_FILE)).unwrap();
        assert!(!text.contains("version"), "{text}");
        assert_eq!(DatasetRecord::read(dir.path()).unwrap(), av2);
    }
}
