//! The checked-in C header must be exactly what cbindgen generates from this crate.

use std::path::Path;

#[test]
fn checked_in_header_matches_the_generated_one() {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")).unwrap();
    let bindings = cbindgen::Builder::new().with_crate(crate_dir).with_config(config).generate().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let generated_path = tmp.path().join("lidar2map.h");
    bindings.write_to_file(&generated_path);
    let generated = std::fs::read_to_string(&generated_path).unwrap();
    let checked_in_path = crate_dir.join("../include/lidar2map.h");
    if std::env::var_os("L2M_BLESS_HEADER").is_some() {
        std::fs::write(&checked_in_path, &generated).unwrap();
        return;
    }
    let checked_in = std::fs::read_to_string(&checked_in_path).unwrap_or_default();
    if checked_in != generated {
        let kept = std::env::temp_dir().join("lidar2map.generated.h");
        let kept = std::fs::write(&kept, &generated)
            .map(|()| kept.display().to_string())
            .unwrap_or_else(|_| "(not kept)".into());
        let first_diff = checked_in
            .lines()
            .zip(generated.lines())
            .enumerate()
            .find(|(_, (a, b))| a != b)
            .map(|(i, (a, b))| {
                format!("first difference at line {}:\n  checked in: {a}\n  generated:  {b}", i + 1)
            })
            .unwrap_or_else(|| {
                format!(
                    "lengths differ: {} vs {} lines",
                    checked_in.lines().count(),
                    generated.lines().count()
                )
            });
        panic!(
            "include/lidar2map.h is out of date with ffi/src ({first_diff}).\n\
             The generated header is at {kept}; `diff -u include/lidar2map.h {kept}` shows all changes.\n\
             To update it: L2M_BLESS_HEADER=1 cargo test --release -p lidar2map-ffi --test header"
        );
    }
}
