//! The LiDAR2Map student: [`PillarNet`] followed by an [`Fpd`], and its configuration presets.

use std::path::Path;

use burn::prelude::*;
use lidar2map::model_meta::map_classes;
use lidar2map::{Error, GridSpec, Result};

use super::fpd::{Fpd, FpdConfig, MAX_FPD_LAYERS};
use super::pillar_net::{PillarNet, PillarNetConfig, POINT_FEATURE_COUNT};

/// Channel widths of the student. [`StudentWidths::reference`] is the paper's network.
#[derive(Config, Debug, PartialEq)]
pub struct StudentWidths {
    /// Per-point embedding / raw pillar map channels (reference 64).
    pub point: usize,
    /// Pillar encoder blocks 1-3 (reference 64, 128, 256).
    pub blocks: [usize; 3],
    /// Pillar encoder neck; the second is the BEV-FPD's input width (reference 256, 128).
    pub neck: [usize; 2],
    /// BEV-FPD stem (reference 64).
    pub fpd_stem: usize,
    /// BEV-FPD layer1..layer6 (reference 64, 128, 256, 512, 512, 512); the first
    /// `fpd_layers` are used.
    pub fpd_stages: [usize; 6],
    /// BEV-FPD head's two 3x3 convolutions (reference 256, 128).
    pub fpd_head: [usize; 2],
}

impl StudentWidths {
    /// The reference widths of the paper and the released code.
    pub fn reference() -> Self {
        StudentWidths {
            point: 64,
            blocks: [64, 128, 256],
            neck: [256, 128],
            fpd_stem: 64,
            fpd_stages: [64, 128, 256, 512, 512, 512],
            fpd_head: [256, 128],
        }
    }

    /// Reduced widths for 2-core CPU demos and tests: about half the reference in the pillar
    /// encoder and the first two BEV-FPD stages, a quarter beyond.
    pub fn cpu_small() -> Self {
        StudentWidths {
            point: 32,
            blocks: [32, 64, 128],
            neck: [96, 64],
            fpd_stem: 32,
            fpd_stages: [32, 64, 96, 128, 128, 128],
            fpd_head: [64, 32],
        }
    }

    /// Edge widths for CPUs and small SoCs (chosen by measurement, see [`StudentConfig::edge`]):
    /// an eighth of the reference in the pillar encoder and the BEV-FPD, 8-channel points.
    pub fn edge() -> Self {
        StudentWidths {
            point: 8,
            blocks: [8, 16, 32],
            neck: [24, 16],
            fpd_stem: 16,
            fpd_stages: [16, 32, 48, 64, 64, 64],
            fpd_head: [16, 16],
        }
    }

    fn all(&self) -> impl Iterator<Item = usize> + '_ {
        [self.point, self.fpd_stem]
            .into_iter()
            .chain(self.blocks)
            .chain(self.neck)
            .chain(self.fpd_stages)
            .chain(self.fpd_head)
    }
}

/// Configuration of a [`Student`]; saved as JSON next to its weights.
#[derive(Config, Debug)]
pub struct StudentConfig {
    /// The BEV grid of the input pillars and of the output logits.
    pub grid: GridSpec,
    /// Class names, background first.
    pub classes: Vec<String>,
    /// Number of BEV-FPD stages used, 1..=6 (the reference uses 2, 3, 4 or 6).
    pub fpd_layers: usize,
    /// Channel widths.
    pub widths: StudentWidths,
    /// The intensity feature is the points' reflectivity (0..1) times this
    /// ([`lidar2map::model_meta::IntensitySpec`], written into the exported metadata). 255
    /// puts it on the scale of the coordinates; at 1 the demo's 300 steps learn little.
    #[config(default = 255.0)]
    pub intensity_feature_scale: f32,
    /// Each frame's ground returns are brought to this reflectivity (0..1) before the scale
    /// ([`lidar2map::points::intensity::for_model`]), so that a sensor's gain does not move
    /// the feature; `None` (configurations written before it too): the intensity as read.
    #[config(default = "None")]
    pub intensity_ground_level: Option<f32>,
}

impl StudentConfig {
    /// The intensity contract this student is trained with, as its exported metadata states it.
    pub fn intensity_spec(&self) -> lidar2map::model_meta::IntensitySpec {
        let spec = lidar2map::model_meta::IntensitySpec::reflectivity(self.intensity_feature_scale);
        match self.intensity_ground_level {
            Some(level) => spec.with_ground_level(level),
            None => spec,
        }
    }

    /// The paper's map setting: 0.15 m cells over 60 m x 30 m (200 x 400), 4 map classes,
    /// 6-layer BEV-FPD (about 39.9M parameters).
    pub fn map_setting() -> Self {
        StudentConfig::new(GridSpec::MAP_SETTING, map_classes(), 6, StudentWidths::reference())
    }

    /// Vehicle setting 1: 100 m x 50 m at 0.25 m (200 x 400), background + vehicle,
    /// 3-layer BEV-FPD.
    pub fn vehicle_setting_1() -> Self {
        StudentConfig::new(GridSpec::VEHICLE_SETTING_1, vehicle_classes(), 3, StudentWidths::reference())
    }

    /// Vehicle setting 2: 100 m x 100 m at 0.5 m (200 x 200), background + vehicle, 3-layer
    /// BEV-FPD: the paper's 8.8M-parameter PointPillars student.
    pub fn vehicle_setting_2() -> Self {
        StudentConfig::new(GridSpec::VEHICLE_SETTING_2, vehicle_classes(), 3, StudentWidths::reference())
    }

    /// A small model for 2-core CPUs (demo, tests): the map setting's 60 m x 30 m extent at
    /// 0.3 m (200 x 100 cells, a quarter of the map setting's cells), the 4 map classes,
    /// [`StudentWidths::cpu_small`] and a 3-layer BEV-FPD (layer3 at 1/8 resolution still sees
    /// about 10 m).
    pub fn cpu_small() -> Self {
        let grid = GridSpec { resolution_m: 0.3, ..GridSpec::MAP_SETTING };
        StudentConfig::new(grid, map_classes(), 3, StudentWidths::cpu_small())
    }

    /// The edge student for CPUs and small SoCs: the map setting's 60 m x 30 m extent and 4 map
    /// classes at 0.5 m (60 x 120 cells, the vehicle setting 2 resolution), [`StudentWidths::edge`]
    /// and a 3-layer BEV-FPD (about 0.21M parameters, 0.41 GMAC per frame); the choice was measured with
    /// `lidar2map bench` against the 35 FPS target on 2 CPU cores (2 threads). Each frame's ground
    /// is brought to [`lidar2map::points::intensity::ASPHALT_LEVEL`] (the demo's student is the
    /// one run on other sensors' sweeps).
    pub fn edge() -> Self {
        let grid = GridSpec { resolution_m: 0.5, ..GridSpec::MAP_SETTING };
        StudentConfig::new(grid, map_classes(), 3, StudentWidths::edge())
            .with_intensity_ground_level(Some(lidar2map::points::intensity::ASPHALT_LEVEL))
    }

    /// A preset by name ([`PRESETS`], the names `lidar2map train --preset` takes too, or an
    /// alias of [`PRESET_ALIASES`]): `cpu_demo` is [`StudentConfig::edge`], `paper_map`
    /// [`StudentConfig::map_setting`]. `cpu_small` is the full-width [`StudentConfig::cpu_small`]
    /// (the `cpu_small` training preset trains it at half its widths).
    pub fn preset(name: &str) -> Result<Self> {
        match canonical_preset(name) {
            "cpu_demo" => Ok(Self::edge()),
            "cpu_small" => Ok(Self::cpu_small()),
            "paper_map" => Ok(Self::map_setting()),
            "vehicle_setting_1" => Ok(Self::vehicle_setting_1()),
            "vehicle_setting_2" => Ok(Self::vehicle_setting_2()),
            other => Err(Error::InvalidArgument(format!(
                "unknown student preset `{other}`: expected one of {} (or {})",
                PRESETS.join(", "),
                alias_list()
            ))),
        }
    }

    /// Checks the grid, the class list, the number of FPD layers and the widths.
    pub fn validate(&self) -> Result<()> {
        self.grid.validate()?;
        if self.classes.len() < 2 {
            return Err(Error::InvalidArgument(format!(
                "student config classes: expected at least 2 names, found {}",
                self.classes.len()
            )));
        }
        if !(1..=MAX_FPD_LAYERS).contains(&self.fpd_layers) {
            return Err(Error::InvalidArgument(format!(
                "student config fpd_layers: expected 1..={MAX_FPD_LAYERS}, found {}",
                self.fpd_layers
            )));
        }
        if self.widths.all().any(|w| w == 0 || w > 4096) {
            return Err(Error::InvalidArgument(format!(
                "student config widths: expected every width in 1..=4096, found {:?}",
                self.widths
            )));
        }
        if let Some(level) = self.intensity_ground_level {
            if !(level > 0.0 && level <= 1.0) {
                return Err(Error::InvalidArgument(format!(
                    "student config intensity_ground_level: expected a reflectivity in (0, 1], found {level}"
                )));
            }
        }
        Ok(())
    }

    /// Reads a config saved by [`Config::save`] and validates it.
    pub fn load_checked(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let config: StudentConfig = serde_json::from_str(&text)
            .map_err(|e| Error::format(path, format!("student config JSON: {e}")))?;
        config.validate()?;
        Ok(config)
    }

    /// Writes the config as JSON to `path`.
    pub fn save_checked(&self, path: &Path) -> Result<()> {
        self.save(path).map_err(|e| Error::io(path, e))
    }

    /// Creates the student on `device` with Burn's default initializers.
    pub fn init(&self, device: &Device) -> Result<Student> {
        self.validate()?;
        let (rows, cols) = (self.grid.rows(), self.grid.cols());
        let w = &self.widths;
        let pillars = PillarNetConfig::new(rows, cols)
            .with_point_channels(w.point)
            .with_block_channels(w.blocks)
            .with_neck_channels(w.neck)
            .init(device);
        let fpd = FpdConfig::new(
            w.neck[1],
            self.classes.len(),
            rows,
            cols,
            w.fpd_stages[..self.fpd_layers].to_vec(),
        )
        .with_stem_channels(w.fpd_stem)
        .with_head_channels(w.fpd_head)
        .init(device);
        Ok(Student { pillars, fpd })
    }
}

/// The preset names, one for each preset, accepted by [`StudentConfig::preset`] and by the
/// training configuration's `TrainConfig::preset` alike.
pub const PRESETS: [&str; 5] =
    ["cpu_demo", "cpu_small", "paper_map", "vehicle_setting_1", "vehicle_setting_2"];

/// Older names still accepted, and the preset each names.
pub const PRESET_ALIASES: [(&str, &str); 2] = [("edge", "cpu_demo"), ("map_setting", "paper_map")];

/// The preset name `name` stands for (itself unless it is an alias).
pub fn canonical_preset(name: &str) -> &str {
    PRESET_ALIASES.iter().find(|(alias, _)| *alias == name).map_or(name, |(_, preset)| preset)
}

/// `edge (cpu_demo), map_setting (paper_map)`, for messages.
pub fn alias_list() -> String {
    PRESET_ALIASES.iter().map(|(a, p)| format!("{a} ({p})")).collect::<Vec<_>>().join(", ")
}

/// The vehicle-segmentation class names.
pub fn vehicle_classes() -> Vec<String> {
    vec!["background".to_string(), "vehicle".to_string()]
}

/// Everything [`Student::forward_with_features`] returns.
#[derive(Debug, Clone)]
pub struct StudentFeatures {
    /// The raw scatter-mean pillar map, `[batch, point_channels, rows, cols]`.
    pub pillar_bev: Tensor<4>,
    /// The BEV-FPD's input (the pillar encoder's output), `[batch, neck[1], rows, cols]`.
    pub fpd_input: Tensor<4>,
    /// The BEV-FPD stem's output then each stage's output, at their own resolutions.
    pub fpd_levels: Vec<Tensor<4>>,
    /// Class logits, `[batch, classes, rows, cols]` (no softmax).
    pub logits: Tensor<4>,
}

/// The student network: pillar encoder + BEV-FPD.
#[derive(Module, Debug)]
pub struct Student {
    /// The pillar encoder.
    pub pillars: PillarNet,
    /// The BEV feature pyramid decoder.
    pub fpd: Fpd,
}

impl Student {
    /// Class logits of one frame (the exported graph).
    ///
    /// # Shapes
    /// - `point_features`: `[N, 15]`
    /// - `cell_index`: `[N, 1]`, flat `row * cols + col`
    /// - output: `[1, classes, rows, cols]`
    pub fn forward(&self, point_features: Tensor<2>, cell_index: Tensor<2, Int>) -> Tensor<4> {
        let bev = self.pillars.forward(point_features, cell_index);
        self.fpd.forward(bev.bev).logits
    }

    /// Logits and intermediate features of `batch` frames (training, distillation).
    ///
    /// # Shapes
    /// - `point_features`: `[N, 15]` (all frames' points concatenated)
    /// - `cell_index`: `[N, 1]`, `frame * rows * cols + row * cols + col`
    /// - output: see [`StudentFeatures`]
    pub fn forward_with_features(
        &self,
        point_features: Tensor<2>,
        cell_index: Tensor<2, Int>,
        batch: usize,
    ) -> StudentFeatures {
        let bev = self.pillars.forward_batch(point_features, cell_index, batch);
        let fpd = self.fpd.forward(bev.bev.clone());
        StudentFeatures {
            pillar_bev: bev.pillar_bev,
            fpd_input: bev.bev,
            fpd_levels: fpd.levels,
            logits: fpd.logits,
        }
    }

    /// Grid rows and columns of the output.
    pub fn grid_shape(&self) -> (usize, usize) {
        (self.pillars.rows, self.pillars.cols)
    }

    /// Runs [`Student::forward`] on host data: `point_features` row-major `[N, 15]`,
    /// `cell_index` `[N]`. Returns the logits row-major `[classes, rows, cols]`.
    ///
    /// Errors when the lengths disagree, N is 0, a feature is not finite or an index is
    /// outside the grid.
    pub fn forward_host(
        &self,
        point_features: &[f32],
        cell_index: &[i64],
        device: &Device,
    ) -> Result<Vec<f32>> {
        let n = cell_index.len();
        if n == 0 || point_features.len() != n * POINT_FEATURE_COUNT {
            return Err(Error::InvalidArgument(format!(
                "point_features: expected {} x {POINT_FEATURE_COUNT} values for {n} cell indices (N >= 1), found {}",
                n,
                point_features.len()
            )));
        }
        if let Some(i) = point_features.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "point_features: value {i} (point {}, feature {}) is not finite",
                i / POINT_FEATURE_COUNT,
                i % POINT_FEATURE_COUNT
            )));
        }
        let (rows, cols) = self.grid_shape();
        let cells = (rows * cols) as i64;
        if let Some(i) = cell_index.iter().position(|&c| !(0..cells).contains(&c)) {
            return Err(Error::InvalidArgument(format!(
                "point_cell_index: index {i} is {}, expected 0..{cells}",
                cell_index[i]
            )));
        }
        let features = Tensor::<2>::from_data(
            TensorData::new(point_features.to_vec(), [n, POINT_FEATURE_COUNT]),
            device,
        );
        let index = Tensor::<2, Int>::from_data(
            TensorData::new(cell_index.to_vec(), [n, 1]),
            (device, burn::tensor::DType::I64),
        );
        self.forward(features, index)
            .into_data()
            .try_into_vec::<f32>()
            .map_err(|e| Error::Internal(format!("reading logits: {e:?}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::init::reinit_deterministic;
    use crate::model::params::{trainable_params, trainable_params_by_module};

    fn report(name: &str, config: &StudentConfig) -> usize {
        let model = config.init(&Device::flex()).unwrap();
        let total = trainable_params(&model);
        println!("{name}: {total} trainable parameters");
        for (module, count) in trainable_params_by_module(&model, 2) {
            println!("  {module:<24} {count:>10}");
        }
        total
    }

    #[test]
    fn parameter_counts_match_the_paper() {
        let vehicle =
            report("vehicle_setting_2 (PointPillars + 3-layer BEV-FPD)", &StudentConfig::vehicle_setting_2());
        let map = report("map_setting (6-layer BEV-FPD)", &StudentConfig::map_setting());
        let within = |n: usize, target: f64| ((n as f64 - target) / target).abs() <= 0.05;
        assert!(
            within(vehicle, 8.8e6),
            "vehicle setting 2 student has {vehicle} parameters, expected 8.8M +-5%"
        );
        assert!(within(map, 39.9e6), "map student has {map} parameters, expected 39.9M +-5%");
        // Setting 1 differs from setting 2 only in the grid and classes.
        let v1 = trainable_params(&StudentConfig::vehicle_setting_1().init(&Device::flex()).unwrap());
        assert_eq!(v1, vehicle);
    }

    fn points(n: usize, cells: usize, batch: usize) -> (Tensor<2>, Tensor<2, Int>) {
        let device = Device::flex();
        let features: Vec<f32> = (0..n * 15).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.05).collect();
        let index: Vec<i64> = (0..n).map(|i| ((i * 7919) % (cells * batch)) as i64).collect();
        (
            Tensor::from_data(TensorData::new(features, [n, 15]), &device),
            Tensor::from_data(TensorData::new(index, [n, 1]), (&device, burn::tensor::DType::I64)),
        )
    }

    #[test]
    fn cpu_small_shapes() {
        let config = StudentConfig::cpu_small();
        let (rows, cols) = (config.grid.rows(), config.grid.cols());
        assert_eq!((rows, cols), (100, 200));
        let model = config.init(&Device::flex()).unwrap();
        let w = StudentWidths::cpu_small();
        for batch in [1, 2] {
            let (f, i) = points(3000, rows * cols, batch);
            let out = model.forward_with_features(f, i, batch);
            assert_eq!(out.pillar_bev.dims(), [batch, w.point, rows, cols]);
            assert_eq!(out.fpd_input.dims(), [batch, w.neck[1], rows, cols]);
            let levels: Vec<[usize; 4]> = out.fpd_levels.iter().map(|t| t.dims()).collect();
            assert_eq!(
                levels,
                vec![
                    [batch, w.fpd_stem, 50, 100],
                    [batch, w.fpd_stages[0], 50, 100],
                    [batch, w.fpd_stages[1], 25, 50],
                    [batch, w.fpd_stages[2], 13, 25],
                ]
            );
            assert_eq!(out.logits.dims(), [batch, 4, rows, cols]);
        }
        let (f, i) = points(10, rows * cols, 1);
        assert_eq!(model.forward(f, i).dims(), [1, 4, rows, cols]);
    }

    #[test]
    fn scatter_mean_averages_points_per_cell() {
        let config = StudentConfig::cpu_small();
        let model = reinit_deterministic(config.init(&Device::flex()).unwrap(), 3);
        let cols = config.grid.cols();
        // Two points in cell (2, 3), one in cell (0, 0): the map holds their mean embeddings.
        let (f, _) = points(3, 1, 1);
        let device = Device::flex();
        let index = Tensor::<2, Int>::from_data(
            TensorData::new(vec![(2 * cols + 3) as i64, (2 * cols + 3) as i64, 0], [3, 1]),
            (&device, burn::tensor::DType::I64),
        );
        let embed = burn::tensor::activation::relu(
            model.pillars.point_bn.forward(model.pillars.point_linear.forward(f.clone())),
        );
        let bev = model.forward_with_features(f, index, 1).pillar_bev;
        let e: Vec<f32> = embed.into_data().try_into_vec().unwrap();
        let c = config.widths.point;
        for ch in 0..c {
            let mean = bev.clone().slice([0..1, ch..ch + 1, 2..3, 3..4]).into_scalar::<f32>();
            assert!((mean - 0.5 * (e[ch] + e[c + ch])).abs() < 1e-5);
            let single = bev.clone().slice([0..1, ch..ch + 1, 0..1, 0..1]).into_scalar::<f32>();
            assert!((single - e[2 * c + ch]).abs() < 1e-5);
        }
        let empty = bev.slice([0..1, 0..c, 5..6, 7..8]).abs().sum().into_scalar::<f32>();
        assert_eq!(empty, 0.0);
    }

    #[test]
    fn config_json_round_trip_and_validation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("student.config.json");
        for name in PRESETS.into_iter().chain(PRESET_ALIASES.map(|(a, _)| a)) {
            let config = StudentConfig::preset(name).unwrap();
            config.save_checked(&path).unwrap();
            let back = StudentConfig::load_checked(&path).unwrap();
            assert_eq!(serde_json::to_string(&back).unwrap(), serde_json::to_string(&config).unwrap());
        }
        let e = StudentConfig::preset("huge").unwrap_err().to_string();
        assert!(e.contains("huge") && e.contains("cpu_small"), "{e}");
        let mut bad = StudentConfig::cpu_small();
        bad.fpd_layers = 7;
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("fpd_layers") && e.contains("found 7"), "{e}");
        let mut bad = StudentConfig::cpu_small();
        bad.classes.truncate(1);
        assert!(bad.init(&Device::flex()).is_err());
        let mut bad = StudentConfig::cpu_small();
        bad.intensity_ground_level = Some(1.5);
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("intensity_ground_level") && e.contains("found 1.5"), "{e}");
        // A configuration written before the ground level reads as without one.
        let mut old: serde_json::Value = serde_json::to_value(StudentConfig::cpu_small()).unwrap();
        old.as_object_mut().unwrap().remove("intensity_ground_level");
        std::fs::write(&path, old.to_string()).unwrap();
        assert_eq!(StudentConfig::load_checked(&path).unwrap().intensity_ground_level, None);
        std::fs::write(&path, "{\"grid\": 3}").unwrap();
        let e = StudentConfig::load_checked(&path).unwrap_err().to_string();
        assert!(e.contains("student.config.json"), "{e}");
    }

    #[test]
    fn forward_host_rejects_bad_input() {
        let config = StudentConfig::cpu_small();
        let model = config.init(&Device::flex()).unwrap();
        let device = Device::flex();
        let cells = config.grid.cells() as i64;
        let e = model.forward_host(&[0.0; 15], &[cells], &device).unwrap_err().to_string();
        assert!(e.contains("point_cell_index") && e.contains(&cells.to_string()), "{e}");
        let e = model.forward_host(&[0.0; 14], &[0], &device).unwrap_err().to_string();
        assert!(e.contains("point_features"), "{e}");
        let mut nan = [0.0f32; 15];
        nan[4] = f32::NAN;
        let e = model.forward_host(&nan, &[0], &device).unwrap_err().to_string();
        assert!(e.contains("feature 4"), "{e}");
        assert!(model.forward_host(&[], &[], &device).is_err());
        assert_eq!(model.forward_host(&[0.5; 15], &[cells - 1], &device).unwrap().len(), 4 * cells as usize);
    }

    #[test]
    fn seeded_init_is_deterministic() {
        let config = StudentConfig::cpu_small();
        let values = |seed| {
            let m = reinit_deterministic(config.init(&Device::flex()).unwrap(), seed);
            let w: Vec<f32> = m.fpd.head1.conv.weight.val().into_data().try_into_vec().unwrap();
            let v: Vec<f32> = m.pillars.point_bn.running_var.value().into_data().try_into_vec().unwrap();
            (w, v)
        };
        assert_eq!(values(5), values(5));
        assert_ne!(values(5).0, values(6).0);
        assert!(values(5).1.iter().all(|v| (0.5..1.5).contains(v)));
    }
}
