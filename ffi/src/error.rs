//! Status codes and the thread-local last-error message.

use std::cell::RefCell;
use std::ffi::{c_char, CString};

use lidar2map::ErrorCode;

/// The result of every fallible `l2m_` function. `L2M_OK` (0) is success; any other value is
/// an error, and [`l2m_last_error_message`] then describes it. Codes are grouped by hundreds
/// and equal the Rust SDK's `lidar2map::ErrorCode` values where one exists.
#[allow(non_camel_case_types)]
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum l2m_status_t {
    /// Success.
    L2M_OK = 0,
    /// An argument was invalid (empty input, wrong length, out-of-range option).
    L2M_ERR_INVALID_ARGUMENT = 100,
    /// A required pointer argument was NULL.
    L2M_ERR_NULL_POINTER = 101,
    /// A caller buffer is smaller than the data to copy; the message gives the size needed.
    L2M_ERR_BUFFER_TOO_SMALL = 102,
    /// A file could not be opened, read or written.
    L2M_ERR_IO = 200,
    /// A file's contents do not follow its format.
    L2M_ERR_FORMAT = 201,
    /// An input is larger than the SDK accepts.
    L2M_ERR_TOO_LARGE = 202,
    /// The ONNX Runtime shared library could not be found or loaded.
    L2M_ERR_RUNTIME_LIBRARY = 300,
    /// A model could not be loaded (not ONNX, unreadable graph).
    L2M_ERR_MODEL = 301,
    /// A model loaded but does not match what the SDK expects (metadata, names, shapes, types).
    L2M_ERR_MODEL_MISMATCH = 302,
    /// An execution provider could not be registered.
    L2M_ERR_PROVIDER = 303,
    /// Inference failed inside ONNX Runtime.
    L2M_ERR_INFERENCE = 304,
    /// A saved map is corrupted or of an unsupported version.
    L2M_ERR_MAP_STORE = 400,
    /// An internal invariant failed (a bug in lidar2map).
    L2M_ERR_INTERNAL = 900,
    /// lidar2map panicked; the panic was caught at the boundary (a bug in lidar2map).
    L2M_ERR_PANIC = 901,
}

impl From<ErrorCode> for l2m_status_t {
    fn from(code: ErrorCode) -> Self {
        use l2m_status_t::*;
        match code {
            ErrorCode::InvalidArgument => L2M_ERR_INVALID_ARGUMENT,
            ErrorCode::Io => L2M_ERR_IO,
            ErrorCode::Format => L2M_ERR_FORMAT,
            ErrorCode::TooLarge => L2M_ERR_TOO_LARGE,
            ErrorCode::RuntimeLibrary => L2M_ERR_RUNTIME_LIBRARY,
            ErrorCode::Model => L2M_ERR_MODEL,
            ErrorCode::ModelMismatch => L2M_ERR_MODEL_MISMATCH,
            ErrorCode::Provider => L2M_ERR_PROVIDER,
            ErrorCode::Inference => L2M_ERR_INFERENCE,
            ErrorCode::MapStore => L2M_ERR_MAP_STORE,
            ErrorCode::Internal => L2M_ERR_INTERNAL,
        }
    }
}

impl l2m_status_t {
    /// The enumerator's name, e.g. `"L2M_ERR_IO"`, NUL-terminated.
    pub(crate) fn name_c(self) -> &'static [u8] {
        use l2m_status_t::*;
        match self {
            L2M_OK => b"L2M_OK\0",
            L2M_ERR_INVALID_ARGUMENT => b"L2M_ERR_INVALID_ARGUMENT\0",
            L2M_ERR_NULL_POINTER => b"L2M_ERR_NULL_POINTER\0",
            L2M_ERR_BUFFER_TOO_SMALL => b"L2M_ERR_BUFFER_TOO_SMALL\0",
            L2M_ERR_IO => b"L2M_ERR_IO\0",
            L2M_ERR_FORMAT => b"L2M_ERR_FORMAT\0",
            L2M_ERR_TOO_LARGE => b"L2M_ERR_TOO_LARGE\0",
            L2M_ERR_RUNTIME_LIBRARY => b"L2M_ERR_RUNTIME_LIBRARY\0",
            L2M_ERR_MODEL => b"L2M_ERR_MODEL\0",
            L2M_ERR_MODEL_MISMATCH => b"L2M_ERR_MODEL_MISMATCH\0",
            L2M_ERR_PROVIDER => b"L2M_ERR_PROVIDER\0",
            L2M_ERR_INFERENCE => b"L2M_ERR_INFERENCE\0",
            L2M_ERR_MAP_STORE => b"L2M_ERR_MAP_STORE\0",
            L2M_ERR_INTERNAL => b"L2M_ERR_INTERNAL\0",
            L2M_ERR_PANIC => b"L2M_ERR_PANIC\0",
        }
    }
}

/// An error on its way out through the C ABI: a status and the message for
/// [`l2m_last_error_message`].
#[derive(Debug)]
pub(crate) struct FfiError {
    /// The code returned to C.
    pub(crate) status: l2m_status_t,
    /// The message kept for [`l2m_last_error_message`].
    pub(crate) message: String,
}

impl FfiError {
    /// An error with `status` and `message`.
    pub(crate) fn new(status: l2m_status_t, message: impl Into<String>) -> Self {
        FfiError { status, message: message.into() }
    }

    /// `argument` of `function` was NULL.
    pub(crate) fn null(function: &str, argument: &str) -> Self {
        FfiError::new(
            l2m_status_t::L2M_ERR_NULL_POINTER,
            format!("{function}: argument `{argument}` is NULL"),
        )
    }

    /// An invalid argument of `function`.
    pub(crate) fn invalid(function: &str, what: impl std::fmt::Display) -> Self {
        FfiError::new(l2m_status_t::L2M_ERR_INVALID_ARGUMENT, format!("{function}: {what}"))
    }
}

impl From<lidar2map::Error> for FfiError {
    fn from(e: lidar2map::Error) -> Self {
        FfiError { status: e.code().into(), message: e.to_string() }
    }
}

/// The `Result` of every `*_impl` function behind an exported one.
pub(crate) type FfiResult<T = ()> = Result<T, FfiError>;

thread_local! {
    /// The message of the last failed call on this thread.
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

/// Stores `message` as this thread's last error (interior NULs become spaces).
pub(crate) fn set_last_error(message: &str) {
    let bytes: Vec<u8> = message.bytes().map(|b| if b == 0 { b' ' } else { b }).collect();
    let c = CString::new(bytes).unwrap_or_default();
    LAST_ERROR.with(|slot| *slot.borrow_mut() = c);
}

/// The message describing the last failed `l2m_` call on the calling thread, as a
/// NUL-terminated UTF-8 string; `""` when no call on this thread has failed.
///
/// The string is owned by the library: do not free it. It stays valid until the next failed
/// `l2m_` call on the same thread (successful calls leave it unchanged). Each thread has its own
/// message, so threads never see each other's errors.
#[no_mangle]
pub extern "C" fn l2m_last_error_message() -> *const c_char {
    LAST_ERROR
        .try_with(|slot| slot.try_borrow().map(|s| s.as_ptr()).unwrap_or(c"".as_ptr()))
        .unwrap_or(c"".as_ptr())
}

/// The name of a status code as a static NUL-terminated string, e.g. `"L2M_ERR_IO"`;
/// `"L2M_ERR_UNKNOWN"` for a value that is not an `l2m_status_t`. Never NULL, never freed.
#[no_mangle]
pub extern "C" fn l2m_status_name(status: u32) -> *const c_char {
    use l2m_status_t::*;
    const ALL: [l2m_status_t; 15] = [
        L2M_OK,
        L2M_ERR_INVALID_ARGUMENT,
        L2M_ERR_NULL_POINTER,
        L2M_ERR_BUFFER_TOO_SMALL,
        L2M_ERR_IO,
        L2M_ERR_FORMAT,
        L2M_ERR_TOO_LARGE,
        L2M_ERR_RUNTIME_LIBRARY,
        L2M_ERR_MODEL,
        L2M_ERR_MODEL_MISMATCH,
        L2M_ERR_PROVIDER,
        L2M_ERR_INFERENCE,
        L2M_ERR_MAP_STORE,
        L2M_ERR_INTERNAL,
        L2M_ERR_PANIC,
    ];
    match ALL.iter().find(|s| **s as u32 == status) {
        Some(s) => s.name_c().as_ptr().cast(),
        None => c"L2M_ERR_UNKNOWN".as_ptr(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::CStr;

    #[test]
    fn codes_mirror_the_sdk() {
        for code in [
            ErrorCode::InvalidArgument,
            ErrorCode::Io,
            ErrorCode::Format,
            ErrorCode::TooLarge,
            ErrorCode::RuntimeLibrary,
            ErrorCode::Model,
            ErrorCode::ModelMismatch,
            ErrorCode::Provider,
            ErrorCode::Inference,
            ErrorCode::MapStore,
            ErrorCode::Internal,
        ] {
            assert_eq!(l2m_status_t::from(code) as u32, code as u32);
        }
    }

    #[test]
    fn names_and_messages() {
        let name = |s: u32| unsafe { CStr::from_ptr(l2m_status_name(s)) }.to_str().unwrap().to_string();
        assert_eq!(name(0), "L2M_OK");
        assert_eq!(name(302), "L2M_ERR_MODEL_MISMATCH");
        assert_eq!(name(7), "L2M_ERR_UNKNOWN");
        let last = || unsafe { CStr::from_ptr(l2m_last_error_message()) }.to_str().unwrap().to_string();
        assert_eq!(last(), "");
        set_last_error("bad\0thing");
        assert_eq!(last(), "bad thing");
        std::thread::spawn(move || assert_eq!(last(), "")).join().unwrap();
    }
}
