//! Locating and loading the ONNX Runtime shared library, once per process.
//!
//! The SDK links ONNX Runtime dynamically (`ort`'s `load-dynamic`), so the library is found at
//! run time. [`environment`] looks for it in this order and loads the first that works:
//!
//! 1. an explicit path (e.g. [`crate::engine::EngineBuilder::with_runtime_library`]): only that
//!    file is tried;
//! 2. otherwise the environment variable `ORT_DYLIB_PATH`: only that file is tried (a user who
//!    points at a GPU build must not silently get another one);
//! 3. otherwise the directory of the current executable and its parent (so
//!    `target/release/` serves both the binaries there and the test binaries in
//!    `target/release/deps/`), looking for `libonnxruntime.so.1.31.1`, `libonnxruntime.so`, then
//!    any `libonnxruntime.so.*` (`libonnxruntime*.dylib` on macOS, `onnxruntime.dll` on Windows).
//!
//! A process can hold only one ONNX Runtime library and one `ort` environment. Loading goes
//! through `ort::init_from`, which returns an error; `ort`'s lazy default loader (which panics
//! when it finds no library) is never reached, because every ONNX Runtime call of the SDK goes
//! through [`environment`] first. A failed load leaves nothing behind, so a later call (after
//! provisioning the library, or with another path) can succeed. Once loaded, asking for a
//! different library file is an error naming the one in use.
//!
//! Code outside the SDK that needs ONNX Runtime in the same process (e.g. model verification
//! in `lidar2map-export`) must use [`environment`] too: `ort` refuses a second environment.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ort::environment::Environment;

use crate::error::{Error, Result};

/// The ONNX Runtime version the SDK is built and tested against.
pub const ORT_VERSION: &str = "1.31.1";

/// The environment variable naming the library file.
pub const ORT_DYLIB_PATH_VAR: &str = "ORT_DYLIB_PATH";

const FIX_HINT: &str = "fix: run scripts/provision-ort.sh (it places libonnxruntime.so.1.31.1 from the \
                        onnxruntime==1.31.1 wheel next to the binaries in target/release/), or set \
                        ORT_DYLIB_PATH to the library file (a GPU build for the cuda / tensorrt providers)";

/// What this process has loaded.
struct State {
    /// The library file `ort` holds (set once, never unloaded).
    library: Option<PathBuf>,
    /// The one `ort` environment.
    environment: Option<Environment>,
}

static STATE: Mutex<State> = Mutex::new(State { library: None, environment: None });

/// Where the library is looked for, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Candidates {
    /// A single file the caller asked for: the explicit path or `ORT_DYLIB_PATH`.
    Requested {
        /// The file.
        path: PathBuf,
        /// Who asked (`"explicit path"` or `"ORT_DYLIB_PATH"`).
        source: &'static str,
    },
    /// Files found by searching beside the executable (may be empty), and the directories searched.
    Searched {
        /// Existing library files, best first.
        found: Vec<PathBuf>,
        /// The directories that were searched.
        dirs: Vec<PathBuf>,
    },
}

/// The library candidates for `explicit` (see the module documentation for the order).
pub fn candidates(explicit: Option<&Path>) -> Candidates {
    if let Some(path) = explicit {
        return Candidates::Requested { path: path.to_path_buf(), source: "explicit path" };
    }
    if let Some(value) = std::env::var_os(ORT_DYLIB_PATH_VAR).filter(|v| !v.is_empty()) {
        return Candidates::Requested { path: PathBuf::from(value), source: ORT_DYLIB_PATH_VAR };
    }
    let mut dirs = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            dirs.push(dir.to_path_buf());
            if let Some(parent) = dir.parent() {
                dirs.push(parent.to_path_buf());
            }
        }
    }
    let mut found = Vec::new();
    for dir in &dirs {
        for file in library_files_in(dir) {
            if !found.contains(&file) {
                found.push(file);
            }
        }
    }
    Candidates::Searched { found, dirs }
}

/// Library files in `dir`, best first: the exact version, the plain name, other versions.
fn library_files_in(dir: &Path) -> Vec<PathBuf> {
    let (exact, plain, prefix, suffix) = if cfg!(target_os = "windows") {
        ("onnxruntime.dll".to_string(), "onnxruntime.dll", "onnxruntime", ".dll")
    } else if cfg!(target_os = "macos") {
        (format!("libonnxruntime.{ORT_VERSION}.dylib"), "libonnxruntime.dylib", "libonnxruntime", ".dylib")
    } else {
        (format!("libonnxruntime.so.{ORT_VERSION}"), "libonnxruntime.so", "libonnxruntime.so", "")
    };
    let mut files = Vec::new();
    for name in [exact.as_str(), plain] {
        let path = dir.join(name);
        if path.is_file() && !files.contains(&path) {
            files.push(path);
        }
    }
    let mut others: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| {
                    let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
                    // Provider plugins (libonnxruntime_providers_cuda.so) are not the runtime.
                    name.starts_with(prefix) && name.ends_with(suffix) && !name.contains("providers")
                })
                .filter(|p| p.is_file() && !files.contains(p))
                .collect()
        })
        .unwrap_or_default();
    // Newest version first (lexicographic order is good enough for "1.31.1" vs "1.30.0").
    others.sort();
    others.reverse();
    files.extend(others);
    files
}

/// The `ort` environment of this process, loading the library first if needed.
///
/// `explicit` names the library file to use (see the module documentation for the search when
/// it is `None`). All sessions of the SDK are created in this environment.
///
/// # Errors
/// [`Error::RuntimeLibrary`] listing every path tried with why it failed and how to fix it, or,
/// once a library is loaded, when `explicit` names a different file.
pub fn environment(explicit: Option<&Path>) -> Result<Environment> {
    let mut state = STATE.lock().map_err(|_| Error::Internal("ONNX Runtime state lock poisoned".into()))?;
    if let Some(loaded) = state.library.clone() {
        if let Some(requested) = explicit {
            if !same_file(requested, &loaded) {
                return Err(Error::RuntimeLibrary(format!(
                    "{} was requested, but this process already loaded ONNX Runtime from {} and a process \
                     can hold only one; create all engines of a process with the same library{}",
                    requested.display(),
                    loaded.display(),
                    if requested.exists() { "" } else { " (the requested file does not exist either)" }
                )));
            }
        }
    } else {
        let path = load_library(explicit)?;
        state.library = Some(path);
    }
    if let Some(env) = &state.environment {
        return Ok(env.clone());
    }
    let env =
        ort::init().with_name("lidar2map").with_telemetry(false).build().map_err(|e| {
            Error::RuntimeLibrary(format!("creating the ONNX Runtime environment failed: {e}"))
        })?;
    state.environment = Some(env.clone());
    Ok(env)
}

/// The library file this process loaded, if any.
pub fn loaded_library() -> Option<PathBuf> {
    STATE.lock().ok().and_then(|s| s.library.clone())
}

/// Loads the first working candidate, or explains what was tried.
fn load_library(explicit: Option<&Path>) -> Result<PathBuf> {
    let mut tried: Vec<String> = Vec::new();
    match candidates(explicit) {
        Candidates::Requested { path, source } => {
            // A bare file name is left to the dynamic loader's search path.
            let bare = path.parent().is_none_or(|p| p.as_os_str().is_empty());
            if !bare && !path.exists() {
                tried.push(format!("{} ({source}): not found", path.display()));
            } else {
                match ort::init_from(&path) {
                    Ok(_) => return Ok(path),
                    Err(e) => tried.push(format!("{} ({source}): {e}", path.display())),
                }
            }
        }
        Candidates::Searched { found, dirs } => {
            for path in found {
                match ort::init_from(&path) {
                    Ok(_) => return Ok(path),
                    Err(e) => tried.push(format!("{}: {e}", path.display())),
                }
            }
            let dirs: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
            tried.push(format!(
                "{} not set, and no library file (libonnxruntime.so.{ORT_VERSION}, libonnxruntime.so*) \
                 loaded from the executable's directory or its parent [{}]",
                ORT_DYLIB_PATH_VAR,
                dirs.join(", ")
            ));
        }
    }
    Err(Error::RuntimeLibrary(format!(
        "could not load ONNX Runtime {ORT_VERSION}; tried: {}; {FIX_HINT}",
        tried.join("; ")
    )))
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CHILD_VAR: &str = "LIDAR2MAP_RUNTIME_CHILD";

    /// Runs [`child_process_load_sequence`] in a fresh process, where no library is loaded yet.
    #[test]
    fn missing_library_is_reported_and_a_retry_can_succeed() {
        let exe = std::env::current_exe().unwrap();
        let out = std::process::Command::new(exe)
            .args([
                "--exact",
                "engine::runtime::tests::child_process_load_sequence",
                "--ignored",
                "--nocapture",
            ])
            .env(CHILD_VAR, "1")
            .env(ORT_DYLIB_PATH_VAR, "/nonexistent/dir/libonnxruntime.so.1.31.1")
            .output()
            .unwrap();
        let text =
            format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "child failed:\n{text}");
        assert!(text.contains("1 passed"), "child test did not run:\n{text}");
    }

    /// The load sequence of a fresh process; run by the test above (ignored on its own).
    #[test]
    #[ignore = "run in a child process by missing_library_is_reported_and_a_retry_can_succeed"]
    fn child_process_load_sequence() {
        assert_eq!(std::env::var(CHILD_VAR).as_deref(), Ok("1"), "run only as a child process");
        assert!(loaded_library().is_none());

        // 1. A wrong ORT_DYLIB_PATH is used as asked (no silent fallback) and reported.
        let e = environment(None).unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::RuntimeLibrary);
        let msg = e.to_string();
        for needle in
            ["/nonexistent/dir/libonnxruntime.so.1.31.1", "ORT_DYLIB_PATH", "not found", "provision-ort.sh"]
        {
            assert!(msg.contains(needle), "missing {needle:?} in: {msg}");
        }

        // 2. An explicit missing path is reported with its name.
        let e = environment(Some(Path::new("/no/such/libonnxruntime.so"))).unwrap_err().to_string();
        assert!(e.contains("/no/such/libonnxruntime.so (explicit path): not found"), "{e}");

        // 3. A file that is not a library fails to load, and says so.
        let not_a_library = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
        let e = environment(Some(&not_a_library)).unwrap_err().to_string();
        assert!(e.contains("Cargo.toml (explicit path): failed to load"), "{e}");
        assert!(loaded_library().is_none());

        // 4. The search beside the executable finds the provisioned library; loading it works
        //    after the failures above.
        let good = library_files_in(std::env::current_exe().unwrap().parent().unwrap().parent().unwrap());
        let good = good.first().expect("run scripts/provision-ort.sh first").clone();
        let env = environment(Some(&good));
        assert!(env.is_ok(), "{:?}", env.err());
        assert_eq!(loaded_library().as_deref(), Some(good.as_path()));
        assert!(environment(Some(&good)).is_ok());

        // 5. Another library cannot replace it.
        let e = environment(Some(Path::new("/other/libonnxruntime.so"))).unwrap_err().to_string();
        assert!(e.contains("already loaded ONNX Runtime from"), "{e}");
    }

    #[test]
    fn search_lists_the_executable_directories() {
        match candidates(None) {
            Candidates::Requested { source, .. } => assert_eq!(source, ORT_DYLIB_PATH_VAR),
            Candidates::Searched { dirs, .. } => {
                let exe = std::env::current_exe().unwrap();
                assert_eq!(dirs.first().map(|d| d.as_path()), exe.parent());
                assert_eq!(dirs.len(), 2);
            }
        }
        let explicit = candidates(Some(Path::new("/x/libonnxruntime.so")));
        assert_eq!(
            explicit,
            Candidates::Requested { path: PathBuf::from("/x/libonnxruntime.so"), source: "explicit path" }
        );
    }

    #[test]
    fn library_files_prefer_the_exact_version() {
        let dir = tempfile::tempdir().unwrap();
        for name in
            ["libonnxruntime.so.1.20.0", "libonnxruntime_providers_cuda.so", "libonnxruntime.so.1.31.1"]
        {
            std::fs::write(dir.path().join(name), b"").unwrap();
        }
        let files = library_files_in(dir.path());
        let names: Vec<_> = files.iter().map(|p| p.file_name().unwrap().to_str().unwrap()).collect();
        if cfg!(target_os = "linux") {
            assert_eq!(names, ["libonnxruntime.so.1.31.1", "libonnxruntime.so.1.20.0"]);
        }
    }
}
