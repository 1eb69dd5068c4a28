//! Model summary: trainable parameters (counted on the built modules) and multiply-accumulates
//! per frame (counted analytically from the configuration: a `k x k` convolution costs
//! `k² · C_in · C_out · H_out · W_out`, a linear layer `C_in · C_out` per row).

use burn::prelude::*;
use lidar2map::Result;

use crate::model::params::trainable_params;

use super::config::TrainConfig;
use super::step::TrainModel;

/// One line of the summary.
#[derive(Clone, Debug, PartialEq)]
pub struct ModuleCost {
    /// Module path (`student.pillars`, `teacher.camera`, ...).
    pub module: String,
    /// Trainable parameters.
    pub params: usize,
    /// Multiply-accumulates for one frame.
    pub macs: u64,
}

fn conv(k: usize, cin: usize, cout: usize, hw: (usize, usize)) -> u64 {
    (k * k * cin * cout) as u64 * (hw.0 * hw.1) as u64
}

fn half(hw: (usize, usize)) -> (usize, usize) {
    (hw.0.div_ceil(2), hw.1.div_ceil(2))
}

/// MACs of the pillar encoder for `points` points on a `rows x cols` grid.
pub fn pillar_encoder_macs(config: &TrainConfig, points: usize) -> u64 {
    let w = &config.student.widths;
    let full = (config.student.grid.rows(), config.student.grid.cols());
    let [c1, c2, c3] = w.blocks;
    let [n1, n2] = w.neck;
    let (h2, h4) = (half(full), half(half(full)));
    (15 * w.point * points) as u64
        + conv(3, w.point, c1, full)
        + conv(3, c1, c1, full)
        + conv(3, c1, c2, h2)
        + 2 * conv(3, c2, c2, h2)
        + conv(3, c2, c3, h4)
        + 2 * conv(3, c3, c3, h4)
        + conv(3, c1, c1, full)
        + conv(3, c2, c2, full)
        + conv(3, c3, c3, full)
        + conv(3, c1 + c2 + c3, n1, full)
        + conv(3, n1, n2, full)
}

/// MACs of a BEV-FPD with `channels_in` input channels (the student's widths and layers).
pub fn fpd_macs(config: &TrainConfig, channels_in: usize) -> u64 {
    let s = &config.student;
    let w = &s.widths;
    let full = (s.grid.rows(), s.grid.cols());
    let mut hw = half(full);
    let mut macs = conv(7, channels_in, w.fpd_stem, hw);
    let mut cin = w.fpd_stem;
    let stages = &w.fpd_stages[..s.fpd_layers.min(6)];
    for (i, &cout) in stages.iter().enumerate() {
        if i > 0 {
            hw = half(hw);
        }
        macs += conv(3, cin, cout, hw) + conv(3, cout, cout, hw) + 2 * conv(3, cout, cout, hw);
        if i > 0 || cin != cout {
            macs += conv(1, cin, cout, hw);
        }
        cin = cout;
    }
    let concat: usize = stages.iter().sum();
    let [h1, h2] = w.fpd_head;
    macs + conv(3, concat, h1, full) + conv(3, h1, h2, full) + conv(1, h2, s.classes.len(), full)
}

/// MACs of the teacher's camera branch (image encoder and depthnet, all cameras) and fusion.
pub fn camera_macs(config: &TrainConfig) -> Result<(u64, u64)> {
    let t = &config.teacher;
    let cameras = t.num_cameras as u64;
    if cameras == 0 {
        return Ok((0, 0));
    }
    let enc = &t.camera.encoder;
    let f = &t.camera.frustum;
    let mut hw = half((f.image_height, f.image_width));
    let mut macs = conv(3, enc.in_channels, enc.width, hw);
    let stages = enc.stride.trailing_zeros() as usize;
    let mut cin = enc.width;
    for stage in 0..stages {
        let cout = enc.width << stage;
        for i in 0..enc.blocks_per_stage {
            let stride2 = stage > 0 && i == 0;
            if stride2 {
                hw = half(hw);
            }
            macs += conv(3, cin, cout, hw) + conv(3, cout, cout, hw);
            if stride2 || cin != cout {
                macs += conv(1, cin, cout, hw);
            }
            cin = cout;
        }
    }
    let depth = f.depth_bins()?;
    macs += conv(1, cin, depth + t.camera.bev_channels, hw);
    let lift = (depth * t.camera.bev_channels) as u64 * (hw.0 * hw.1) as u64;
    let grid = (config.student.grid.rows(), config.student.grid.cols());
    let c = t.camera.bev_channels;
    let fusion = conv(3, c + t.lidar_channels, c, grid) + conv(3, c + 2, c, grid);
    Ok((cameras * (macs + lift), fusion))
}

/// Parameters and MACs per module of the configuration's trained modules (built on the CPU).
pub fn summarize(config: &TrainConfig) -> Result<Vec<ModuleCost>> {
    let model = TrainModel::init(config, &Device::flex())?;
    let points = config.sweeps.max_points as usize;
    let mut rows = vec![
        ModuleCost {
            module: "student.pillars".into(),
            params: trainable_params(&model.student.pillars),
            macs: pillar_encoder_macs(config, points),
        },
        ModuleCost {
            module: "student.fpd".into(),
            params: trainable_params(&model.student.fpd),
            macs: fpd_macs(config, config.student.widths.neck[1]),
        },
    ];
    if let Some(teacher) = &model.teacher {
        let (camera, fusion) = camera_macs(config)?;
        let decoder_params = trainable_params(teacher.decoder());
        let decoder_in = config.teacher_decoder().channels_in;
        rows.push(ModuleCost {
            module: format!("teacher.camera+fusion ({} cameras)", config.teacher.num_cameras),
            params: trainable_params(teacher) - decoder_params,
            macs: camera + fusion,
        });
        rows.push(ModuleCost {
            module: "teacher.fpd".into(),
            params: decoder_params,
            macs: fpd_macs(config, decoder_in),
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_student_macs_match_the_released_model() {
        // Reference: about 600 GMAC per frame (pillar encoder about 190, FPD about 409).
        let config = TrainConfig::paper_map();
        let pillars = pillar_encoder_macs(&config, 81_920) as f64 / 1e9;
        let fpd = fpd_macs(&config, 128) as f64 / 1e9;
        println!("pillars {pillars:.1} GMAC, fpd {fpd:.1} GMAC");
        assert!((pillars - 190.0).abs() / 190.0 < 0.1, "{pillars}");
        assert!((fpd - 409.0).abs() / 409.0 < 0.1, "{fpd}");
    }
}
