//! `lidar2map export --int8` refusals as a user meets them: each names what is missing, and
//! nothing is written before the calibration source is known.

mod common;
use common::{lidar2map, text};

#[test]
fn int8_export_says_what_it_needs_before_writing_anything() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out_s = out.to_str().unwrap();
    let cases: [(&[&str], &str); 3] = [
        (&["--preset", "cpu_small", "--untrained", "--int8"], "pass --calibration DATA"),
        (&["--run", dir.path().to_str().unwrap(), "--int8"], "dataset.json"),
        (
            &["--preset", "cpu_small", "--untrained", "--int8", "--calibration-method", "entropy"],
            "expected minmax, percentile or percentile-<p>",
        ),
    ];
    for (args, expected) in cases {
        let output = lidar2map(&[&["export", "--out", out_s], args].concat(), &[]);
        let (_, stderr) = text(&output);
        assert!(!output.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert!(!out.exists(), "{args:?} wrote {} before failing", out.display());
    }
    let output = lidar2map(&["export", "--out", out_s, "--untrained", "--calibration-frames", "5"], &[]);
    let (_, stderr) = text(&output);
    assert!(!output.status.success() && stderr.contains("--int8"), "{stderr}");
}
