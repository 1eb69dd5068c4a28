//! End to end: the untrained `cpu_small` student exported in FP32 and quantized to INT8 by the
//! project's own QDQ pass (`lidar2map_export::onnx::int8`), calibrated on real and synthetic
//! clouds through the SDK's pillarization; checked with `onnx.checker`, loaded by the SDK's
//! engine, compared with FP32 and with ONNX Runtime's own Python quantizer on the same
//! calibration frames; and malformed INT8 files refused with the node and the defect named.
//!
//! Needs the Python venv of `scripts/provision-ort.sh`; fails, rather than skips, without it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use lidar2map::engine::Engine;
use lidar2map::model_meta::Precision;
use lidar2map::pillars::{pillarize, Pillars};
use lidar2map::points::Point;
use lidar2map::{ErrorCode, GridSpec};
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::int8::{CalibrationFrame, Int8Options};
use lidar2map_export::onnx::verify::{self, NpyArray, NpyData};
use lidar2map_export::onnx::{calibration_digest, export_int8, export_untrained, ExportedModels};
use lidar2map_tests::{nuscenes_points_in_ego, repo_root, synthetic_points_in_ego};
use onnx_ir::{Message, ModelProto};

/// `points` turned by `yaw_rad` about the ego origin.
fn turned(points: &[Point], yaw_rad: f32) -> Vec<Point> {
    let (s, c) = yaw_rad.sin_cos();
    points.iter().map(|p| Point { x_m: c * p.x_m - s * p.y_m, y_m: s * p.x_m + c * p.y_m, ..*p }).collect()
}

struct Fixture {
    dir: tempfile::TempDir,
    models: ExportedModels,
    int8: PathBuf,
    calibration: Vec<Pillars>,
    evaluation: Vec<Pillars>,
}

impl Fixture {
    fn frames(pillars: &[Pillars]) -> Vec<CalibrationFrame<'_>> {
        pillars
            .iter()
            .map(|p| CalibrationFrame { point_features: &p.features, cell_index: &p.cell_index })
            .collect()
    }
}

static FIXTURE: OnceLock<Fixture> = OnceLock::new();

/// Calibration: the synthetic keyframe and the nuScenes sweep at four headings. Evaluation:
/// the nuScenes sweep as recorded and the synthetic keyframe turned by a heading not seen.
fn fixture() -> &'static Fixture {
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let config = StudentConfig::cpu_small();
        let models = export_untrained(&config, 21, dir.path()).unwrap();
        let grid: GridSpec = config.grid;
        let (real, synthetic) = (nuscenes_points_in_ego(), synthetic_points_in_ego(dir.path()));
        let pillars = |points: &[Point]| pillarize(points, &grid).unwrap();
        let calibration: Vec<Pillars> = [0.5f32, 1.6, 2.7, 4.0]
            .iter()
            .map(|&yaw| pillars(&turned(&real, yaw)))
            .chain([pillars(&synthetic)])
            .collect();
        let evaluation = vec![pillars(&real), pillars(&turned(&synthetic, 0.9))];
        let (int8, report) = export_int8(
            &models.fp32,
            &Fixture::frames(&calibration),
            "onnx_int8 test clouds",
            &Int8Options::default(),
            dir.path(),
        )
        .unwrap();
        println!("{report:?}");
        Fixture { dir, models, int8, calibration, evaluation }
    })
}

fn engine(path: &Path) -> lidar2map::Result<Engine> {
    Engine::builder(path).with_threads(2).commit()
}

#[test]
fn the_int8_file_passes_the_checker_and_loads_with_its_calibration() {
    let f = fixture();
    let python = verify::python().unwrap_or_else(|e| panic!("{e}"));
    let description = verify::check_model(&python, &f.int8).unwrap();
    assert_eq!(description["metadata"]["lidar2map.precision"], "int8");
    for io in ["inputs", "outputs"] {
        let types: Vec<&str> =
            description[io].as_array().unwrap().iter().map(|v| v["elem_type"].as_str().unwrap()).collect();
        assert!(types.contains(&"FLOAT") && !types.contains(&"FLOAT16"), "{io}: {types:?}");
    }
    let e = engine(&f.int8).unwrap();
    assert_eq!(e.meta().precision, Precision::Int8);
    let calibration = e.meta().calibration.clone().unwrap();
    assert_eq!(calibration.frames, 5);
    assert_eq!(calibration.method, "percentile-99.99");
    assert_eq!(calibration.digest, calibration_digest(&Fixture::frames(&f.calibration)));
    // The same inputs give the same bytes.
    let again = tempfile::tempdir().unwrap();
    let (path, _) = export_int8(
        &f.models.fp32,
        &Fixture::frames(&f.calibration),
        "onnx_int8 test clouds",
        &Int8Options::default(),
        again.path(),
    )
    .unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), std::fs::read(&f.int8).unwrap());
    // The file is a fraction of the FP32 one (int8 weights).
    let size = |p: &Path| std::fs::metadata(p).unwrap().len();
    assert!(size(&f.int8) * 2 < size(&f.models.fp32), "{} vs {}", size(&f.int8), size(&f.models.fp32));
}

#[test]
fn int8_follows_fp32_and_is_no_worse_than_onnx_runtimes_quantizer() {
    let f = fixture();
    let (fp32, int8) = (engine(&f.models.fp32).unwrap(), engine(&f.int8).unwrap());
    let classes = fp32.meta().classes.len();
    for p in &f.evaluation {
        let a = fp32.run_model_inputs(&p.features, &p.cell_index).unwrap();
        let b = int8.run_model_inputs(&p.features, &p.cell_index).unwrap();
        let cells = a.len() / classes;
        let argmax =
            |v: &[f32], c: usize| (0..classes).max_by(|&i, &j| v[i * cells + c].total_cmp(&v[j * cells + c]));
        let same = (0..cells).filter(|&c| argmax(&a, c) == argmax(&b, c)).count();
        println!("label agreement {:.4}", same as f64 / cells as f64);
        assert!(same as f64 >= 0.97 * cells as f64, "{same} of {cells} labels agree");
        assert!(a != b, "the INT8 model computes exactly the FP32 logits: nothing was quantized");
    }

    // ONNX Runtime's own quantizer, same configuration and calibration frames.
    let write_frames = |name: &str, pillars: &[Pillars]| -> PathBuf {
        let dir = f.dir.path().join(name);
        std::fs::create_dir_all(&dir).unwrap();
        for (i, p) in pillars.iter().enumerate() {
            let n = p.num_points();
            let features = NpyArray { shape: vec![n, 15], data: NpyData::F32(p.features.clone()) };
            features.write(&dir.join(format!("{i:03}.point_features.npy"))).unwrap();
            let index = NpyArray { shape: vec![n, 1], data: NpyData::I64(p.cell_index.clone()) };
            index.write(&dir.join(format!("{i:03}.point_cell_index.npy"))).unwrap();
        }
        dir
    };
    let (calibration, evaluation) =
        (write_frames("calibration", &f.calibration), write_frames("evaluation", &f.evaluation));
    let python = verify::python().unwrap_or_else(|e| panic!("{e}"));
    let out = Command::new(&python)
        .arg(repo_root().join("tests/python/quantize_reference.py"))
        .arg(&f.models.fp32)
        .arg(&f.int8)
        .args(["--calibration".as_ref(), calibration.as_os_str(), "--eval".as_ref(), evaluation.as_os_str()])
        // ONNX Runtime's default calibration; its percentile calibrator cannot histogram the
        // per-point tensors, whose length changes from frame to frame.
        .args(["--method", "minmax"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    println!("{stdout}");
    let result: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let ours = result["ours"]["rel_rms"].as_f64().unwrap();
    let reference = result["reference"]["rel_rms"].as_f64().unwrap();
    assert!(result["reference_nodes"]["QuantizeLinear"].as_u64().unwrap() > 0, "{result}");
    assert!(
        ours <= 1.5 * reference + 0.01,
        "ours {ours} vs ONNX Runtime's quantizer {reference} (relative RMS)"
    );
    let agreement = result["ours"]["agreement"].as_f64().unwrap();
    assert!(agreement >= result["reference"]["agreement"].as_f64().unwrap() - 0.02, "{result}");
}

/// The INT8 model with `edit` applied, written beside the fixture as `name`.
fn edited(name: &str, edit: impl FnOnce(&mut ModelProto)) -> PathBuf {
    let f = fixture();
    let mut model = ModelProto::parse_from_bytes(&std::fs::read(&f.int8).unwrap()).unwrap();
    edit(&mut model);
    let path = f.dir.path().join(name);
    std::fs::write(&path, model.write_to_bytes().unwrap()).unwrap();
    path
}

fn set_prop(model: &mut ModelProto, key: &str, value: Option<&str>) {
    model.metadata_props.retain(|p| p.key != key);
    if let Some(v) = value {
        model.metadata_props.push(Default::default());
        let entry = model.metadata_props.last_mut().unwrap();
        entry.key = key.into();
        entry.value = v.into();
    }
}

#[test]
fn malformed_int8_models_are_refused_with_the_defect_named() {
    let f = fixture();
    let first_scale = |m: &ModelProto| {
        let g = m.graph.as_ref().unwrap();
        let q = g.node.iter().find(|n| n.op_type == "QuantizeLinear").unwrap();
        (q.name.clone(), q.input[1].clone())
    };
    let refused = |path: &Path| {
        let e = engine(path).unwrap_err();
        assert_eq!(e.code(), ErrorCode::ModelMismatch, "{e}");
        e.to_string()
    };
    // A zero scale, a NaN scale.
    for (value, shown) in [(0f32, "found 0 at element 0"), (f32::NAN, "found NaN")] {
        let mut node = String::new();
        let path = edited("bad_scale.onnx", |m| {
            let (n, scale) = first_scale(m);
            node = n;
            let g = m.graph.as_mut().unwrap();
            let t = g.initializer.iter_mut().find(|t| t.name == scale).unwrap();
            t.raw_data = value.to_le_bytes().to_vec().into();
        });
        let e = refused(&path);
        assert!(e.contains(&node) && e.contains(shown) && e.contains("finite values > 0"), "{e}");
    }
    // An absent scale initializer.
    let mut scale_name = String::new();
    let path = edited("no_scale.onnx", |m| {
        let (_, scale) = first_scale(m);
        scale_name = scale.clone();
        m.graph.as_mut().unwrap().initializer.retain(|t| t.name != scale);
    });
    let e = refused(&path);
    assert!(e.contains(&scale_name) && e.contains("no initializer of that name"), "{e}");
    // INT8 metadata without its calibration.
    let path = edited("no_calibration.onnx", |m| set_prop(m, "lidar2map.calibration", None));
    let e = refused(&path);
    assert!(e.contains("lidar2map.calibration") && e.contains("--int8"), "{e}");
    // A QDQ graph that says it is FP32.
    let path = edited("says_fp32.onnx", |m| {
        set_prop(m, "lidar2map.precision", Some("fp32"));
        set_prop(m, "lidar2map.calibration", None);
    });
    let e = refused(&path);
    assert!(e.contains("precision = fp32") && e.contains("expected none"), "{e}");
    // An FP32 graph that says it is INT8.
    let calibration = engine(&f.int8).unwrap().meta().calibration.clone().unwrap();
    let mut fp32 = ModelProto::parse_from_bytes(&std::fs::read(&f.models.fp32).unwrap()).unwrap();
    set_prop(&mut fp32, "lidar2map.precision", Some("int8"));
    set_prop(&mut fp32, "lidar2map.calibration", Some(&serde_json::to_string(&calibration).unwrap()));
    let path = f.dir.path().join("says_int8.onnx");
    std::fs::write(&path, fp32.write_to_bytes().unwrap()).unwrap();
    let e = refused(&path);
    assert!(e.contains("precision = int8") && e.contains("at least one of each"), "{e}");
    // Exporting INT8 from something that is not an FP32 student is refused too.
    let e =
        export_int8(&f.int8, &Fixture::frames(&f.calibration), "x", &Int8Options::default(), f.dir.path())
            .unwrap_err()
            .to_string();
    assert!(e.contains("expected fp32, found int8"), "{e}");
    let e =
        export_int8(&f.models.fp32, &[], "x", &Int8Options::default(), f.dir.path()).unwrap_err().to_string();
    assert!(e.contains("no calibration frames"), "{e}");
}
