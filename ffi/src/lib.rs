//! The C ABI of lidar2map: `include/lidar2map.h` (generated from this crate by cbindgen) and
//! the C++17 wrapper `include/lidar2map.hpp`.
//!
//! Every exported function is a thin `extern "C"` shell: it checks its pointers, converts the
//! arguments, calls one SDK function inside `panic::guard` (which catches panics) and turns
//! the `Result` into an [`l2m_status_t`], storing the message for
//! [`l2m_last_error_message`]. Outputs are written only on success.
//!
//! # Ownership
//! Objects are opaque handles created by `l2m_*_create` / `l2m_engine_infer` /
//! `l2m_global_map_load` and released by the matching `l2m_*_free` (a Rust `Box` each);
//! `_free(NULL)` is a no-op, use after free is undefined behaviour. Strings and arrays handed
//! out by pointer are borrowed from their object and valid until it is freed. Caller buffers
//! (points, paths, options) are only read during the call.
//!
//! # Threads
//! An engine may be used by several threads at once (the Rust `Engine` is `Send + Sync`). A
//! local map is immutable and may be read by several threads. A global map may move between
//! threads but must not be used by two at once. The last-error message is per thread.

#![allow(clippy::missing_safety_doc)]

mod args;
pub mod engine;
pub mod error;
pub mod global_map;
pub mod local_map;
mod panic;
pub mod points;
pub mod pose;

use std::ffi::c_char;

pub use engine::*;
pub use error::{l2m_last_error_message, l2m_status_name, l2m_status_t};
pub use global_map::*;
pub use local_map::*;
pub use points::*;
pub use pose::*;

/// Major version of this header (and of the library it was generated with).
pub const L2M_VERSION_MAJOR: u32 = 0;
/// Minor version of this header.
pub const L2M_VERSION_MINOR: u32 = 1;
/// Patch version of this header.
pub const L2M_VERSION_PATCH: u32 = 0;

const VERSION_C: &[u8] = concat!(env!("CARGO_PKG_VERSION"), "\0").as_bytes();

/// The library's version, `"MAJOR.MINOR.PATCH"`, as a static NUL-terminated string (never
/// freed). Compare with `L2M_VERSION_*` to detect a header / library mismatch.
#[no_mangle]
pub extern "C" fn l2m_version() -> *const c_char {
    VERSION_C.as_ptr().cast()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_version_macros_match_the_crate() {
        assert_eq!(L2M_VERSION_MAJOR.to_string(), env!("CARGO_PKG_VERSION_MAJOR"));
        assert_eq!(L2M_VERSION_MINOR.to_string(), env!("CARGO_PKG_VERSION_MINOR"));
        assert_eq!(L2M_VERSION_PATCH.to_string(), env!("CARGO_PKG_VERSION_PATCH"));
        let v = unsafe { std::ffi::CStr::from_ptr(l2m_version()) };
        assert_eq!(v.to_str().unwrap(), env!("CARGO_PKG_VERSION"));
    }
}
