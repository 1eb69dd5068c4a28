//! A tiny generated training world shared by the training tests: a 16 x 32 grid at 0.5 m, a
//! road along x with raised curbs, a divider and a crossing, a one-camera teacher.

#![allow(dead_code)]

use lidar2map::pillars::pillarize;
use lidar2map::points::Point;
use lidar2map::pose::Pose;
use lidar2map::GridSpec;
use lidar2map_export::burn::module::{Module, ModuleVisitor, Param};
use lidar2map_export::burn::prelude::Device;
use lidar2map_export::burn::tensor::Tensor;
use lidar2map_export::model::init::SplitMix64;
use lidar2map_export::model::{StudentConfig, StudentWidths};
use lidar2map_export::teacher::{
    CameraGeometry, CameraLssConfig, FrustumConfig, ImageEncoderConfig, SplatIndex,
};
use lidar2map_export::train::{
    Distillation, PreparedSample, PreparedSet, SampleLayout, TrainConfig, TrainModel,
};

pub fn grid() -> GridSpec {
    GridSpec {
        x_min_m: -8.0,
        x_max_m: 8.0,
        y_min_m: -4.0,
        y_max_m: 4.0,
        z_min_m: -5.0,
        z_max_m: 5.0,
        resolution_m: 0.5,
    }
}

pub fn config() -> TrainConfig {
    let widths = StudentWidths {
        point: 8,
        blocks: [8, 16, 16],
        neck: [16, 16],
        fpd_stem: 8,
        fpd_stages: [8, 16, 16, 16, 16, 16],
        fpd_head: [16, 8],
    };
    let student = StudentConfig::new(grid(), lidar2map::model_meta::map_classes(), 2, widths);
    let frustum = FrustumConfig::new(16, 32).with_depth_max_m(9.0).with_depth_step_m(1.0);
    let camera = CameraLssConfig::new(frustum)
        .with_encoder(ImageEncoderConfig::new().with_width(4).with_blocks_per_stage(1));
    let mut c = TrainConfig::around(student, camera, 1).with_batch_size(2).with_steps(24).with_val_every(12);
    c.teacher.attention_reduction = 4;
    c.optim.learning_rate = 3e-3;
    c.distillation = Distillation::All;
    c
}

pub fn front_camera() -> CameraGeometry {
    let ego_from_camera = Pose::from_matrix_row_major(&[
        [0.0, 0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 1.5],
        [0.0, 0.0, 0.0, 1.0],
    ])
    .unwrap();
    CameraGeometry::new([[16.0, 0.0, 15.5], [0.0, 16.0, 7.5], [0.0, 0.0, 1.0]], ego_from_camera).unwrap()
}

/// A road along x: boundaries at |y| = 3 m (raised curb points), a divider at `divider_y`
/// (bright points), a crossing of bright points over x in [cross_x, cross_x + 2).
pub fn frame(k: usize, config: &TrainConfig, layout: &SampleLayout) -> PreparedSample {
    let g = grid();
    let (rows, cols) = (g.rows(), g.cols());
    let divider_y = -1.0 + 0.5 * (k % 5) as f32;
    let cross_x = -6.0 + 2.0 * (k % 6) as f32;
    let mut labels = vec![0u8; rows * cols];
    let mut points = Vec::new();
    let mut rng = SplitMix64::new(k as u64);
    for r in 0..rows {
        for c in 0..cols {
            let (x, y) = g.cell_centre_m(r, c);
            let class = if (y.abs() - 3.0).abs() < 0.3 {
                3
            } else if (cross_x..cross_x + 2.0).contains(&x) && y.abs() < 2.8 {
                2
            } else if (y - divider_y).abs() < 0.3 {
                1
            } else {
                0
            };
            labels[r * cols + c] = class;
            for _ in 0..3 {
                let jx = (rng.unit() as f32 - 0.5) * 0.45;
                let jy = (rng.unit() as f32 - 0.5) * 0.45;
                let (z, intensity) = match class {
                    3 => (-1.35, 20.0),
                    2 => (-1.5, 60.0),
                    1 => (-1.5, 90.0),
                    _ => (-1.5, 5.0 + 5.0 * rng.unit() as f32),
                };
                points.push(Point { x_m: x + jx, y_m: y + jy, z_m: z, intensity, time_lag_s: 0.0 });
            }
        }
    }
    let pillars = pillarize(&points, &g).unwrap();
    let [h, w] = layout.image_size;
    let images: Vec<u8> = (0..3 * h * w).map(|i| ((i * 31 + k * 17) % 251) as u8).collect();
    let index =
        SplatIndex::new(&[front_camera()], &config.teacher.camera.frustum, &g, &Device::flex()).unwrap();
    PreparedSample {
        scene: format!("scene-{}", k / 4),
        token: format!("frame-{k}"),
        point_features: pillars.features,
        cell_index: pillars.cell_index,
        labels,
        images,
        splat_cells: index.cell_of_point,
    }
}

pub fn dataset(config: &TrainConfig) -> PreparedSet {
    let layout = SampleLayout::of(config).unwrap();
    let train = (0..6).map(|k| frame(k, config, &layout)).collect();
    let val = (6..8).map(|k| frame(k, config, &layout)).collect();
    PreparedSet { layout, train, val }
}

struct Collect(Vec<f32>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.extend(param.val().into_data().try_into_vec::<f32>().unwrap());
    }
}

/// Every float tensor of the modules (weights and batch-norm statistics), in module order.
pub fn all_params(model: &TrainModel) -> Vec<f32> {
    params_of(model)
}

/// Every float tensor of a module, in module order.
pub fn params_of<M: Module>(module: &M) -> Vec<f32> {
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}
