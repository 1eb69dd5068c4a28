//! `lidar2map ablate`: equal-budget runs of the distillation modes (the paper's Tab. 6) and of
//! the BEV-FPD depth (Tab. 7), each with several seeds, reported as mean ± std.
//!
//! Every row trains the same number of student updates (`steps` of the same batch) with seeds
//! `seed, seed + 1, ...` of the base configuration (the seed sets the initialisation and the
//! frame order). The output folder gets one run folder per row and seed and, rewritten after
//! every run so that an interrupted ablation keeps what it measured:
//! - `ablation.json`: `{"rows": [{"variant": "baseline", "fpd_layers": 3, "miou_mean": ..,
//!   "miou_std": .., "miou_per_seed": [..], "teacher_miou_mean": .. | null, "steps": ..}, ..]}`
//!   (fractions, not percent; more fields beside);
//! - `ablation.md`: the table in percent;
//! - `ablation.png`: a bar per row (mean, a whisker of ± std, a dot per seed) beside the
//!   paper's number.
//!
//! A run folder that already holds a finished run of the same configuration is read back, not
//! trained again (`--resume` semantics), so a stopped ablation continues where it stopped.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use lidar2map::{Error, Result};
use serde::{Deserialize, Serialize};

use crate::data::preview::Picture;
use crate::data::source::Dataset;
use crate::model::params::trainable_params;

use super::config::{Distillation, TrainConfig};
use super::dataset::prepare_dataset;
use super::parallel::TrainDevices;
use super::plot::PALETTE;
use super::run::{train, RunOptions};

/// The file in a run folder with the wall time of the ablation session that trained it.
const TIMING_FILE: &str = "ablation.timing.json";

/// One row of the ablation: a distillation mode at a BEV-FPD depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    /// The distillation mode.
    pub mode: Distillation,
    /// BEV-FPD layers of the student (and the teacher's decoder).
    pub fpd_layers: usize,
}

/// The paper's Tab. 6 (nuScenes, 4-layer FPD), in the order of [`Distillation::ALL`].
const PAPER_TAB6: [f64; 5] = [52.2, 52.6, 53.5, 53.7, 54.3];
/// The paper's Tab. 7: the full method with 2, 4 and 6 FPD layers.
const PAPER_TAB7: [(usize, f64); 3] = [(2, 43.8), (4, 54.3), (6, 57.4)];

impl Variant {
    /// Reads `mode` or `mode:layers` (`baseline`, `all:6`); without layers, `base_layers`.
    pub fn parse(text: &str, base_layers: usize) -> Result<Self> {
        let text = text.trim();
        let (mode, layers) = match text.split_once(':') {
            Some((m, l)) => {
                let layers = l.parse::<usize>().ok().filter(|n| (1..=6).contains(n)).ok_or_else(|| {
                    Error::InvalidArgument(format!(
                        "--variants `{text}`: FPD layers `{l}` is not a number in 1..=6"
                    ))
                })?;
                (m, layers)
            }
            None => (text, base_layers),
        };
        Ok(Self { mode: Distillation::parse(mode)?, fpd_layers: layers })
    }

    /// The default rows: every mode at `base_layers`, then the full method at 2, 4 and 6
    /// layers (those other than `base_layers`).
    pub fn defaults(base_layers: usize) -> Vec<Self> {
        let mut rows: Vec<Self> =
            Distillation::ALL.into_iter().map(|mode| Self { mode, fpd_layers: base_layers }).collect();
        rows.extend(
            [2, 4, 6]
                .into_iter()
                .filter(|&l| l != base_layers)
                .map(|fpd_layers| Self { mode: Distillation::All, fpd_layers }),
        );
        rows
    }

    /// Reads a comma-separated list; `None` gives [`Variant::defaults`].
    pub fn list(text: Option<&str>, base_layers: usize) -> Result<Vec<Self>> {
        let Some(text) = text else {
            return Ok(Self::defaults(base_layers));
        };
        let rows = text
            .split(',')
            .filter(|t| !t.trim().is_empty())
            .map(|t| Self::parse(t, base_layers))
            .collect::<Result<Vec<_>>>()?;
        if rows.is_empty() {
            return Err(Error::InvalidArgument("--variants: expected at least one variant".into()));
        }
        Ok(rows)
    }

    /// `all (6-layer FPD)`.
    pub fn label(&self) -> String {
        format!("{} ({}-layer FPD)", self.mode.name(), self.fpd_layers)
    }

    /// The run folder name of seed `seed`: `all_6l_seed2`.
    pub fn slug(&self, seed: u64) -> String {
        format!("{}_{}l_seed{seed}", self.mode.name(), self.fpd_layers)
    }

    /// The paper's mIoU (percent) for this row, where it has one: a mode at the base depth is
    /// compared with Tab. 6 (measured at 4 layers), the full method at another depth with
    /// Tab. 7.
    pub fn paper_miou(&self, base_layers: usize) -> Option<f64> {
        if self.fpd_layers == base_layers {
            let k = Distillation::ALL.iter().position(|&m| m == self.mode)?;
            return PAPER_TAB6.get(k).copied();
        }
        (self.mode == Distillation::All)
            .then(|| PAPER_TAB7.iter().find(|(l, _)| *l == self.fpd_layers).map(|(_, v)| *v))
            .flatten()
    }
}

/// Mean and sample standard deviation (`n - 1`; 0 for one value).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// One row of `ablation.json` (IoUs as fractions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AblationRow {
    /// The distillation mode (`baseline`, `pgf2m_only`, `feature_kd`, `logit_kd`, `all`).
    pub variant: String,
    /// BEV-FPD layers.
    pub fpd_layers: usize,
    /// Mean of the student's validation mIoU over the seeds.
    pub miou_mean: f64,
    /// Its sample standard deviation.
    pub miou_std: f64,
    /// The student's mIoU of each seed, in seed order.
    pub miou_per_seed: Vec<f64>,
    /// Mean of the teacher's mIoU, where a teacher trained.
    pub teacher_miou_mean: Option<f64>,
    /// Its sample standard deviation.
    pub teacher_miou_std: Option<f64>,
    /// The teacher's mIoU of each seed.
    pub teacher_miou_per_seed: Vec<f64>,
    /// Mean IoU per foreground class over the seeds (`None` where never defined).
    pub iou_mean: Vec<Option<f64>>,
    /// Student updates (steps of `batch_size` frames), the same for every row.
    pub steps: usize,
    /// Frames per step.
    pub batch_size: usize,
    /// The student's trainable parameters.
    pub student_params: usize,
    /// Mean training time per seed, seconds (of the session that trained each run, also when
    /// a later ablation read it back).
    pub seconds_mean: f64,
    /// The paper's mIoU (fraction) for this row, where it has one.
    pub paper_miou: Option<f64>,
}

/// A whole ablation, as `ablation.json` holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ablation {
    /// The base preset, or the configuration file the rows started from.
    pub preset: String,
    /// The dataset, described.
    pub dataset: String,
    /// The seeds every row ran with.
    pub seeds: Vec<u64>,
    /// Validation frames.
    pub val_frames: usize,
    /// Foreground class names, in `iou_mean` order.
    pub classes: Vec<String>,
    /// The rows, in the order asked for.
    pub rows: Vec<AblationRow>,
    /// The frozen teacher the distillation rows learnt from, where one was given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frozen_teacher: Option<String>,
}

/// What to run.
#[derive(Clone, Debug)]
pub struct AblationPlan {
    /// The base configuration (a preset or a configuration file).
    pub base: TrainConfig,
    /// Its preset name or file path (for the report).
    pub preset: String,
    /// The rows.
    pub variants: Vec<Variant>,
    /// Seeds per row (the base seed and the next ones).
    pub seeds: usize,
    /// Steps per run.
    pub steps: usize,
    /// The output folder.
    pub out: PathBuf,
    /// The devices to train on.
    pub devices: TrainDevices,
    /// Show progress bars.
    pub progress: bool,
    /// A frozen teacher for the distillation rows ([`TrainConfig::frozen_teacher`]).
    pub frozen_teacher: Option<String>,
}

/// Runs every row of `plan` with every seed on `dataset`, writing the reports after each run.
pub fn run_ablation(plan: &AblationPlan, dataset: &mut Dataset) -> Result<Ablation> {
    if plan.steps == 0 || plan.seeds == 0 || plan.variants.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "ablate: expected at least one step, seed and variant, found {} steps, {} seeds, {} variants",
            plan.steps,
            plan.seeds,
            plan.variants.len()
        )));
    }
    std::fs::create_dir_all(&plan.out).map_err(|e| Error::io(&plan.out, e))?;
    let base_layers = plan.base.student.fpd_layers;
    let seeds: Vec<u64> = (0..plan.seeds as u64).map(|k| plan.base.seed.wrapping_add(k)).collect();
    let mut report = Ablation {
        preset: plan.preset.clone(),
        dataset: dataset.describe(),
        seeds: seeds.clone(),
        val_frames: 0,
        classes: plan.base.student.classes.iter().skip(1).cloned().collect(),
        rows: Vec::new(),
        frozen_teacher: plan.frozen_teacher.clone(),
    };
    for variant in &plan.variants {
        let mut config = plan.base.clone();
        config.distillation = variant.mode;
        config.student.fpd_layers = variant.fpd_layers;
        if variant.mode.distils() {
            config.frozen_teacher = plan.frozen_teacher.clone();
        }
        config.steps = plan.steps;
        config.epochs = None;
        config.val_every = plan.steps;
        let set = prepare_dataset(dataset, &config, &plan.out.join("prepared"))?;
        report.val_frames = set.val.len();
        let (mut student, mut teacher, mut per_class, mut seconds, mut params) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), 0);
        for &seed in &seeds {
            config.seed = seed;
            let run_dir = plan.out.join(variant.slug(seed));
            let start = Instant::now();
            let options = RunOptions {
                run_dir: run_dir.clone(),
                resume: true,
                steps: None,
                stop_after: None,
                progress: plan.progress,
                devices: plan.devices.clone(),
            };
            // A run trained by an earlier ablation is read back; its training time was recorded.
            let timing = run_dir.join(TIMING_FILE);
            let earlier: Option<f64> = std::fs::read(&timing)
                .ok()
                .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
                .and_then(|v| v["seconds"].as_f64());
            let outcome = train(&config, &set, &options)?;
            let same = |c: &TrainConfig| serde_json::to_string(c).ok();
            if same(&outcome.config) != same(&config) {
                return Err(Error::InvalidArgument(format!(
                    "ablate: {} holds a run of another configuration; remove it or choose another --out",
                    run_dir.display()
                )));
            }
            let took = match earlier {
                Some(t) if outcome.state.step == plan.steps => t,
                _ => {
                    let t = start.elapsed().as_secs_f64();
                    let json = serde_json::json!({ "seconds": t }).to_string();
                    crate::onnx::write_atomic(&timing, json.as_bytes())?;
                    t
                }
            };
            seconds.push(took);
            let last = outcome.state.validations.last().ok_or_else(|| {
                Error::InvalidArgument("ablate: the dataset has no validation scene".into())
            })?;
            student.push(last.report.miou);
            teacher.extend(last.teacher.as_ref().map(|t| t.miou));
            per_class.push(last.report.iou.iter().skip(1).copied().collect::<Vec<_>>());
            params = trainable_params(&outcome.model.student);
            println!(
                "{} seed {seed}: student mIoU {:.1} %{}",
                variant.label(),
                100.0 * last.report.miou,
                last.teacher
                    .as_ref()
                    .map(|t| format!(", teacher {:.1} %", 100.0 * t.miou))
                    .unwrap_or_default()
            );
        }
        let (miou_mean, miou_std) = mean_std(&student);
        let (t_mean, t_std) = mean_std(&teacher);
        let iou_mean = (0..report.classes.len())
            .map(|c| {
                let v: Vec<f64> = per_class.iter().filter_map(|r| r.get(c).copied().flatten()).collect();
                (!v.is_empty()).then(|| mean_std(&v).0)
            })
            .collect();
        report.rows.push(AblationRow {
            variant: variant.mode.name().to_string(),
            fpd_layers: variant.fpd_layers,
            miou_mean,
            miou_std,
            miou_per_seed: student,
            teacher_miou_mean: (!teacher.is_empty()).then_some(t_mean),
            teacher_miou_std: (!teacher.is_empty()).then_some(t_std),
            teacher_miou_per_seed: teacher,
            iou_mean,
            steps: plan.steps,
            batch_size: config.batch_size,
            student_params: params,
            seconds_mean: mean_std(&seconds).0,
            paper_miou: variant.paper_miou(base_layers).map(|v| v / 100.0),
        });
        report.write(&plan.out)?;
    }
    Ok(report)
}

impl Ablation {
    /// The table in percent, one row per variant.
    pub fn markdown(&self) -> String {
        let mut t = format!(
            "# Ablation ({}, dataset {})\n\nStudent validation IoU (%) over {} frames, argmax; mean ± \
             sample std over seeds {:?}; every row the same number of student updates. The paper's \
             numbers are nuScenes (Tab. 6 at 4 FPD layers, Tab. 7).\n\n| variant | FPD layers | ",
            self.preset, self.dataset, self.val_frames, self.seeds
        );
        if let Some(teacher) = &self.frozen_teacher {
            let at = t.rfind("\n\n| variant").unwrap_or(t.len());
            t.insert_str(
                at,
                &format!(
                    " The distillation rows learnt from a frozen teacher trained before them ({teacher}), \
                     not online as in the paper; their teacher mIoU is that teacher's."
                ),
            );
        }
        for c in &self.classes {
            let _ = write!(t, "{c} | ");
        }
        t.push_str(
            "mIoU | per seed | teacher mIoU | paper mIoU | steps x batch | params | s/run |\n|---|---:|",
        );
        t.push_str(&"---:|".repeat(self.classes.len() + 7));
        t.push('\n');
        let pct = |v: f64| format!("{:.1}", 100.0 * v);
        for r in &self.rows {
            let _ = write!(t, "| {} | {} | ", r.variant, r.fpd_layers);
            for v in &r.iou_mean {
                let _ = write!(t, "{} | ", v.map(pct).unwrap_or_else(|| "-".into()));
            }
            let seeds: Vec<String> = r.miou_per_seed.iter().map(|&v| pct(v)).collect();
            let teacher = match (r.teacher_miou_mean, r.teacher_miou_std) {
                (Some(m), Some(s)) => format!("{} ± {}", pct(m), pct(s)),
                _ => "-".into(),
            };
            let _ = writeln!(
                t,
                "{} ± {} | {} | {teacher} | {} | {} x {} | {} | {:.0} |",
                pct(r.miou_mean),
                pct(r.miou_std),
                seeds.join(", "),
                r.paper_miou.map(pct).unwrap_or_else(|| "-".into()),
                r.steps,
                r.batch_size,
                r.student_params,
                r.seconds_mean
            );
        }
        let verdicts = self.against_baseline();
        if !verdicts.is_empty() {
            t.push_str(
                "\nAgainst the baseline of the same depth (a difference counts when it is larger than \
                 the sum of the two rows' seed std's):\n\n",
            );
            for v in verdicts {
                let _ = writeln!(t, "- {v}");
            }
        }
        t
    }

    /// One sentence per row (and per teacher) that has a baseline row of the same FPD depth:
    /// the difference of the means in points, the sum of the two seed std's, and whether the
    /// difference is beyond that sum. With one seed per row there is no spread to judge by,
    /// and the sentence says so instead of a verdict.
    pub fn against_baseline(&self) -> Vec<String> {
        let one_seed = self.seeds.len() < 2;
        let verdict = |diff: f64, noise: f64| {
            if one_seed {
                return format!("{:+.1} points (one seed: no spread to judge it by)", 100.0 * diff);
            }
            let word = if diff.abs() > noise { "beyond the seed noise" } else { "within the seed noise" };
            format!("{:+.1} points (std sum {:.1}): {word}", 100.0 * diff, 100.0 * noise)
        };
        let mut out = Vec::new();
        for r in &self.rows {
            let Some(base) =
                self.rows.iter().find(|b| b.variant == "baseline" && b.fpd_layers == r.fpd_layers)
            else {
                continue;
            };
            if r.variant != "baseline" {
                let v = verdict(r.miou_mean - base.miou_mean, r.miou_std + base.miou_std);
                out.push(format!("{} ({} layers), student: {v}", r.variant, r.fpd_layers));
            }
            if let (Some(m), Some(s)) = (r.teacher_miou_mean, r.teacher_miou_std) {
                let v = verdict(m - base.miou_mean, s + base.miou_std);
                out.push(format!(
                    "{} ({} layers), its teacher against the baseline student: {v}",
                    r.variant, r.fpd_layers
                ));
            }
        }
        out
    }

    /// Writes `ablation.json`, `ablation.md` and `ablation.png` into `out`.
    pub fn write(&self, out: &Path) -> Result<()> {
        let json =
            serde_json::to_string_pretty(self).map_err(|e| Error::Internal(format!("ablation JSON: {e}")))?;
        crate::onnx::write_atomic(&out.join("ablation.json"), json.as_bytes())?;
        crate::onnx::write_atomic(&out.join("ablation.md"), self.markdown().as_bytes())?;
        self.chart().write_png(&out.join("ablation.png"))
    }

    /// The bar chart: per row, the student's mean mIoU (bar), ± std (whisker), each seed (dot),
    /// the teacher's mean (a purple tick) and the paper's number (a grey bar beside).
    pub fn chart(&self) -> Picture {
        const SLOT: usize = 150;
        const LEFT: usize = 70;
        const TOP: usize = 50;
        const PLOT_H: usize = 360;
        let width = (LEFT + 20 + SLOT * self.rows.len().max(1)).max(900);
        let height = TOP + PLOT_H + 130;
        let mut pic = Picture::new(width, height, [255, 255, 255]);
        pic.text(
            LEFT,
            12,
            &format!("ablation: student validation miou in percent, {} seeds", self.seeds.len()),
            2,
            [0, 0, 0],
        );
        let y_max = self
            .rows
            .iter()
            .flat_map(|r| {
                r.miou_per_seed
                    .iter()
                    .copied()
                    .chain([r.miou_mean + r.miou_std])
                    .chain(r.paper_miou)
                    .chain(r.teacher_miou_mean)
            })
            .fold(0.0f64, f64::max)
            .max(0.1);
        let y_max = ((y_max * 10.0).ceil() / 10.0).clamp(0.1, 1.0);
        let py = |v: f64| TOP + PLOT_H - ((v.clamp(0.0, y_max) / y_max) * PLOT_H as f64).round() as usize;
        for k in 0..=5 {
            let v = y_max * k as f64 / 5.0;
            let y = py(v);
            pic.fill_rect(LEFT, y, width - LEFT - 20, 1, [225, 225, 225]);
            let label = format!("{:.0}", 100.0 * v);
            pic.text(LEFT.saturating_sub(8 + label.len() * 12), y.saturating_sub(7), &label, 2, [60, 60, 60]);
        }
        pic.fill_rect(LEFT, TOP, 2, PLOT_H, [0, 0, 0]);
        pic.fill_rect(LEFT, TOP + PLOT_H, width - LEFT - 20, 2, [0, 0, 0]);
        let (ours, paper, teacher) = (PALETTE[1], [170, 170, 170], PALETTE[4]);
        for (i, r) in self.rows.iter().enumerate() {
            let x0 = LEFT + 20 + i * SLOT;
            let bar_w = 50;
            let top = py(r.miou_mean);
            pic.fill_rect(x0, top, bar_w, TOP + PLOT_H - top, ours);
            let (lo, hi) = (py(r.miou_mean - r.miou_std), py(r.miou_mean + r.miou_std));
            pic.fill_rect(x0 + bar_w / 2 - 1, hi, 3, lo.saturating_sub(hi).max(1), [0, 0, 0]);
            pic.fill_rect(x0 + bar_w / 2 - 10, hi, 21, 2, [0, 0, 0]);
            pic.fill_rect(x0 + bar_w / 2 - 10, lo, 21, 2, [0, 0, 0]);
            for &v in &r.miou_per_seed {
                let y = py(v);
                pic.fill_rect(x0 + bar_w + 4, y.saturating_sub(2), 5, 5, [0, 0, 0]);
            }
            if let Some(t) = r.teacher_miou_mean {
                pic.fill_rect(x0 - 4, py(t), bar_w + 8, 4, teacher);
            }
            if let Some(p) = r.paper_miou {
                let top = py(p);
                pic.fill_rect(x0 + bar_w + 14, top, 40, TOP + PLOT_H - top, paper);
            }
            pic.text(x0, TOP + PLOT_H + 10, &r.variant, 2, [0, 0, 0]);
            pic.text(x0, TOP + PLOT_H + 30, &format!("{} layers", r.fpd_layers), 2, [60, 60, 60]);
            pic.text(x0, TOP + PLOT_H + 50, &format!("{:.1}", 100.0 * r.miou_mean), 2, ours);
        }
        let y = height - 34;
        let mut x = LEFT;
        for (colour, name) in [(ours, "ours (mean, std, seeds)"), (teacher, "teacher"), (paper, "paper")] {
            pic.fill_rect(x, y, 14, 14, colour);
            pic.text(x + 18, y, name, 2, [0, 0, 0]);
            x += 18 + name.len() * 12 + 24;
        }
        pic
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_parse_and_default_to_both_tables() {
        assert_eq!(Variant::parse("all:6", 3).unwrap(), Variant { mode: Distillation::All, fpd_layers: 6 });
        assert_eq!(Variant::parse("baseline", 3).unwrap().fpd_layers, 3);
        let e = Variant::parse("all:9", 3).unwrap_err().to_string();
        assert!(e.contains("`9`") && e.contains("1..=6"), "{e}");
        assert!(Variant::parse("teacher", 3).is_err());
        let rows = Variant::defaults(3);
        assert_eq!(rows.len(), 8);
        assert_eq!(rows[0].paper_miou(3), Some(52.2));
        assert_eq!(rows[4].paper_miou(3), Some(54.3));
        assert_eq!(rows.last().unwrap().paper_miou(3), Some(57.4));
        assert_eq!(Variant { mode: Distillation::Baseline, fpd_layers: 6 }.paper_miou(3), None);
        assert_eq!(Variant::list(Some("baseline, all"), 4).unwrap().len(), 2);
        assert!(Variant::list(Some(","), 4).is_err());
        assert_eq!(Variant::defaults(4).len(), 7);
    }

    #[test]
    fn mean_and_sample_std() {
        let (m, s) = mean_std(&[0.5, 0.6, 0.7]);
        assert!((m - 0.6).abs() < 1e-12 && (s - 0.1).abs() < 1e-12, "{m} {s}");
        assert_eq!(mean_std(&[0.4]), (0.4, 0.0));
    }

    fn row(variant: &str, seeds: &[f64], teacher: Option<f64>, paper: Option<f64>) -> AblationRow {
        let (m, s) = mean_std(seeds);
        AblationRow {
            variant: variant.into(),
            fpd_layers: 3,
            miou_mean: m,
            miou_std: s,
            miou_per_seed: seeds.to_vec(),
            teacher_miou_mean: teacher,
            teacher_miou_std: teacher.map(|_| 0.01),
            teacher_miou_per_seed: teacher.into_iter().collect(),
            iou_mean: vec![Some(m), None, Some(m)],
            steps: 300,
            batch_size: 2,
            student_params: 1000,
            seconds_mean: 12.0,
            paper_miou: paper,
        }
    }

    #[test]
    fn reports_hold_the_issue_schema_the_table_and_the_bars() {
        let a = Ablation {
            preset: "cpu_demo".into(),
            dataset: "test".into(),
            seeds: vec![7, 8, 9],
            val_frames: 160,
            classes: vec!["divider".into(), "ped_crossing".into(), "boundary".into()],
            rows: vec![
                row("baseline", &[0.40, 0.42, 0.44], None, Some(0.522)),
                row("all", &[0.50, 0.52, 0.54], Some(0.62), Some(0.543)),
            ],
            frozen_teacher: None,
        };
        let json: serde_json::Value = serde_json::to_value(&a).unwrap();
        let r = &json["rows"][1];
        assert_eq!(r["variant"], "all");
        assert_eq!(r["fpd_layers"], 3);
        assert!((r["miou_mean"].as_f64().unwrap() - 0.52).abs() < 1e-9);
        assert!((r["miou_std"].as_f64().unwrap() - 0.02).abs() < 1e-9);
        assert_eq!(r["miou_per_seed"].as_array().unwrap().len(), 3);
        assert!((r["teacher_miou_mean"].as_f64().unwrap() - 0.62).abs() < 1e-9);
        assert!(json["rows"][0]["teacher_miou_mean"].is_null());
        assert_eq!(r["steps"], 300);
        let md = a.markdown();
        assert!(
            md.contains("| all | 3 | 52.0 | - | 52.0 | 52.0 ± 2.0 | 50.0, 52.0, 54.0 | 62.0 ± 1.0 | 54.3 |"),
            "{md}"
        );
        assert!(md.contains("| baseline | 3 |") && md.contains("| - | 52.2 |"), "{md}");
        // all: 52.0 ± 2.0 against 42.0 ± 2.0; its teacher 62.0 ± 1.0.
        assert!(
            md.contains("- all (3 layers), student: +10.0 points (std sum 4.0): beyond the seed noise"),
            "{md}"
        );
        assert!(
            md.contains("- all (3 layers), its teacher against the baseline student: +20.0 points (std sum 3.0): beyond"),
            "{md}"
        );
        let close = Ablation {
            rows: vec![
                row("baseline", &[0.40, 0.45, 0.50], None, None),
                row("all", &[0.44, 0.46, 0.48], None, None),
            ],
            ..a.clone()
        };
        assert_eq!(
            close.against_baseline(),
            ["all (3 layers), student: +1.0 points (std sum 7.0): within the seed noise"]
        );
        // One seed: no std, so no verdict (a std sum of 0 would call any difference real).
        let single = Ablation {
            seeds: vec![7],
            rows: vec![row("baseline", &[0.40], None, None), row("all", &[0.38], Some(0.43), None)],
            ..a.clone()
        };
        assert_eq!(
            single.against_baseline(),
            [
                "all (3 layers), student: -2.0 points (one seed: no spread to judge it by)",
                "all (3 layers), its teacher against the baseline student: +3.0 points (one seed: no spread to judge it by)"
            ]
        );
        let pic = a.chart();
        let count = |c: [u8; 3]| pic.rgb.chunks(3).filter(|p| *p == c).count();
        // Two bars of ours; the taller one (all) has more pixels than baseline's.
        assert!(count(PALETTE[1]) > 2 * 50 * 100, "{}", count(PALETTE[1]));
        assert!(count([170, 170, 170]) > 2 * 40 * 100, "paper bars missing");
        assert!(count(PALETTE[4]) >= 58 * 4, "teacher tick missing");
    }
}
