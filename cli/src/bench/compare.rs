//! `--all-precisions`: every `student.<precision>.onnx` beside the model, benchmarked one
//! after another (each model's sessions dropped before the next loads), in one table, and the
//! fastest on this machine and provider.

use std::path::{Path, PathBuf};

use lidar2map::model_meta::Precision;
use lidar2map::{Error, Result};

use super::machine::{reset_peak_memory, Machine};
use super::report::Report;
use super::{bench_model, print_json, BenchArgs};

/// The precision files in `model`'s folder (or in `model` itself when it is a folder), in the
/// order of [`Precision::ALL`].
pub fn precision_files(model: &Path) -> Result<Vec<(Precision, PathBuf)>> {
    let folder = if model.is_dir() {
        model.to_path_buf()
    } else {
        match model.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        }
    };
    let found: Vec<(Precision, PathBuf)> = Precision::ALL
        .into_iter()
        .map(|p| (p, folder.join(format!("student.{}.onnx", p.as_str()))))
        .filter(|(_, path)| path.is_file())
        .collect();
    if found.is_empty() {
        let names: Vec<String> =
            Precision::ALL.iter().map(|p| format!("student.{}.onnx", p.as_str())).collect();
        return Err(Error::InvalidArgument(format!(
            "bench --all-precisions: none of {} in {}",
            names.join(", "),
            folder.display()
        )));
    }
    Ok(found)
}

/// Benchmarks each precision file and prints the comparison.
pub fn run(args: &BenchArgs) -> Result<()> {
    let files = precision_files(&args.model)?;
    let mut reports = Vec::with_capacity(files.len());
    for (i, (precision, path)) in files.iter().enumerate() {
        // Each model's peak memory is its own, when the kernel lets the peak be reset.
        let reset = reset_peak_memory();
        let mut report = bench_model(args, path, Some(precision.as_str()))?;
        if report.meta.precision != *precision {
            return Err(Error::ModelMismatch {
                path: path.clone(),
                field: "metadata lidar2map.precision".into(),
                expected: format!("{} (the file name's)", precision.as_str()),
                found: report.meta.precision.as_str().into(),
            });
        }
        if !reset && i > 0 {
            report.peak_memory_kib = None;
        }
        reports.push(report);
    }
    let fastest = fastest(&reports).ok_or_else(|| Error::Internal("bench: no report to compare".into()))?;
    if args.json {
        print_json(&to_json(&reports, fastest));
    } else {
        print_table(&reports, fastest);
    }
    Ok(())
}

/// The report with the highest SDK frame rate.
fn fastest(reports: &[Report]) -> Option<&Report> {
    reports.iter().max_by(|a, b| a.fps().total_cmp(&b.fps()))
}

fn to_json(reports: &[Report], fastest: &Report) -> serde_json::Value {
    serde_json::json!({
        "reports": reports.iter().map(Report::to_json).collect::<Vec<_>>(),
        "precisions": reports.iter().map(|r| r.meta.precision.as_str()).collect::<Vec<_>>(),
        "fastest": fastest.meta.precision.as_str(),
        "fastest_fps": fastest.fps(),
        "provider": fastest.provider.name(),
        "machine": Machine::describe().to_json(),
    })
}

fn print_table(reports: &[Report], fastest: &Report) {
    fastest.print_machine();
    println!(
        "input      {}: {} points given; {} frames timed after {} warm-up (medians), one model at a time",
        fastest.points_source, fastest.points_given, fastest.frames, fastest.warmup
    );
    println!();
    let with_bare = reports.iter().any(|r| r.bare.is_some());
    let with_python = reports.iter().any(|r| r.python.is_some());
    let mut header = format!(
        "{:<10} {:>13} {:>12} {:>9} {:>13}",
        "precision", "Session::run", "frame", "FPS", "SDK overhead"
    );
    if with_bare {
        header += &format!(" {:>12}", "bare run");
    }
    if with_python {
        header += &format!(" {:>11} {:>13}", "Python FPS", "SDK ÷ Python");
    }
    println!("{header}");
    let ms = |v: f64| format!("{:.2} ms", v * 1e3);
    let ratio = |v: Option<f64>| v.map_or("-".to_string(), |r| format!("{r:.3} x"));
    for r in reports {
        let mut line = format!(
            "{:<10} {:>13} {:>12} {:>9.1} {:>13}",
            r.meta.precision.as_str(),
            ms(r.stages.session_run),
            ms(r.stages.frame),
            r.fps(),
            ratio(r.sdk_overhead())
        );
        if with_bare {
            line += &format!(" {:>12}", r.bare.map_or("-".to_string(), |b| ms(b.session_run_s)));
        }
        if with_python {
            let python_fps = r.python.as_ref().map_or("-".to_string(), |p| format!("{:.1}", p.fps()));
            line += &format!(" {:>11} {:>13}", python_fps, ratio(r.python_ratio()));
        }
        println!("{line}");
    }
    println!();
    let others: Vec<String> = reports
        .iter()
        .filter(|r| !std::ptr::eq(*r, fastest) && fastest.fps() > 0.0)
        .map(|r| format!("{} {:.2} x its FPS", r.meta.precision.as_str(), r.fps() / fastest.fps()))
        .collect();
    println!(
        "fastest    {} on this machine with provider {}: {:.1} FPS{}",
        fastest.meta.precision.as_str(),
        fastest.provider,
        fastest.fps(),
        if others.is_empty() { String::new() } else { format!(" ({})", others.join(", ")) }
    );
    for r in reports.iter().filter(|r| r.python.as_ref().is_some_and(|p| !p.same_work(r.points_fed))) {
        println!(
            "warning    {}: the Python baseline's inputs differ from the SDK's (see --json python_baseline)",
            r.meta.precision.as_str()
        );
    }
}
