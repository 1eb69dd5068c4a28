//! Training losses: segmentation (cross-entropy + Lovász-softmax) for the student and the
//! teacher, feature distillation (L1 between tree-filter affinity maps) and logit distillation
//! (KL divergence from the teacher's soft labels).
//!
//! Total = `w_s L_seg(student) + w_t L_seg(teacher) + w_fd L_feature + w_ld L_logit`, with the
//! paper's weights 1, 1, 0.4 and 1.5 as defaults ([`DistillLossConfig`]). A weight of 0 skips
//! its term entirely (the ablation switches).

use burn::config::Config;
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Int, Tensor, TensorData};
use lidar2map::{Error, Result};
use rayon::prelude::*;

use super::tree_filter::{affinity, FilterGuide};

/// Ground-truth labels read to the host once and checked: class indices per cell.
#[derive(Clone, Debug)]
pub struct HostLabels {
    /// `[B, H, W]`.
    pub shape: [usize; 3],
    /// Number of classes (including background 0).
    pub classes: usize,
    /// Class index per cell, row-major over `[B, H, W]`.
    pub values: Vec<u32>,
}

impl HostLabels {
    /// Reads and validates `labels` (`[B, H, W]`, values in `0..classes`).
    pub fn read(labels: &Tensor<3, Int>, classes: usize) -> Result<Self> {
        let shape = labels.dims();
        let raw = labels
            .clone()
            .into_data()
            .try_into_vec_as::<i64>()
            .map_err(|e| Error::Internal(format!("labels not readable as integers: {e:?}")))?;
        let mut values = Vec::with_capacity(raw.len());
        for (i, &v) in raw.iter().enumerate() {
            if v < 0 || v as usize >= classes {
                return Err(Error::InvalidArgument(format!(
                    "labels: cell {i} has class {v}, expected 0..{classes}"
                )));
            }
            values.push(v as u32);
        }
        Ok(Self { shape, classes, values })
    }

    /// One-hot float tensor of the labels.
    ///
    /// # Shapes
    /// - output: `[B, classes, H, W]`
    pub fn one_hot(&self, device: &burn::tensor::Device) -> Tensor<4> {
        let [b, h, w] = self.shape;
        let n = h * w;
        let mut hot = vec![0f32; b * self.classes * n];
        for (i, &c) in self.values.iter().enumerate() {
            let (bi, cell) = (i / n, i % n);
            hot[(bi * self.classes + c as usize) * n + cell] = 1.0;
        }
        Tensor::from_data(TensorData::new(hot, [b, self.classes, h, w]), device)
    }

    /// Foreground classes (index >= 1) present in the labels.
    pub fn present_foreground(&self) -> Vec<usize> {
        let mut seen = vec![false; self.classes];
        for &c in &self.values {
            seen[c as usize] = true;
        }
        (1..self.classes).filter(|&c| seen[c]).collect()
    }
}

fn check_logits(logits: &Tensor<4>, labels: &HostLabels, what: &str) -> Result<()> {
    let [b, k, h, w] = logits.dims();
    let [lb, lh, lw] = labels.shape;
    if [b, h, w] != [lb, lh, lw] || k != labels.classes {
        return Err(Error::InvalidArgument(format!(
            "{what}: logits [{b}, {k}, {h}, {w}] do not match labels [{lb}, {lh}, {lw}] with {} classes",
            labels.classes
        )));
    }
    Ok(())
}

/// Mean cross-entropy over all cells.
///
/// # Shapes
/// - `logits`: `[B, K, H, W]`; labels `[B, H, W]` with `K` classes
/// - output: `[1]`
pub fn cross_entropy(logits: Tensor<4>, labels: &HostLabels) -> Result<Tensor<1>> {
    check_logits(&logits, labels, "cross-entropy")?;
    let [b, _, h, w] = logits.dims();
    let hot = labels.one_hot(&logits.device());
    let nll = -(log_softmax(logits, 1) * hot).sum();
    Ok(nll / (b * h * w) as f64)
}

/// The gradient of the Lovász extension of the Jaccard loss for ground truth `fg_sorted`
/// (0/1, sorted by decreasing error): `Δ_k = J_k - J_{k-1}`, `J_k = 1 - I_k / U_k` over the
/// first `k + 1` cells.
fn lovasz_weights(fg_sorted: &[f32]) -> Vec<f32> {
    let gts: f64 = fg_sorted.iter().map(|&v| v as f64).sum();
    let (mut cum_fg, mut cum_bg, mut prev) = (0f64, 0f64, 0f64);
    fg_sorted
        .iter()
        .map(|&fg| {
            cum_fg += fg as f64;
            cum_bg += 1.0 - fg as f64;
            let jaccard = 1.0 - (gts - cum_fg) / (gts + cum_bg);
            let delta = jaccard - prev;
            prev = jaccard;
            delta as f32
        })
        .collect()
}

/// Lovász-softmax (Berman et al. 2018) over the foreground classes present in the labels
/// (background ignored), all cells of the batch pooled, averaged over those classes. Zero when
/// no foreground class is present.
///
/// The sort and the Lovász weights are computed on the host from the current errors; the loss
/// is `Σ errors ⊙ weights`, whose gradient is the Lovász extension's gradient.
///
/// # Shapes
/// - `probs`: `[B, K, H, W]` class probabilities (softmax over `K`)
/// - output: `[1]`
pub fn lovasz_softmax(probs: Tensor<4>, labels: &HostLabels) -> Result<Tensor<1>> {
    check_logits(&probs, labels, "Lovász-softmax")?;
    let [b, k, h, w] = probs.dims();
    let device = probs.device();
    let present = labels.present_foreground();
    if present.is_empty() {
        return Ok(probs.sum() * 0.0);
    }
    let hot = labels.one_hot(&device);
    let errors = (hot - probs).abs();
    let host_errors = errors
        .clone()
        .detach()
        .into_data()
        .try_into_vec_as::<f32>()
        .map_err(|e| Error::Internal(format!("Lovász errors not readable: {e:?}")))?;
    let n = h * w;
    // Per present class: sort all cells of the batch by error, weight each cell by Δ.
    let per_class: Vec<(usize, Vec<f32>)> = present
        .par_iter()
        .map(|&c| {
            let idx = |cell: usize| ((cell / n) * k + c) * n + cell % n;
            let mut cells: Vec<usize> = (0..b * n).collect();
            cells.sort_unstable_by(|&x, &y| host_errors[idx(y)].total_cmp(&host_errors[idx(x)]));
            let fg: Vec<f32> =
                cells.iter().map(|&cell| (labels.values[cell] as usize == c) as u8 as f32).collect();
            let delta = lovasz_weights(&fg);
            let mut weight = vec![0f32; b * n];
            for (&cell, d) in cells.iter().zip(delta) {
                weight[cell] = d;
            }
            (c, weight)
        })
        .collect();
    let mut weights = vec![0f32; b * k * n];
    for (c, weight) in per_class {
        for (cell, wgt) in weight.into_iter().enumerate() {
            weights[((cell / n) * k + c) * n + cell % n] = wgt;
        }
    }
    let weights = Tensor::<4>::from_data(TensorData::new(weights, [b, k, h, w]), &device);
    Ok((errors * weights).sum() / present.len() as f64)
}

/// Segmentation loss: cross-entropy + Lovász-softmax.
///
/// # Shapes
/// - `logits`: `[B, K, H, W]`
/// - output: `[1]`
pub fn segmentation_loss(logits: Tensor<4>, labels: &HostLabels) -> Result<Tensor<1>> {
    let ce = cross_entropy(logits.clone(), labels)?;
    let ls = lovasz_softmax(softmax(logits, 1), labels)?;
    Ok(ce + ls)
}

/// Logit distillation: `KL(softmax(t / T) || softmax(s / T))` summed over classes, averaged over
/// cells; the teacher's distribution is detached.
///
/// # Shapes
/// - `teacher_logits`, `student_logits`: `[B, K, H, W]`
/// - output: `[1]`
pub fn logit_kd(teacher_logits: Tensor<4>, student_logits: Tensor<4>, temperature: f64) -> Result<Tensor<1>> {
    if teacher_logits.dims() != student_logits.dims() {
        return Err(Error::InvalidArgument(format!(
            "logit distillation: teacher logits {:?} vs student logits {:?}",
            teacher_logits.dims(),
            student_logits.dims()
        )));
    }
    if temperature.is_nan() || temperature <= 0.0 {
        return Err(Error::InvalidArgument(format!(
            "logit distillation: temperature must be > 0, found {temperature}"
        )));
    }
    let [b, _, h, w] = student_logits.dims();
    let t = teacher_logits.detach() / temperature;
    let log_p_t = log_softmax(t.clone(), 1);
    let p_t = softmax(t, 1);
    let log_p_s = log_softmax(student_logits / temperature, 1);
    Ok((p_t * (log_p_t - log_p_s)).sum() / (b * h * w) as f64)
}

/// Bilinear resize (half-pixel centres) to `size`, or the map itself when it already has it.
///
/// # Shapes
/// - `map`: `[B, C, H, W]` → `[B, C, size[0], size[1]]`
pub fn resize_bilinear(map: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    crate::model::resize::resize_bilinear(map, size, crate::model::resize::Corners::HalfPixel)
}

/// Settings of the feature distillation's tree filters.
#[derive(Config, Debug)]
pub struct FeatureKdConfig {
    /// Multiplier of the low-level guide's squared distances (edge factor `exp(-s d)`).
    #[config(default = 1.0)]
    pub low_distance_scale: f32,
    /// Multiplier of the high-level guide's squared distances.
    #[config(default = 1.0)]
    pub high_distance_scale: f32,
    /// Treat the teacher's affinity maps as constants (gradients reach the student only).
    #[config(default = false)]
    pub detach_teacher: bool,
}

/// Feature distillation: for every BEV-FPD level `i`, both branches' maps (and the low guide)
/// resized to `size`, the affinity maps
/// `M_T,i = TF(TF(T_i, low), tree(T_i), dist(T_i))` and
/// `M_S,i = TF(TF(S_i, low), tree(T_i), dist(S_i))`, and
/// `L = Σ_i |M_T,i - M_S,i|_1 / B`.
///
/// # Shapes
/// - `teacher_levels[i]`, `student_levels[i]`: `[B, C_i, H_i, W_i]` (equal per level)
/// - `low_guide`: `[B, C_low, H, W]` (the raw pillar BEV map)
/// - output: `[1]`
pub fn feature_kd(
    teacher_levels: &[Tensor<4>],
    student_levels: &[Tensor<4>],
    low_guide: Tensor<4>,
    size: [usize; 2],
    config: &FeatureKdConfig,
) -> Result<Tensor<1>> {
    if teacher_levels.len() != student_levels.len() || teacher_levels.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "feature distillation: expected the same non-zero number of levels, found teacher {} vs student {}",
            teacher_levels.len(),
            student_levels.len()
        )));
    }
    let b = low_guide.dims()[0];
    let low = FilterGuide::from_features(resize_bilinear(low_guide, size), config.low_distance_scale)?;
    let mut total: Option<Tensor<1>> = None;
    for (i, (t, s)) in teacher_levels.iter().zip(student_levels).enumerate() {
        let (td, sd) = (t.dims(), s.dims());
        if td != sd || td[0] != b {
            return Err(Error::InvalidArgument(format!(
                "feature distillation level {i}: teacher {td:?} vs student {sd:?} (batch {b})"
            )));
        }
        let t = resize_bilinear(if config.detach_teacher { t.clone().detach() } else { t.clone() }, size);
        let s = resize_bilinear(s.clone(), size);
        let high_t = FilterGuide::from_features(t.clone(), config.high_distance_scale)?;
        let high_s = FilterGuide::with_tree_of(&high_t, s.clone(), config.high_distance_scale)?;
        let m_t = affinity(t, &low, &high_t)?;
        let m_s = affinity(s, &low, &high_s)?;
        let term = (m_t - m_s).abs().sum() / b as f64;
        total = Some(match total {
            Some(acc) => acc + term,
            None => term,
        });
    }
    total.ok_or_else(|| Error::Internal("feature distillation: no level".into()))
}

/// Weights and switches of the training loss.
#[derive(Config, Debug)]
pub struct DistillLossConfig {
    /// Number of classes (background included).
    pub classes: usize,
    /// Weight of the student's segmentation loss.
    #[config(default = 1.0)]
    pub student_seg_weight: f64,
    /// Weight of the teacher's segmentation loss.
    #[config(default = 1.0)]
    pub teacher_seg_weight: f64,
    /// Weight of the feature distillation (0 disables it).
    #[config(default = 0.4)]
    pub feature_kd_weight: f64,
    /// Weight of the logit distillation (0 disables it).
    #[config(default = 1.5)]
    pub logit_kd_weight: f64,
    /// Softmax temperature of the logit distillation.
    #[config(default = 1.0)]
    pub temperature: f64,
    /// The feature distillation's tree-filter settings.
    #[config(default = "FeatureKdConfig::new()")]
    pub feature_kd: FeatureKdConfig,
}

/// What one branch (student or teacher) hands to the loss.
#[derive(Clone, Debug)]
pub struct BranchOutput {
    /// `[B, K, H, W]` class logits.
    pub logits: Tensor<4>,
    /// The BEV-FPD levels used by the feature distillation, `[B, C_i, H_i, W_i]` each.
    pub levels: Vec<Tensor<4>>,
}

/// The loss terms of one step (weighted total and the unweighted parts).
#[derive(Clone, Debug)]
pub struct LossTerms {
    /// The weighted sum to back-propagate.
    pub total: Tensor<1>,
    /// Student segmentation loss.
    pub student_seg: Tensor<1>,
    /// Teacher segmentation loss (when a teacher ran).
    pub teacher_seg: Option<Tensor<1>>,
    /// Feature distillation (when enabled and a teacher ran).
    pub feature_kd: Option<Tensor<1>>,
    /// Logit distillation (when enabled and a teacher ran).
    pub logit_kd: Option<Tensor<1>>,
}

/// The training loss, built from [`DistillLossConfig::init`].
#[derive(Clone, Debug)]
pub struct DistillLoss {
    classes: usize,
    student_seg_weight: f64,
    teacher_seg_weight: f64,
    feature_kd_weight: f64,
    logit_kd_weight: f64,
    temperature: f64,
    low_distance_scale: f32,
    high_distance_scale: f32,
    detach_teacher: bool,
}

impl DistillLoss {
    /// The same loss with both distillation weights multiplied by `scale` (a warm-up; a zero
    /// weight skips the term's computation).
    pub fn with_distillation_scale(&self, scale: f64) -> DistillLoss {
        DistillLoss {
            feature_kd_weight: self.feature_kd_weight * scale,
            logit_kd_weight: self.logit_kd_weight * scale,
            ..self.clone()
        }
    }
}

impl DistillLossConfig {
    /// Builds the loss.
    pub fn init(&self) -> DistillLoss {
        DistillLoss {
            classes: self.classes,
            student_seg_weight: self.student_seg_weight,
            teacher_seg_weight: self.teacher_seg_weight,
            feature_kd_weight: self.feature_kd_weight,
            logit_kd_weight: self.logit_kd_weight,
            temperature: self.temperature,
            low_distance_scale: self.feature_kd.low_distance_scale,
            high_distance_scale: self.feature_kd.high_distance_scale,
            detach_teacher: self.feature_kd.detach_teacher,
        }
    }
}

impl DistillLoss {
    /// The loss of one step. Without a teacher only the student's segmentation loss counts.
    /// The feature distillation needs `low_guide` (the raw pillar BEV map) and `kd_size`
    /// (the layer3 resolution the levels are resized to).
    ///
    /// # Shapes
    /// - `student.logits`, `teacher.logits`: `[B, K, H, W]`; `labels`: `[B, H, W]`
    /// - `low_guide`: `[B, C_low, H, W]`
    /// - output terms: `[1]` each
    pub fn forward(
        &self,
        student: &BranchOutput,
        teacher: Option<&BranchOutput>,
        labels: &Tensor<3, Int>,
        low_guide: Option<Tensor<4>>,
        kd_size: [usize; 2],
    ) -> Result<LossTerms> {
        let host = HostLabels::read(labels, self.classes)?;
        let student_seg = segmentation_loss(student.logits.clone(), &host)?;
        let mut total = student_seg.clone() * self.student_seg_weight;
        let (mut teacher_seg, mut feature_kd_term, mut logit_kd_term) = (None, None, None);
        if let Some(teacher) = teacher {
            let seg = segmentation_loss(teacher.logits.clone(), &host)?;
            total = total + seg.clone() * self.teacher_seg_weight;
            teacher_seg = Some(seg);
            if self.feature_kd_weight != 0.0 {
                let low = low_guide.ok_or_else(|| {
                    Error::InvalidArgument(
                        "feature distillation needs the low-level guide (pillar BEV map)".into(),
                    )
                })?;
                let config = FeatureKdConfig::new()
                    .with_low_distance_scale(self.low_distance_scale)
                    .with_high_distance_scale(self.high_distance_scale)
                    .with_detach_teacher(self.detach_teacher);
                let fd = feature_kd(&teacher.levels, &student.levels, low, kd_size, &config)?;
                total = total + fd.clone() * self.feature_kd_weight;
                feature_kd_term = Some(fd);
            }
            if self.logit_kd_weight != 0.0 {
                let ld = logit_kd(teacher.logits.clone(), student.logits.clone(), self.temperature)?;
                total = total + ld.clone() * self.logit_kd_weight;
                logit_kd_term = Some(ld);
            }
        }
        Ok(LossTerms {
            total,
            student_seg,
            teacher_seg,
            feature_kd: feature_kd_term,
            logit_kd: logit_kd_term,
        })
    }
}

#[cfg(test)]
mod tests;
