//! The C ABI exercised by real C and C++ programs (tests/c, tests/cpp), compiled by the system
//! compilers with `-Wall -Wextra -Werror -pedantic`, linked against the shared and the static
//! library, run on the real nuScenes sample with a model from the real exporter, and compared
//! with the Rust SDK on the same input (local maps, and global maps fused from them).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use lidar2map::engine::Engine;
use lidar2map::global_map::{GlobalMap, GlobalMapConfig, LoadOptions, UNOBSERVED_LABEL};
use lidar2map::points::Point;
use lidar2map::pose::Pose;
use lidar2map::sweeps::{accumulate_sweeps, Sweep};
use lidar2map_export::model::{StudentConfig, StudentWidths};
use lidar2map_export::onnx::int8::{CalibrationFrame, Int8Options};
use lidar2map_export::onnx::{export_int8, export_untrained};
use lidar2map_tests::{repo_root, shared_dir};

const WARNINGS: [&str; 4] = ["-Wall", "-Wextra", "-Werror", "-pedantic"];
/// System libraries a Rust static library needs on Linux.
const STATIC_SYSTEM_LIBS: [&str; 3] = ["-lpthread", "-ldl", "-lm"];

/// `target/release`, found from this test binary (`target/release/deps/c_abi-*`).
fn release_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(Path::parent).unwrap().to_path_buf()
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH`, else the one provisioned into target/release.
fn ort_library() -> PathBuf {
    let path = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| release_dir().join("libonnxruntime.so.1.31.1"));
    assert!(
        path.is_file(),
        "ONNX Runtime library {} not found: run scripts/provision-ort.sh",
        path.display()
    );
    path
}

/// The nuScenes LIDAR_TOP sweep and its lidar2ego extrinsic (row-major 4x4).
fn nuscenes_sample() -> (PathBuf, [[f64; 4]; 4]) {
    let dir = shared_dir().join("data/nuscenes-sample");
    let bin = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_string_lossy().contains("LIDAR_TOP") && p.to_string_lossy().ends_with(".pcd.bin"))
        .expect("nuScenes LIDAR_TOP sample");
    // Python's json wrote bare `NaN`s (box velocities), which strict JSON lacks.
    let text = std::fs::read_to_string(dir.join("info.json")).unwrap().replace("NaN", "null");
    let info: serde_json::Value = serde_json::from_str(&text).unwrap();
    let m = &info["data_list"][0]["lidar_points"]["lidar2ego"];
    let mut out = [[0f64; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[r][c].as_f64().unwrap();
        }
    }
    (bin, out)
}

/// Runs a command, printing its output; panics with the output when it fails.
fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("$ {cmd:?}\n{text}");
    assert!(out.status.success(), "{cmd:?} failed ({}):\n{text}", out.status);
    out
}

/// Everything the tests share: the model, the inputs, the built libraries and programs, and the
/// Rust SDK's result.
struct Fixture {
    dir: tempfile::TempDir,
    model: PathBuf,
    ort: PathBuf,
    points: PathBuf,
    matrix: PathBuf,
    not_onnx: PathBuf,
    missing: PathBuf,
    /// The Rust SDK's labels for the sample.
    rust_labels: Vec<u8>,
    /// The Rust SDK's labels for the two-sweep frame of tests/c/infer.c.
    rust_sweep_labels: Vec<u8>,
}

impl Fixture {
    fn exe(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
}

static FIXTURE: OnceLock<Fixture> = OnceLock::new();

fn fixture() -> &'static Fixture {
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let models = export_untrained(&StudentConfig::cpu_small(), 7, dir.path()).unwrap();
        let ort = ort_library();
        let (points, ego_from_sensor) = nuscenes_sample();
        let matrix = dir.path().join("ego_from_sensor.txt");
        let text: Vec<String> = ego_from_sensor.iter().flatten().map(|v| format!("{v:.17e}")).collect();
        std::fs::write(&matrix, text.join(" ")).unwrap();
        let not_onnx = dir.path().join("not-a-model.onnx");
        std::fs::write(&not_onnx, b"lidar2map: this file is text, not an ONNX protobuf\n").unwrap();
        let missing = dir.path().join("no-such-model.onnx");

        // The Rust SDK on the same input: nuScenes reader, lidar2ego, 2 threads.
        let engine =
            Engine::builder(&models.fp32).with_threads(2).with_runtime_library(&ort).commit().unwrap();
        let (map, _) = engine.infer_points(&sample_points_in_ego()).unwrap();
        let rust_labels = map.labels().to_vec();
        let rust_sweep_labels = sweep_labels(&engine, &ego_from_sensor);

        build_libraries();
        let f = Fixture {
            dir,
            model: models.fp32,
            ort,
            points,
            matrix,
            not_onnx,
            missing,
            rust_labels,
            rust_sweep_labels,
        };
        compile_programs(&f);
        f
    })
}

/// The sample's points through the SDK's nuScenes reader, moved into the ego frame by lidar2ego.
fn sample_points_in_ego() -> Vec<Point> {
    let (path, ego_from_sensor) = nuscenes_sample();
    let pose = Pose::from_matrix_row_major(&ego_from_sensor).unwrap();
    lidar2map::points::read_nuscenes_bin(&path)
        .unwrap()
        .points
        .into_iter()
        .map(|p| {
            let [x_m, y_m, z_m] =
                pose.transform_point([p.x_m as f64, p.y_m as f64, p.z_m as f64]).map(|v| v as f32);
            Point { x_m, y_m, z_m, ..p }
        })
        .collect()
}

/// The two-sweep frame of tests/c/infer.c through the SDK: the sample as keyframe at t = 10 s
/// (world origin) and again 50 ms earlier with the vehicle 1 m back.
fn sweep_labels(engine: &Engine, ego_from_sensor: &[[f64; 4]; 4]) -> Vec<u8> {
    let (path, _) = nuscenes_sample();
    let points = lidar2map::points::read_nuscenes_bin(&path).unwrap().points;
    let ego_from_sensor = Pose::from_matrix_row_major(ego_from_sensor).unwrap();
    let sweeps: Vec<Sweep<'_>> = (0..2)
        .map(|s| Sweep {
            points_in_sensor: &points,
            ego_from_sensor,
            world_from_ego: Pose::from_translation_quaternion([-(s as f64), 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
                .unwrap(),
            timestamp_s: 10.0 - 0.05 * s as f64,
        })
        .collect();
    let accumulated = accumulate_sweeps(&sweeps, &engine.meta().sweeps).unwrap();
    engine.infer_points(&accumulated.points_in_ego).unwrap().0.labels().to_vec()
}

/// Builds liblidar2map_c.so and liblidar2map_c.a into target/release and writes
/// target/release/lidar2map.pc from ffi/lidar2map.pc.in.
fn build_libraries() {
    let release = release_dir();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    run(Command::new(cargo)
        .current_dir(repo_root())
        .env("CARGO_TARGET_DIR", release.parent().unwrap())
        .args(["build", "--release", "--locked", "-p", "lidar2map-ffi"]));
    for lib in ["liblidar2map_c.so", "liblidar2map_c.a"] {
        assert!(release.join(lib).is_file(), "{} missing", release.join(lib).display());
    }
    let template = std::fs::read_to_string(repo_root().join("ffi/lidar2map.pc.in")).unwrap();
    let pc = template
        .replace("@PREFIX@", &repo_root().canonicalize().unwrap().display().to_string())
        .replace("@LIBDIR@", &release.canonicalize().unwrap().display().to_string())
        .replace("@INCLUDEDIR@", &repo_root().join("include").canonicalize().unwrap().display().to_string())
        .replace("@VERSION@", env!("CARGO_PKG_VERSION"))
        .replace("@NATIVE_STATIC_LIBS@", &STATIC_SYSTEM_LIBS.join(" "));
    std::fs::write(release.join("lidar2map.pc"), pc).unwrap();
}

/// `pkg-config` with target/release on its search path.
fn pkg_config(args: &[&str]) -> Vec<String> {
    let out =
        run(Command::new("pkg-config").env("PKG_CONFIG_PATH", release_dir()).args(args).arg("lidar2map"));
    String::from_utf8(out.stdout).unwrap().split_whitespace().map(String::from).collect()
}

/// Compiles every program twice: against the shared library (flags from pkg-config) and the
/// static one.
fn compile_programs(f: &Fixture) {
    let include = repo_root().join("include");
    let shared_flags: Vec<String> = [pkg_config(&["--cflags"]), pkg_config(&["--libs"])].concat();
    let static_lib = release_dir().join("liblidar2map_c.a");
    let programs = [
        ("infer", "tests/c/infer.c", "cc", "-std=c11"),
        ("misuse", "tests/c/misuse.c", "cc", "-std=c11"),
        ("threads", "tests/c/threads.c", "cc", "-std=c11"),
        ("global_map", "tests/c/global_map.c", "cc", "-std=c11"),
        ("infer_cpp", "tests/cpp/infer.cpp", "c++", "-std=c++17"),
    ];
    for (name, source, compiler, std) in programs {
        let source = repo_root().join(source);
        run(Command::new(compiler)
            .arg(std)
            .args(WARNINGS)
            .arg(&source)
            .args(&shared_flags)
            .args(["-lpthread", "-lm"])
            .arg("-o")
            .arg(f.exe(&format!("{name}_shared"))));
        run(Command::new(compiler)
            .arg(std)
            .args(WARNINGS)
            .arg("-I")
            .arg(&include)
            .arg(&source)
            .arg(&static_lib)
            .args(STATIC_SYSTEM_LIBS)
            .arg("-o")
            .arg(f.exe(&format!("{name}_static"))));
    }
}

/// The static build must not need the shared library at run time.
fn assert_not_linked_to_the_shared_library(exe: &Path) {
    let out = run(Command::new("ldd").arg(exe));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!text.contains("liblidar2map_c"), "{} links liblidar2map_c.so:\n{text}", exe.display());
}

#[test]
fn c_and_cpp_programs_produce_the_rust_sdks_labels() {
    let f = fixture();
    for variant in ["shared", "static"] {
        for program in ["infer", "infer_cpp"] {
            let exe = f.exe(&format!("{program}_{variant}"));
            if variant == "static" {
                assert_not_linked_to_the_shared_library(&exe);
            }
            let labels_path = f.dir.path().join(format!("labels_{program}_{variant}.bin"));
            let mut cmd = Command::new(&exe);
            cmd.arg(&f.model).arg(&f.ort).arg(&f.points).arg(&f.matrix).arg(&labels_path);
            if program == "infer_cpp" {
                cmd.arg(&f.missing);
            }
            run(&mut cmd);
            let labels = std::fs::read(&labels_path).unwrap();
            assert_eq!(labels.len(), f.rust_labels.len(), "{program} {variant}: label count");
            let differing = labels.iter().zip(&f.rust_labels).filter(|(a, b)| a != b).count();
            assert_eq!(differing, 0, "{program} {variant}: {differing} labels differ from the Rust SDK's");
            if program == "infer" {
                let sweeps = std::fs::read(labels_path.with_extension("bin.sweeps")).unwrap();
                assert!(
                    sweeps == f.rust_sweep_labels,
                    "{variant}: two-sweep labels differ from the Rust SDK's"
                );
            }
        }
    }
    // The map is not trivially uniform: the comparison means something.
    let mut histogram = [0usize; 256];
    f.rust_labels.iter().for_each(|l| histogram[*l as usize] += 1);
    println!("label histogram: {:?}", &histogram[..4]);
    assert!(histogram.iter().filter(|n| **n > 0).count() >= 2, "{:?}", &histogram[..4]);
}

/// The fixture's model quantized to INT8 by the exporter, calibrated on the sample's points
/// at four headings.
fn int8_model(f: &Fixture) -> PathBuf {
    let grid = Engine::builder(&f.model).with_runtime_library(&f.ort).commit().unwrap().meta().grid;
    let points = sample_points_in_ego();
    let pillars: Vec<_> = [0.0f32, 1.5, 3.0, 4.5]
        .iter()
        .map(|yaw| {
            let (s, c) = yaw.sin_cos();
            let turned: Vec<Point> = points
                .iter()
                .map(|p| Point { x_m: c * p.x_m - s * p.y_m, y_m: s * p.x_m + c * p.y_m, ..*p })
                .collect();
            lidar2map::pillars::pillarize(&turned, &grid).unwrap()
        })
        .collect();
    let frames: Vec<CalibrationFrame<'_>> = pillars
        .iter()
        .map(|p| CalibrationFrame { point_features: &p.features, cell_index: &p.cell_index })
        .collect();
    let dir = f.dir.path().join("int8");
    export_int8(&f.model, &frames, "c_abi test", &Int8Options::default(), &dir).unwrap().0
}

#[test]
fn c_and_cpp_programs_run_an_int8_model() {
    let f = fixture();
    let model = int8_model(f);
    let engine = Engine::builder(&model).with_threads(2).with_runtime_library(&f.ort).commit().unwrap();
    let (map, _) = engine.infer_points(&sample_points_in_ego()).unwrap();
    for program in ["infer", "infer_cpp"] {
        let labels_path = f.dir.path().join(format!("labels_{program}_int8.bin"));
        let mut cmd = Command::new(f.exe(&format!("{program}_shared")));
        cmd.arg(&model).arg(&f.ort).arg(&f.points).arg(&f.matrix).arg(&labels_path);
        if program == "infer_cpp" {
            cmd.arg(&f.missing);
        }
        let out = run(&mut cmd);
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("precision int8"),
            "{program}: precision not reported"
        );
        let labels = std::fs::read(&labels_path).unwrap();
        let differing = labels.iter().zip(map.labels()).filter(|(a, b)| a != b).count();
        assert_eq!(labels.len(), map.labels().len(), "{program}: label count");
        assert_eq!(differing, 0, "{program}: {differing} INT8 labels differ from the Rust SDK's");
    }
}

#[test]
fn misuse_from_c_gives_a_status_and_a_message_each() {
    let f = fixture();
    for variant in ["shared", "static"] {
        let workdir = tempfile::tempdir().unwrap();
        let out = run(Command::new(f.exe(&format!("misuse_{variant}")))
            .arg(&f.model)
            .arg(&f.ort)
            .arg(&f.points)
            .arg(&f.not_onnx)
            .arg(&f.missing)
            .arg(workdir.path()));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("0 failure(s)") && !text.contains("FAIL"), "{text}");
        assert!(text.lines().filter(|l| l.starts_with("ok ")).count() >= 130, "{text}");
        // Every global-map function was called wrong, and each said so by name.
        for function in [
            "l2m_global_map_create",
            "l2m_global_map_integrate",
            "l2m_global_map_info",
            "l2m_global_map_class_name",
            "l2m_global_map_cell_at",
            "l2m_global_map_label_at",
            "l2m_global_map_save",
            "l2m_global_map_load",
            "l2m_global_map_write_png",
        ] {
            assert!(
                text.lines().any(|l| l.starts_with("ok ") && l.contains(&format!("{function}: argument `"))),
                "{function}: no NULL-pointer check in:\n{text}"
            );
        }
        // The corrupted tile was named in the strict load's message.
        let tile = text.lines().find_map(|l| l.trim().strip_prefix("corrupted ")).expect("a corrupted tile");
        assert!(
            text.lines().any(|l| l.contains("-> L2M_ERR_MAP_STORE") && l.contains(tile)),
            "no L2M_ERR_MAP_STORE naming {tile}:\n{text}"
        );
    }
}

/// One query of tests/c/global_map.c: a world point and what the C library said about it.
#[derive(Debug)]
struct Query {
    x_m: f64,
    y_m: f64,
    label: u8,
    observations: u16,
    probabilities: Vec<f32>,
}

/// What tests/c/global_map.c printed: its resolution and poses, its queries, its label checks
/// per class.
#[derive(Debug)]
struct GlobalMapRun {
    resolution_m: f64,
    poses: Vec<Pose>,
    queries: Vec<Query>,
    label_checks_per_class: Vec<usize>,
}

fn parse_global_map_run(text: &str) -> GlobalMapRun {
    let numbers = |rest: &str| -> Vec<f64> { rest.split_whitespace().map(|v| v.parse().unwrap()).collect() };
    let mut run = GlobalMapRun {
        resolution_m: f64::NAN,
        poses: Vec::new(),
        queries: Vec::new(),
        label_checks_per_class: Vec::new(),
    };
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("global map resolution ") {
            run.resolution_m = rest.split_whitespace().next().unwrap().parse().unwrap();
        } else if let Some(rest) = line.strip_prefix("pose ") {
            let v = numbers(&rest[2..]);
            run.poses.push(
                Pose::from_translation_quaternion([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]]).unwrap(),
            );
        } else if let Some(rest) = line.strip_prefix("query ") {
            let w: Vec<&str> = rest.split_whitespace().collect();
            assert_eq!((w[2], w[4]), ("label", "obs"), "{line}");
            run.queries.push(Query {
                x_m: w[0].parse().unwrap(),
                y_m: w[1].parse().unwrap(),
                label: w[3].parse().unwrap(),
                observations: w[5].parse().unwrap(),
                probabilities: w[6..].iter().map(|v| v.parse().unwrap()).collect(),
            });
        } else if let Some((_, counts)) =
            line.split_once("label checks: ").and_then(|(_, r)| r.split_once(": "))
        {
            run.label_checks_per_class = counts.split_whitespace().map(|v| v.parse().unwrap()).collect();
        }
    }
    run
}

/// Rebuilds, with the Rust SDK, the global map tests/c/global_map.c built with `model` (same
/// local map, the poses it printed) and checks every query it printed, the map directory it
/// saved (loaded by the SDK) and its picture (the SDK's size). Returns the label checks per class.
///
/// `tolerance`: 0 for bit-equal probabilities. Under valgrind ONNX Runtime sees other CPU
/// features and picks other kernels, so probabilities differ in the last digits (and f16
/// storage rounds that up to ~1e-3); a label may then differ only between near-equal classes.
fn check_global_map_run(model: &Path, ort: &Path, text: &str, workdir: &Path, tolerance: f32) -> Vec<usize> {
    let run = parse_global_map_run(text);
    assert_eq!(run.poses.len(), 2, "{text}");
    assert!(run.queries.len() >= 30, "{} queries", run.queries.len());
    let engine = Engine::builder(model).with_threads(2).with_runtime_library(ort).commit().unwrap();
    let (local, _) = engine.infer_points(&sample_points_in_ego()).unwrap();
    assert_eq!(run.resolution_m, local.resolution_m() as f64, "the local map's resolution");
    let mut map =
        GlobalMap::new(GlobalMapConfig::new(engine.meta().classes.clone(), run.resolution_m)).unwrap();
    for pose in &run.poses {
        map.integrate((&local).into(), pose).unwrap();
    }
    let mut by_observations = [0usize; 3];
    for q in &run.queries {
        let cell = map.cell_at(q.x_m, q.y_m).unwrap();
        let label = cell.label().unwrap_or(UNOBSERVED_LABEL);
        assert_eq!(cell.observations, q.observations, "observations at {q:?}");
        if tolerance == 0.0 {
            assert_eq!(label, q.label, "label at {q:?}");
            assert_eq!(cell.probabilities, q.probabilities, "probabilities at {q:?}");
        } else {
            let close =
                cell.probabilities.iter().zip(&q.probabilities).all(|(a, b)| (a - b).abs() <= tolerance);
            assert!(
                close && cell.probabilities.len() == q.probabilities.len(),
                "{:?} at {q:?}",
                cell.probabilities
            );
            let p = |l: u8| cell.probabilities[l as usize];
            assert!(
                label == q.label || (p(label) - p(q.label)).abs() <= 2.0 * tolerance,
                "label {label} at {q:?}"
            );
        }
        by_observations[(q.observations as usize).min(2)] += 1;
    }
    println!(
        "{} C queries equal to the SDK's (0, 1, 2 observations: {by_observations:?})",
        run.queries.len()
    );
    assert!(by_observations.iter().all(|n| *n > 0), "{by_observations:?}");

    let loaded =
        GlobalMap::load(&workdir.join("map"), LoadOptions { strict: true, ..Default::default() }).unwrap();
    assert!(loaded.problems.is_empty(), "{:?}", loaded.problems);
    assert_eq!(loaded.map.tile_keys(), map.tile_keys());
    assert_eq!(loaded.map.trajectory().len(), 2);
    for q in &run.queries {
        assert_eq!(loaded.map.cell_at(q.x_m, q.y_m).unwrap(), map.cell_at(q.x_m, q.y_m).unwrap(), "{q:?}");
    }

    let png = std::fs::read(workdir.join("map.png")).unwrap();
    assert!(png.len() > 24 && png.starts_with(b"\x89PNG\r\n\x1a\n") && &png[12..16] == b"IHDR");
    let size = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    let info = map.render_png(&workdir.join("sdk.png")).unwrap();
    assert_eq!((size(&png[16..20]), size(&png[20..24])), (info.width_px, info.height_px), "picture size");
    run.label_checks_per_class
}

#[test]
fn a_global_map_from_c_equals_the_rust_sdks() {
    let f = fixture();
    for variant in ["shared", "static"] {
        let workdir = tempfile::tempdir().unwrap();
        let out = run(Command::new(f.exe(&format!("global_map_{variant}")))
            .arg(&f.model)
            .arg(&f.ort)
            .arg(&f.points)
            .arg(&f.matrix)
            .arg(workdir.path()));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains(" 0 failure(s)") && !text.contains("FAIL"), "{text}");
        let per_class = check_global_map_run(&f.model, &f.ort, &text, workdir.path(), 0.0);
        // Label checks against the local map ran, for more than one class.
        assert!(per_class.iter().sum::<usize>() >= 8, "{per_class:?}");
        assert!(per_class.iter().filter(|n| **n > 0).count() >= 2, "{per_class:?}");
    }
}

#[test]
fn two_threads_on_one_engine_equal_one_thread() {
    let f = fixture();
    for variant in ["shared", "static"] {
        let out = run(Command::new(f.exe(&format!("threads_{variant}")))
            .arg(&f.model)
            .arg(&f.ort)
            .arg(&f.points)
            .arg(&f.matrix));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("0 failure(s)"), "{text}");
    }
}

/// A real exported model small enough for valgrind (ONNX Runtime runs some 50x slower there):
/// the map setting's extent at 1.2 m (25 x 50 cells), width 8, a 2-layer BEV-FPD.
fn tiny_config() -> StudentConfig {
    let grid = lidar2map::GridSpec { resolution_m: 1.2, ..lidar2map::GridSpec::MAP_SETTING };
    let widths = StudentWidths {
        point: 8,
        blocks: [8, 8, 8],
        neck: [8, 8],
        fpd_stem: 8,
        fpd_stages: [8; 6],
        fpd_head: [8, 8],
    };
    StudentConfig::new(grid, lidar2map::model_meta::map_classes(), 2, widths)
}

/// Runs `exe args` under valgrind's memcheck (ONNX Runtime's suppressions only) and checks it
/// exits 0 with no errors, no invalid reads or writes and 0 bytes definitely lost; returns the
/// program's stdout.
fn run_under_valgrind(valgrind: &Path, exe: &Path, args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(valgrind)
        .args([
            "--error-exitcode=1",
            "--leak-check=full",
            "--errors-for-leak-kinds=definite",
            "--show-leak-kinds=definite",
        ])
        .arg(format!("--suppressions={}", repo_root().join("tests/c/valgrind-ort.supp").display()))
        .arg(exe)
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let text = String::from_utf8_lossy(&out.stderr);
    println!("$ valgrind {}\n{stdout}\n{text}", exe.display());
    assert!(out.status.success(), "valgrind {} failed:\n{stdout}\n{text}", exe.display());
    assert!(text.contains("ERROR SUMMARY: 0 errors"), "{text}");
    assert!(text.contains("definitely lost: 0 bytes") || text.contains("no leaks are possible"), "{text}");
    assert!(!text.contains("Invalid read") && !text.contains("Invalid write"), "{text}");
    assert!(stdout.contains(" 0 failure(s)"), "{stdout}");
    let summary = text.lines().filter(|l| l.contains("ERROR SUMMARY") || l.contains("definitely lost"));
    println!("valgrind {}: {}", exe.display(), summary.collect::<Vec<_>>().join(" / "));
    stdout
}

#[test]
fn the_c_programs_are_clean_under_valgrind() {
    let f = fixture();
    let valgrind = Path::new("/usr/bin/valgrind");
    if !valgrind.is_file() {
        println!("valgrind not installed: skipped");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tiny = export_untrained(&tiny_config(), 7, dir.path()).unwrap();
    let labels = dir.path().join("labels_valgrind.bin");
    let (global_dir, misuse_dir) = (dir.path().join("global"), dir.path().join("misuse"));
    std::fs::create_dir_all(&global_dir).unwrap();
    std::fs::create_dir_all(&misuse_dir).unwrap();
    // The three programs at once: inference; the global map (create, integrate, query, save,
    // load, draw); every misuse, the global map's failed loads included.
    let global_text = std::thread::scope(|s| {
        let infer = s.spawn(|| {
            run_under_valgrind(
                valgrind,
                &f.exe("infer_shared"),
                &[
                    tiny.fp32.as_os_str(),
                    f.ort.as_os_str(),
                    f.points.as_os_str(),
                    f.matrix.as_os_str(),
                    labels.as_os_str(),
                ],
            )
        });
        let global = s.spawn(|| {
            run_under_valgrind(
                valgrind,
                &f.exe("global_map_shared"),
                &[
                    tiny.fp32.as_os_str(),
                    f.ort.as_os_str(),
                    f.points.as_os_str(),
                    f.matrix.as_os_str(),
                    global_dir.as_os_str(),
                ],
            )
        });
        let misuse = s.spawn(|| {
            run_under_valgrind(
                valgrind,
                &f.exe("misuse_shared"),
                &[
                    tiny.fp32.as_os_str(),
                    f.ort.as_os_str(),
                    f.points.as_os_str(),
                    f.not_onnx.as_os_str(),
                    f.missing.as_os_str(),
                    misuse_dir.as_os_str(),
                ],
            )
        });
        infer.join().unwrap();
        misuse.join().unwrap();
        global.join().unwrap()
    });
    // The runs under valgrind computed what the Rust SDK computes with the same model.
    let engine = Engine::builder(&tiny.fp32).with_threads(2).with_runtime_library(&f.ort).commit().unwrap();
    let (map, _) = engine.infer_points(&sample_points_in_ego()).unwrap();
    assert_eq!(std::fs::read(&labels).unwrap(), map.labels());
    let per_class = check_global_map_run(&tiny.fp32, &f.ort, &global_text, &global_dir, 2e-3);
    assert!(per_class.iter().sum::<usize>() >= 1, "{per_class:?}");
}

#[test]
fn each_header_compiles_on_its_own() {
    let include = repo_root().join("include");
    let h = include.join("lidar2map.h");
    let hpp = include.join("lidar2map.hpp");
    for (compiler, std, lang, header) in
        [("cc", "-std=c11", "c", &h), ("c++", "-std=c++17", "c++", &h), ("c++", "-std=c++17", "c++", &hpp)]
    {
        run(Command::new(compiler).arg(std).args(WARNINGS).args(["-fsyntax-only", "-x", lang]).arg(header));
    }
}
