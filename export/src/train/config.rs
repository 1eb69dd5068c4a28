//! The training configuration ([`TrainConfig`]), saved as JSON next to every checkpoint, and its
//! presets.

use std::path::Path;

use burn::config::Config;
use lidar2map::model_meta::SweepSpec;
use lidar2map::{Error, Result};
use serde::{Deserialize, Serialize};

use crate::distill::losses::DistillLossConfig;
use crate::model::fpd::FpdConfig;
use crate::model::precision::Precision;
use crate::model::{StudentConfig, StudentWidths};
use crate::teacher::{CameraLssConfig, FrustumConfig, ImageEncoderConfig, TeacherConfig};

/// Which parts of the online distillation run (the paper's Tab. 6 ablation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Distillation {
    /// The student alone: no camera branch, no teacher.
    Baseline,
    /// The teacher (camera branch + PGF²M + its own decoder) trains beside the student with
    /// its segmentation loss, but no distillation term reaches the student.
    Pgf2mOnly,
    /// Teacher + feature distillation.
    FeatureKd,
    /// Teacher + logit distillation.
    LogitKd,
    /// Teacher + feature and logit distillation (the full method).
    All,
}

impl Distillation {
    /// All modes, in the order of the paper's table.
    pub const ALL: [Distillation; 5] =
        [Self::Baseline, Self::Pgf2mOnly, Self::FeatureKd, Self::LogitKd, Self::All];

    /// Whether a teacher is built and trained.
    pub fn has_teacher(self) -> bool {
        self != Self::Baseline
    }

    /// Whether the student distils from the teacher (feature or logit KD): the modes a frozen
    /// teacher serves.
    pub fn distils(self) -> bool {
        matches!(self, Self::FeatureKd | Self::LogitKd | Self::All)
    }

    /// The name used in JSON and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Baseline => "baseline",
            Self::Pgf2mOnly => "pgf2m_only",
            Self::FeatureKd => "feature_kd",
            Self::LogitKd => "logit_kd",
            Self::All => "all",
        }
    }

    /// Parses [`Distillation::name`].
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL.into_iter().find(|d| d.name() == name).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "distillation mode `{name}`: expected one of {}",
                Self::ALL.map(|d| d.name()).join(", ")
            ))
        })
    }
}

/// Adam with step decay and gradient clipping.
#[derive(Config, Debug)]
pub struct OptimConfig {
    /// Initial learning rate (reference 1e-3).
    #[config(default = 1e-3)]
    pub learning_rate: f64,
    /// L2 weight decay (reference 1e-7).
    #[config(default = 1e-7)]
    pub weight_decay: f32,
    /// Gradient clipping: the L2 norm each parameter's gradient is clipped to (reference 5;
    /// Burn clips per parameter tensor, the reference clips the global norm).
    #[config(default = 5.0)]
    pub grad_clip_norm: f32,
    /// The learning rate is multiplied by this at the decay step (reference 0.1).
    #[config(default = 0.1)]
    pub decay_factor: f64,
    /// Fraction of the budget after which the learning rate decays (reference epoch 20 of 30).
    #[config(default = 0.6667)]
    pub decay_at_fraction: f64,
}

impl OptimConfig {
    /// The learning rate of step `step` (0-based) in a budget of `total_steps`.
    pub fn learning_rate_at(&self, step: usize, total_steps: usize) -> f64 {
        let decay_step = (self.decay_at_fraction * total_steps as f64).round() as usize;
        if step >= decay_step {
            self.learning_rate * self.decay_factor
        } else {
            self.learning_rate
        }
    }
}

/// Everything a training run is made of; written as `train.config.json` beside each checkpoint.
#[derive(Config, Debug)]
pub struct TrainConfig {
    /// The student network (its grid is the grid of the pillars, labels and teacher).
    pub student: StudentConfig,
    /// The teacher (camera count, image size, depth bins); its decoder is a BEV-FPD of the
    /// student's widths taking `camera.bev_channels` (or `lidar_channels`) channels.
    pub teacher: TeacherConfig,
    /// Which distillation parts run.
    #[config(default = "Distillation::All")]
    pub distillation: Distillation,
    /// Loss weights (the mode zeroes the terms it disables).
    pub loss: DistillLossConfig,
    /// Optimiser and schedule.
    #[config(default = "OptimConfig::new()")]
    pub optim: OptimConfig,
    /// Frames per step.
    #[config(default = 2)]
    pub batch_size: usize,
    /// The budget in optimiser steps (used when `epochs` is not set).
    #[config(default = 1000)]
    pub steps: usize,
    /// The budget in epochs over the training frames (overrides `steps` when set).
    #[config(default = "None")]
    pub epochs: Option<usize>,
    /// Validate (and checkpoint) every this many steps, and at the end.
    #[config(default = 100)]
    pub val_every: usize,
    /// Seed of the initial weights and of the frame order (reference 666).
    #[config(default = 666)]
    pub seed: u64,
    /// LiDAR sweep accumulation (reference: 3 sweeps, 2.2 m, 81,920 points).
    #[config(default = "SweepSpec::REFERENCE")]
    pub sweeps: SweepSpec,
    /// Training keyframes carry 1 to `sweeps.sweeps` sweeps instead of all of them: each
    /// keyframe's count is drawn once from its token ([`crate::train::dataset::sweeps_for`]),
    /// so a third of them (at 3 sweeps) hold the keyframe's sweep alone. Validation keeps every
    /// sweep. For models that also serve frames of one sweep (the start of a log, a single file
    /// to `infer`); on five demo seeds it helped the one-sweep nuScenes sample and not the
    /// Argoverse 2 sweep (README, "Sweeps"), so no preset sets it. (Absent from the
    /// configurations written before it: read as `false`.)
    #[config(default = false)]
    pub mixed_sweep_counts: bool,
    /// The distillation weights rise linearly from 0 to their values over this fraction of the
    /// budget (0: full weight from the first step, as in the paper). With a short budget the
    /// teacher is as untrained as the student at first, and distilling from it drags the student
    /// towards its background-heavy guesses; see [`TrainConfig::cpu_demo`].
    #[config(default = 0.0)]
    pub distillation_warmup_fraction: f64,
    /// Fraction of scenes held out for validation when the dataset has no `splits.json`.
    #[config(default = 0.2)]
    pub val_fraction: f64,
    /// A teacher trained in an earlier run, frozen (`train --teacher-from RUN`): the run
    /// folder (its newest checkpoint) or a checkpoint folder. The student then distils from
    /// that teacher, which is not trained further; without it (the paper's method) the teacher
    /// trains with the student. See [`super::step::FrozenTeacher`].
    #[config(default = "None")]
    pub frozen_teacher: Option<String>,
    /// The dtype the convolutions compute in during training (`train --precision`): `f32`
    /// (default), or mixed precision, `f16` (with dynamic loss scaling) or `bf16`, with `f32`
    /// master weights, batch norms and losses. See [`crate::model::precision`].
    /// (Absent from the configurations written before it: [`TrainConfig::load_checked`] reads
    /// those as `f32`.)
    #[config(default = "Precision::F32")]
    pub precision: Precision,
}

/// Names accepted by [`TrainConfig::preset`]: the student presets' names
/// ([`crate::model::PRESETS`]), so `train --preset` and `export --preset` take the same ones.
pub const TRAIN_PRESETS: [&str; 5] = crate::model::PRESETS;

/// The nuScenes camera channels in the order cameras are added (front, back, then the sides).
pub const CAMERA_ORDER: [&str; 6] =
    ["CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"];

impl TrainConfig {
    /// The factor on the distillation weights at step `step` (0-based) of `total_steps`.
    pub fn distillation_scale_at(&self, step: usize, total_steps: usize) -> f64 {
        let ramp = self.distillation_warmup_fraction * total_steps as f64;
        if ramp <= 0.0 {
            1.0
        } else {
            (step as f64 / ramp).clamp(0.0, 1.0)
        }
    }

    /// A configuration around `student` with a teacher of `num_cameras` cameras whose camera
    /// branch is `camera` (its BEV channels are set to the student's BEV-FPD input width).
    pub fn around(student: StudentConfig, camera: CameraLssConfig, num_cameras: usize) -> Self {
        let lidar_channels = student.widths.neck[1];
        let camera = camera.with_bev_channels(lidar_channels);
        let teacher =
            TeacherConfig::new(camera).with_lidar_channels(lidar_channels).with_num_cameras(num_cameras);
        let loss = DistillLossConfig::new(student.classes.len());
        TrainConfig::new(student, teacher, loss)
    }

    /// The paper's map setting: 6-layer map student, 2 cameras (front + back, the best of
    /// Tab. 9) at 256 x 704, D = 118 depth bins over [1, 60) m, batch 2.
    pub fn paper_map() -> Self {
        let frustum = FrustumConfig::new(256, 704);
        Self::around(StudentConfig::map_setting(), CameraLssConfig::new(frustum), 2)
    }

    /// Vehicle setting 1 (100 m x 50 m at 0.25 m), 3-layer FPD, 2 cameras.
    pub fn vehicle_setting_1() -> Self {
        let frustum = FrustumConfig::new(256, 704).with_depth_max_m(60.0);
        Self::around(StudentConfig::vehicle_setting_1(), CameraLssConfig::new(frustum), 2)
    }

    /// Vehicle setting 2 (100 m x 100 m at 0.5 m), 3-layer FPD, 2 cameras.
    pub fn vehicle_setting_2() -> Self {
        let frustum = FrustumConfig::new(256, 704).with_depth_max_m(60.0);
        Self::around(StudentConfig::vehicle_setting_2(), CameraLssConfig::new(frustum), 2)
    }

    /// The camera branch of the CPU presets: one front camera at 64 x 176 (stride 8, 1 m depth
    /// bins over [1, 31) m) and a light image encoder.
    fn cpu_camera() -> CameraLssConfig {
        let frustum = FrustumConfig::new(64, 176).with_depth_max_m(31.0).with_depth_step_m(1.0);
        CameraLssConfig::new(frustum)
            .with_encoder(ImageEncoderConfig::new().with_width(16).with_blocks_per_stage(1))
    }

    /// The demo on 2 CPU cores: the edge student ([`StudentConfig::edge`]: 60 m x 30 m at 0.5 m,
    /// 60 x 120 cells, 3-layer BEV-FPD, 0.41 GMAC per frame) with a one-camera teacher (see
    /// [`TrainConfig::cpu_small`] for the camera), batch 2, learning rate 2e-3 (the paper's
    /// PointPillars rate) decayed at 80 % of 600 steps, validation every 200 (a validation of
    /// the demo's 200 frames, student and teacher, takes about 30 s on 2 cores). (600 steps
    /// train in about 6 minutes on 2 cores since the weight gradients are GEMMs. On the demo's
    /// earlier validation, one scene in a training town, its mIoU was 33.9 % at 300 steps and
    /// 57.0 % at 600; on its validation now, 200 frames of which 160 in a held-out town, 44.1 %
    /// at 600.)
    ///
    /// Distillation, measured on the synthetic data at 150 steps (validation mIoU): the student
    /// alone 36.8 %, with the teacher trained beside it (PGF²M only) 38.7 %, with logit
    /// distillation at full weight from the start 23.6 %, with both terms 12.4 %: an untrained
    /// teacher's logits pull the student towards background. So the distillation weights ramp up
    /// over the first half of the budget ([`TrainConfig::distillation_warmup_fraction`]). The
    /// feature term's L1 sum (the reference's: over channels and cells, divided by the batch) is
    /// thousands of times the segmentation loss at this size, so its weight is 1e-5 (instead of
    /// 0.4), and the teacher's affinity maps are detached (the term teaches the student only).
    pub fn cpu_demo() -> Self {
        let mut config =
            Self::around(StudentConfig::edge(), Self::cpu_camera(), 1).with_steps(600).with_val_every(200);
        config.optim.learning_rate = 2e-3;
        config.optim.decay_at_fraction = 0.8;
        config.teacher.attention_reduction = 4;
        config.loss.feature_kd_weight = 1e-5;
        config.loss.feature_kd.detach_teacher = true;
        config.distillation_warmup_fraction = 0.5;
        config
    }

    /// The full-width CPU comparison of the demo: the `cpu_small` student's grid (100 x 200
    /// cells at 0.3 m, 3-layer FPD) at half its widths (about 3.4 GMAC per frame), the same
    /// one-camera teacher, optimiser and budget as [`TrainConfig::cpu_demo`] (so the two
    /// students compare under equal budgets). The feature-distillation weight is 4e-6 (the L1
    /// sum grows with the cells).
    pub fn cpu_small() -> Self {
        let mut student = StudentConfig::cpu_small();
        student.widths = StudentWidths {
            point: 16,
            blocks: [16, 32, 64],
            neck: [48, 32],
            fpd_stem: 16,
            fpd_stages: [16, 32, 48, 64, 64, 64],
            fpd_head: [32, 16],
        };
        let demo = Self::cpu_demo();
        let mut config = Self::around(student, Self::cpu_camera(), 1)
            .with_steps(demo.steps)
            .with_val_every(demo.val_every);
        config.optim = demo.optim;
        config.distillation_warmup_fraction = demo.distillation_warmup_fraction;
        config.teacher.attention_reduction = 8;
        config.loss.feature_kd_weight = 4e-6;
        config.loss.feature_kd.detach_teacher = true;
        config
    }

    /// A preset by name (see [`TRAIN_PRESETS`]; the aliases of
    /// [`crate::model::PRESET_ALIASES`] too).
    pub fn preset(name: &str) -> Result<Self> {
        match crate::model::canonical_preset(name) {
            "cpu_demo" => Ok(Self::cpu_demo()),
            "cpu_small" => Ok(Self::cpu_small()),
            "paper_map" => Ok(Self::paper_map()),
            "vehicle_setting_1" => Ok(Self::vehicle_setting_1()),
            "vehicle_setting_2" => Ok(Self::vehicle_setting_2()),
            other => Err(Error::InvalidArgument(format!(
                "unknown training preset `{other}`: expected one of {} (or {})",
                TRAIN_PRESETS.join(", "),
                crate::model::alias_list()
            ))),
        }
    }

    /// The camera channels the teacher uses (none for the baseline).
    pub fn camera_channels(&self) -> Vec<&'static str> {
        if !self.distillation.has_teacher() {
            return Vec::new();
        }
        CAMERA_ORDER.iter().take(self.teacher.num_cameras).copied().collect()
    }

    /// The loss configuration with the terms the distillation mode disables set to zero.
    pub fn effective_loss(&self) -> DistillLossConfig {
        let mut loss = self.loss.clone();
        let (fd, ld) = match self.distillation {
            Distillation::Baseline | Distillation::Pgf2mOnly => (false, false),
            Distillation::FeatureKd => (true, false),
            Distillation::LogitKd => (false, true),
            Distillation::All => (true, true),
        };
        if !fd {
            loss.feature_kd_weight = 0.0;
        }
        if !ld {
            loss.logit_kd_weight = 0.0;
        }
        if self.frozen_teacher.is_some() {
            // A frozen teacher does not train: its loss is reported, not minimised.
            loss.teacher_seg_weight = 0.0;
        }
        loss
    }

    /// The teacher's decoder: a BEV-FPD of the student's widths and layers on the teacher's
    /// fused feature.
    pub fn teacher_decoder(&self) -> FpdConfig {
        let s = &self.student;
        let channels_in = if self.teacher.num_cameras > 0 {
            self.teacher.camera.bev_channels
        } else {
            self.teacher.lidar_channels
        };
        FpdConfig::new(
            channels_in,
            s.classes.len(),
            s.grid.rows(),
            s.grid.cols(),
            s.widths.fpd_stages[..s.fpd_layers.min(s.widths.fpd_stages.len())].to_vec(),
        )
        .with_stem_channels(s.widths.fpd_stem)
        .with_head_channels(s.widths.fpd_head)
    }

    /// Training steps of the budget for `train_frames` training frames.
    pub fn total_steps(&self, train_frames: usize) -> usize {
        match self.epochs {
            Some(epochs) => (epochs * train_frames.div_ceil(self.batch_size.max(1))).max(1),
            None => self.steps,
        }
    }

    /// Checks the parts against each other.
    pub fn validate(&self) -> Result<()> {
        self.student.validate()?;
        let bad = |field: &str, expected: &str, found: String| {
            Err(Error::InvalidArgument(format!("train config {field}: expected {expected}, found {found}")))
        };
        let neck = self.student.widths.neck[1];
        if self.teacher.lidar_channels != neck {
            return bad(
                "teacher.lidar_channels",
                &format!("{neck} (the student's neck width)"),
                self.teacher.lidar_channels.to_string(),
            );
        }
        if self.teacher.num_cameras > 0 && self.teacher.camera.bev_channels != neck {
            return bad(
                "teacher.camera.bev_channels",
                &format!("{neck} (the student's neck width, for the feature distillation)"),
                self.teacher.camera.bev_channels.to_string(),
            );
        }
        if !(0.0..=1.0).contains(&self.distillation_warmup_fraction) {
            return bad(
                "distillation_warmup_fraction",
                "a fraction in [0, 1]",
                self.distillation_warmup_fraction.to_string(),
            );
        }
        if self.teacher.num_cameras > CAMERA_ORDER.len() {
            return bad("teacher.num_cameras", "0..=6", self.teacher.num_cameras.to_string());
        }
        if self.loss.classes != self.student.classes.len() {
            return bad(
                "loss.classes",
                &self.student.classes.len().to_string(),
                self.loss.classes.to_string(),
            );
        }
        if self.batch_size == 0 {
            return bad("batch_size", ">= 1", "0".into());
        }
        if self.sweeps.sweeps == 0 {
            return bad("sweeps.sweeps", ">= 1 (the keyframe's sweep at least)", "0".into());
        }
        if self.frozen_teacher.is_some() && !self.distillation.distils() {
            return bad(
                "distillation",
                "feature_kd, logit_kd or all with a frozen teacher (nothing else uses one)",
                self.distillation.name().into(),
            );
        }
        if self.epochs.is_none() && self.steps == 0 {
            return bad("steps", ">= 1 (or set epochs)", "0".into());
        }
        if self.val_every == 0 {
            return bad("val_every", ">= 1", "0".into());
        }
        if !(self.optim.learning_rate > 0.0 && self.optim.learning_rate.is_finite()) {
            return bad("optim.learning_rate", "> 0", self.optim.learning_rate.to_string());
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return bad("val_fraction", "in [0, 1)", self.val_fraction.to_string());
        }
        Ok(())
    }

    /// Reads a configuration saved by [`TrainConfig::save_checked`] and validates it.
    pub fn load_checked(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let bad = |e: serde_json::Error| Error::format(path, format!("training config JSON: {e}"));
        let mut json: serde_json::Value = serde_json::from_str(&text).map_err(bad)?;
        // A configuration written before `precision` existed trained in f32.
        if let Some(fields) = json.as_object_mut() {
            fields.entry("precision").or_insert_with(|| Precision::F32.name().into());
            // ... and one written before `mixed_sweep_counts` gave every frame all its sweeps.
            fields.entry("mixed_sweep_counts").or_insert(false.into());
        }
        let config: TrainConfig = serde_json::from_value(json).map_err(bad)?;
        config.validate()?;
        Ok(config)
    }

    /// Writes the configuration as pretty JSON.
    pub fn save_checked(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Internal(format!("training config to JSON: {e}")))?;
        crate::onnx::write_atomic(path, json.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn train_and_export_take_the_same_preset_names() {
        let names = TRAIN_PRESETS.into_iter().chain(crate::model::PRESET_ALIASES.map(|(a, _)| a));
        for name in names {
            let trained = TrainConfig::preset(name).unwrap().student;
            let exported = crate::model::StudentConfig::preset(name).unwrap();
            // The same grid, classes and depth (cpu_small trains at half its export widths).
            assert_eq!(trained.grid, exported.grid, "{name}");
            assert_eq!(trained.classes, exported.classes, "{name}");
            assert_eq!(trained.fpd_layers, exported.fpd_layers, "{name}");
            assert_eq!(trained.intensity_spec(), exported.intensity_spec(), "{name}");
            if name != "cpu_small" {
                assert_eq!(trained.widths, exported.widths, "{name}");
            }
        }
        let e = TrainConfig::preset("huge").unwrap_err().to_string();
        assert!(e.contains("cpu_demo") && e.contains("edge (cpu_demo)"), "{e}");
    }

    #[test]
    fn presets_validate_and_round_trip_through_json() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("train.config.json");
        for name in TRAIN_PRESETS {
            let config = TrainConfig::preset(name).unwrap();
            config.validate().unwrap();
            config.save_checked(&path).unwrap();
            let back = TrainConfig::load_checked(&path).unwrap();
            assert_eq!(
                serde_json::to_string(&back).unwrap(),
                serde_json::to_string(&config).unwrap(),
                "{name}"
            );
        }
        let e = TrainConfig::preset("big").unwrap_err().to_string();
        assert!(e.contains("big") && e.contains("cpu_demo"), "{e}");
    }

    #[test]
    fn a_configuration_from_before_precision_loads_as_f32_and_precision_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("train.config.json");
        let mut json = serde_json::to_value(TrainConfig::cpu_demo()).unwrap();
        json.as_object_mut().unwrap().remove("precision").unwrap();
        std::fs::write(&path, json.to_string()).unwrap();
        assert_eq!(TrainConfig::load_checked(&path).unwrap().precision, Precision::F32);
        let mut config = TrainConfig::cpu_demo();
        config.precision = Precision::Bf16;
        config.save_checked(&path).unwrap();
        assert!(std::fs::read_to_string(&path).unwrap().contains("\"precision\": \"bf16\""));
        assert_eq!(TrainConfig::load_checked(&path).unwrap().precision, Precision::Bf16);
        std::fs::write(&path, std::fs::read_to_string(&path).unwrap().replace("\"bf16\"", "\"fp8\""))
            .unwrap();
        let e = TrainConfig::load_checked(&path).unwrap_err().to_string();
        assert!(e.contains("train.config.json") && e.contains("fp8"), "{e}");
    }

    #[test]
    fn a_configuration_from_before_mixed_sweep_counts_gives_every_frame_all_its_sweeps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("train.config.json");
        let mut config = TrainConfig::cpu_demo();
        config.mixed_sweep_counts = true;
        let mut json = serde_json::to_value(&config).unwrap();
        json.as_object_mut().unwrap().remove("mixed_sweep_counts").unwrap();
        std::fs::write(&path, json.to_string()).unwrap();
        assert!(!TrainConfig::load_checked(&path).unwrap().mixed_sweep_counts);
        config.save_checked(&path).unwrap();
        assert!(TrainConfig::load_checked(&path).unwrap().mixed_sweep_counts);
    }

    #[test]
    fn modes_switch_terms_and_bad_fields_are_named() {
        let mut c = TrainConfig::cpu_small();
        c.distillation = Distillation::FeatureKd;
        let l = c.effective_loss();
        assert!(l.feature_kd_weight > 0.0 && l.logit_kd_weight == 0.0);
        c.distillation = Distillation::Baseline;
        assert!(c.camera_channels().is_empty());
        c.distillation = Distillation::All;
        assert_eq!(c.camera_channels(), vec!["CAM_FRONT"]);
        assert_eq!(Distillation::parse("logit_kd").unwrap(), Distillation::LogitKd);
        assert!(Distillation::parse("x").is_err());
        c.teacher.camera.bev_channels = 7;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("bev_channels") && e.contains("found 7"), "{e}");
        c.distillation_warmup_fraction = 0.5;
        assert_eq!(c.distillation_scale_at(0, 100), 0.0);
        assert_eq!(c.distillation_scale_at(25, 100), 0.5);
        assert_eq!(c.distillation_scale_at(80, 100), 1.0);
        c.distillation_warmup_fraction = 0.0;
        assert_eq!(c.distillation_scale_at(0, 100), 1.0);
        let o = OptimConfig::new();
        assert_eq!(o.learning_rate_at(0, 30), 1e-3);
        assert!((o.learning_rate_at(20, 30) - 1e-4).abs() < 1e-12);
        assert_eq!(o.learning_rate_at(19, 30), 1e-3);
    }
}
