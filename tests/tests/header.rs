//! The checked-in C header must be exactly what cbindgen generates from the `lidar2map-ffi`
//! crate (`L2M_BLESS_HEADER=1` rewrites it).

use lidar2map_tests::{check_generated_file, repo_root};

#[test]
fn checked_in_header_matches_the_generated_one() {
    let crate_dir = repo_root().join("ffi");
    let config = cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")).unwrap();
    let bindings = cbindgen::Builder::new().with_crate(&crate_dir).with_config(config).generate().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let generated_path = tmp.path().join("lidar2map.h");
    bindings.write_to_file(&generated_path);
    let generated = std::fs::read_to_string(&generated_path).unwrap();
    check_generated_file(
        "include/lidar2map.h",
        &generated,
        "L2M_BLESS_HEADER",
        "cargo test --release -p lidar2map-tests --test header",
    );
}
