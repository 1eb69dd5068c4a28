//! Checked conversions of C arguments: non-NULL pointers, strings, paths and out-pointers.

use std::ffi::{c_char, CStr, CString};
use std::path::PathBuf;

use crate::error::{FfiError, FfiResult};

/// Borrows `*ptr`, or a NULL-pointer error naming `argument` of `function`.
///
/// # Safety
/// A non-NULL `ptr` must point to a valid, live `T` for `'a`.
pub(crate) unsafe fn borrow<'a, T>(ptr: *const T, function: &str, argument: &str) -> FfiResult<&'a T> {
    // SAFETY: guaranteed by the caller for non-NULL pointers.
    unsafe { ptr.as_ref() }.ok_or_else(|| FfiError::null(function, argument))
}

/// Borrows `*ptr` mutably, or a NULL-pointer error.
///
/// # Safety
/// A non-NULL `ptr` must point to a valid, live `T` for `'a`, not aliased during `'a`.
#[allow(dead_code)]
pub(crate) unsafe fn borrow_mut<'a, T>(ptr: *mut T, function: &str, argument: &str) -> FfiResult<&'a mut T> {
    // SAFETY: guaranteed by the caller for non-NULL pointers.
    unsafe { ptr.as_mut() }.ok_or_else(|| FfiError::null(function, argument))
}

/// Checks that an out-pointer is not NULL (it is written later, on success only).
pub(crate) fn out<T>(ptr: *mut T, function: &str, argument: &str) -> FfiResult<*mut T> {
    if ptr.is_null() {
        Err(FfiError::null(function, argument))
    } else {
        Ok(ptr)
    }
}

/// Reads a NUL-terminated path (any bytes but NUL on Unix; UTF-8 elsewhere).
///
/// # Safety
/// A non-NULL `ptr` must point to a NUL-terminated string.
pub(crate) unsafe fn path(ptr: *const c_char, function: &str, argument: &str) -> FfiResult<PathBuf> {
    if ptr.is_null() {
        return Err(FfiError::null(function, argument));
    }
    // SAFETY: non-NULL and NUL-terminated per the caller.
    let bytes = unsafe { CStr::from_ptr(ptr) }.to_bytes();
    if bytes.is_empty() {
        return Err(FfiError::invalid(function, format!("argument `{argument}` is an empty path")));
    }
    #[cfg(unix)]
    {
        use std::os::unix::ffi::OsStrExt;
        Ok(PathBuf::from(std::ffi::OsStr::from_bytes(bytes)))
    }
    #[cfg(not(unix))]
    {
        std::str::from_utf8(bytes)
            .map(PathBuf::from)
            .map_err(|_| FfiError::invalid(function, format!("argument `{argument}` is not UTF-8")))
    }
}

/// NUL-terminated copies of names, borrowed by C through pointers valid while their owner lives.
pub(crate) fn c_strings(names: &[String]) -> Vec<CString> {
    names.iter().map(|n| CString::new(n.replace('\0', " ")).unwrap_or_default()).collect()
}
