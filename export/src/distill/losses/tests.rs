//! Tests of the losses against their definitions.

use burn::tensor::{Device, Int, Tensor, TensorData};

use super::*;
use crate::distill::tree_filter::test_rng::XorShift;

fn labels_tensor(values: &[i64], shape: [usize; 3], device: &Device) -> Tensor<3, Int> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

fn tensor4(values: Vec<f32>, shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_data().try_into_vec_as::<f32>().unwrap()[0]
}

fn random_labels(n: usize, classes: usize, rng: &mut XorShift) -> Vec<i64> {
    (0..n).map(|_| ((rng.next_f32() * classes as f32) as i64).min(classes as i64 - 1)).collect()
}

/// One-hot "probabilities" for predicted classes `pred` (`[B, H, W]`).
fn one_hot_probs(pred: &[i64], shape: [usize; 3], classes: usize, device: &Device) -> Tensor<4> {
    let [b, h, w] = shape;
    let n = h * w;
    let mut v = vec![0f32; b * classes * n];
    for (i, &c) in pred.iter().enumerate() {
        v[((i / n) * classes + c as usize) * n + i % n] = 1.0;
    }
    tensor4(v, [b, classes, h, w], device)
}

#[test]
fn lovasz_of_one_hot_predictions_is_one_minus_iou() {
    let device = Device::flex();
    let mut rng = XorShift::new(1);
    let (shape, classes) = ([2, 5, 6], 4);
    for trial in 0..6 {
        let n = shape.iter().product();
        let mut gt = random_labels(n, classes, &mut rng);
        let mut pred = random_labels(n, classes, &mut rng);
        if trial == 1 {
            // Class 3 present but never predicted (IoU 0); class 2 predicted but absent.
            gt.iter_mut().filter(|c| **c == 2).for_each(|c| *c = 1);
            pred.iter_mut().filter(|c| **c == 3).for_each(|c| *c = 0);
        }
        if trial == 2 {
            pred = gt.clone(); // perfect: loss 0
        }
        let labels = HostLabels::read(&labels_tensor(&gt, shape, &device), classes).unwrap();
        let got = scalar(lovasz_softmax(one_hot_probs(&pred, shape, classes, &device), &labels).unwrap());

        let mut losses = Vec::new();
        for c in 1..classes as i64 {
            let inter = gt.iter().zip(&pred).filter(|(g, p)| **g == c && **p == c).count() as f64;
            let union = gt.iter().zip(&pred).filter(|(g, p)| **g == c || **p == c).count() as f64;
            if gt.contains(&c) {
                losses.push(1.0 - inter / union);
            }
        }
        let want = losses.iter().sum::<f64>() / losses.len() as f64;
        assert!((got as f64 - want).abs() < 1e-5, "trial {trial}: {got} vs {want}");
        if trial == 2 {
            assert!(got.abs() < 1e-6);
        }
    }
}

#[test]
fn lovasz_is_zero_without_foreground() {
    let device = Device::flex();
    let labels = HostLabels::read(&labels_tensor(&[0; 12], [1, 3, 4], &device), 3).unwrap();
    let probs = softmax(tensor4(vec![0.3; 36], [1, 3, 3, 4], &device), 1);
    assert_eq!(scalar(lovasz_softmax(probs, &labels).unwrap()), 0.0);
}

#[test]
fn lovasz_softmax_gradient_matches_finite_differences() {
    let device = Device::flex().autodiff();
    let mut rng = XorShift::new(2);
    let (shape, classes) = ([1, 3, 4], 3);
    let n: usize = shape.iter().product();
    let gt = random_labels(n, classes, &mut rng);
    let labels = HostLabels::read(&labels_tensor(&gt, shape, &device), classes).unwrap();
    let logits_host: Vec<f32> = (0..classes * n).map(|_| rng.next_f32() * 4.0 - 2.0).collect();
    let dims = [1, classes, 3, 4];
    let loss_at = |v: &[f32]| {
        let t = tensor4(v.to_vec(), dims, &Device::flex());
        scalar(lovasz_softmax(softmax(t, 1), &labels).unwrap()) as f64
    };
    let logits = tensor4(logits_host.clone(), dims, &device).require_grad();
    let loss = lovasz_softmax(softmax(logits.clone(), 1), &labels).unwrap();
    let grads = loss.backward();
    let g = logits.grad(&grads).unwrap().into_data().try_into_vec_as::<f32>().unwrap();
    let step = 1e-3f32;
    let mut largest = 0f64;
    for i in 0..logits_host.len() {
        let (mut p, mut m) = (logits_host.clone(), logits_host.clone());
        p[i] += step;
        m[i] -= step;
        let fd = (loss_at(&p) - loss_at(&m)) / (2.0 * step as f64);
        largest = largest.max(fd.abs());
        assert!((fd - g[i] as f64).abs() < 2e-3, "d logit {i}: fd {fd} vs {}", g[i]);
    }
    assert!(largest > 1e-2, "gradient vanished; the check would prove nothing");
}

#[test]
fn cross_entropy_matches_its_definition() {
    let device = Device::flex();
    let mut rng = XorShift::new(3);
    let (b, k, h, w) = (2, 4, 3, 5);
    let gt = random_labels(b * h * w, k, &mut rng);
    let logits: Vec<f32> = (0..b * k * h * w).map(|_| rng.next_f32() * 6.0 - 3.0).collect();
    let labels = HostLabels::read(&labels_tensor(&gt, [b, h, w], &device), k).unwrap();
    let got = scalar(cross_entropy(tensor4(logits.clone(), [b, k, h, w], &device), &labels).unwrap());
    let n = h * w;
    let mut sum = 0f64;
    for (i, &c) in gt.iter().enumerate() {
        let at = |cls: usize| logits[((i / n) * k + cls) * n + i % n] as f64;
        let lse = (0..k).map(|cls| at(cls).exp()).sum::<f64>().ln();
        sum += lse - at(c as usize);
    }
    let want = sum / gt.len() as f64;
    assert!((got as f64 - want).abs() < 1e-5, "{got} vs {want}");
}

#[test]
fn labels_out_of_range_are_rejected() {
    let device = Device::flex();
    let err = HostLabels::read(&labels_tensor(&[0, 1, 4, 2], [1, 2, 2], &device), 4).unwrap_err();
    assert!(err.to_string().contains("class 4"), "{err}");
    let labels = HostLabels::read(&labels_tensor(&[0, 1, 3, 2], [1, 2, 2], &device), 4).unwrap();
    assert!(cross_entropy(Tensor::zeros([1, 3, 2, 2], &device), &labels).is_err());
}

#[test]
fn logit_kd_is_zero_when_equal_and_positive_otherwise() {
    let device = Device::flex();
    let mut rng = XorShift::new(4);
    let dims = [2, 4, 3, 5];
    let n = dims.iter().product();
    let a: Vec<f32> = (0..n).map(|_| rng.next_f32() * 4.0 - 2.0).collect();
    let b: Vec<f32> = (0..n).map(|_| rng.next_f32() * 4.0 - 2.0).collect();
    let same =
        scalar(logit_kd(tensor4(a.clone(), dims, &device), tensor4(a.clone(), dims, &device), 1.0).unwrap());
    assert!(same.abs() < 1e-6, "{same}");
    // A constant shift of the logits leaves the softmax unchanged.
    let shifted: Vec<f32> = a.iter().map(|v| v + 3.0).collect();
    let shift =
        scalar(logit_kd(tensor4(a.clone(), dims, &device), tensor4(shifted, dims, &device), 1.0).unwrap());
    assert!(shift.abs() < 1e-5, "{shift}");
    let differ = scalar(logit_kd(tensor4(a, dims, &device), tensor4(b, dims, &device), 1.0).unwrap());
    assert!(differ > 1e-2, "{differ}");
}

#[test]
fn logit_kd_sends_no_gradient_to_the_teacher() {
    let device = Device::flex().autodiff();
    let t = Tensor::<4>::ones([1, 3, 2, 2], &device).require_grad();
    let s = Tensor::<4>::zeros([1, 3, 2, 2], &device).require_grad();
    let s2 = s.clone()
        + Tensor::<4>::from_data(
            TensorData::new(vec![1f32, 0., 0., 0., 0., 2., 0., 0., 0., 0., 0., 3.], [1, 3, 2, 2]),
            &device,
        );
    let grads = logit_kd(t.clone(), s2, 1.0).unwrap().backward();
    assert!(t.grad(&grads).is_none());
    assert!(s.grad(&grads).is_some());
}

fn random_levels(b: usize, rng: &mut XorShift, device: &Device) -> Vec<Tensor<4>> {
    [(4, 8, 12), (6, 4, 6), (5, 2, 3)]
        .iter()
        .map(|&(c, h, w)| {
            tensor4((0..b * c * h * w).map(|_| rng.next_f32() - 0.5).collect(), [b, c, h, w], device)
        })
        .collect()
}

#[test]
fn feature_kd_is_zero_when_equal_and_positive_otherwise() {
    let device = Device::flex();
    let mut rng = XorShift::new(5);
    let b = 2;
    let teacher = random_levels(b, &mut rng, &device);
    let student = random_levels(b, &mut rng, &device);
    let low = tensor4((0..b * 3 * 8 * 12).map(|_| rng.next_f32()).collect(), [b, 3, 8, 12], &device);
    let config = FeatureKdConfig::new();
    let same = scalar(feature_kd(&teacher, &teacher, low.clone(), [4, 6], &config).unwrap());
    assert_eq!(same, 0.0);
    let differ = scalar(feature_kd(&teacher, &student, low.clone(), [4, 6], &config).unwrap());
    assert!(differ > 1e-2, "{differ}");
    assert!(feature_kd(&teacher, &student[..2], low, [4, 6], &config).is_err());
}

#[test]
fn feature_kd_gradients_reach_the_student() {
    let device = Device::flex().autodiff();
    let mut rng = XorShift::new(6);
    let b = 1;
    let teacher = random_levels(b, &mut rng, &device);
    let student: Vec<Tensor<4>> =
        random_levels(b, &mut rng, &device).into_iter().map(|t| t.require_grad()).collect();
    let low = tensor4((0..b * 3 * 8 * 12).map(|_| rng.next_f32()).collect(), [b, 3, 8, 12], &device);
    let config = FeatureKdConfig::new().with_detach_teacher(true);
    let grads = feature_kd(&teacher, &student, low, [4, 6], &config).unwrap().backward();
    for (i, s) in student.iter().enumerate() {
        let g = s.grad(&grads).unwrap().into_data().try_into_vec_as::<f32>().unwrap();
        assert!(g.iter().any(|v| v.abs() > 0.0), "level {i} got no gradient");
    }
}

#[test]
fn total_is_the_weighted_sum_and_switches_skip_terms() {
    let device = Device::flex();
    let mut rng = XorShift::new(7);
    let (b, k, h, w) = (2, 4, 8, 12);
    let gt = random_labels(b * h * w, k, &mut rng);
    let labels = labels_tensor(&gt, [b, h, w], &device);
    let branch = |rng: &mut XorShift| BranchOutput {
        logits: tensor4(
            (0..b * k * h * w).map(|_| rng.next_f32() * 2.0 - 1.0).collect(),
            [b, k, h, w],
            &device,
        ),
        levels: random_levels(b, rng, &device),
    };
    let (student, teacher) = (branch(&mut rng), branch(&mut rng));
    let low = tensor4((0..b * 3 * h * w).map(|_| rng.next_f32()).collect(), [b, 3, h, w], &device);

    let loss = DistillLossConfig::new(k).init();
    let terms = loss.forward(&student, Some(&teacher), &labels, Some(low.clone()), [4, 6]).unwrap();
    let parts = [
        scalar(terms.student_seg.clone()),
        scalar(terms.teacher_seg.clone().unwrap()),
        scalar(terms.feature_kd.clone().unwrap()),
        scalar(terms.logit_kd.clone().unwrap()),
    ];
    let want = parts[0] + parts[1] + 0.4 * parts[2] + 1.5 * parts[3];
    let total = scalar(terms.total);
    assert!((total - want).abs() < 1e-4 * want.abs().max(1.0), "{total} vs {want}");
    assert!(parts.iter().all(|&p| p > 0.0));

    let baseline = DistillLossConfig::new(k).with_feature_kd_weight(0.0).with_logit_kd_weight(0.0).init();
    let terms = baseline.forward(&student, Some(&teacher), &labels, None, [4, 6]).unwrap();
    assert!(terms.feature_kd.is_none() && terms.logit_kd.is_none());
    let total = scalar(terms.total);
    assert!((total - (parts[0] + parts[1])).abs() < 1e-4);

    let student_only = loss.forward(&student, None, &labels, None, [4, 6]).unwrap();
    assert!((scalar(student_only.total) - parts[0]).abs() < 1e-6);
    assert!(loss.forward(&student, Some(&teacher), &labels, None, [4, 6]).is_err());
}
