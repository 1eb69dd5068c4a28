//! The boundary of every exported function: run the `*_impl`, catch panics, turn the result
//! into a status code and record the message of a failure.

use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::error::{l2m_status_t, set_last_error, FfiError, FfiResult};

/// Runs `body` for the exported function `function` and returns its status; on failure or
/// panic, stores the message as this thread's last error.
///
/// `AssertUnwindSafe`: after a panic nothing the closure touched is used again by this call,
/// and outputs are only written by the closure's last statements, on success.
pub(crate) fn guard(function: &str, body: impl FnOnce() -> FfiResult) -> l2m_status_t {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => l2m_status_t::L2M_OK,
        Ok(Err(FfiError { status, message })) => {
            set_last_error(&message);
            status
        }
        Err(payload) => {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "(no message)".into());
            set_last_error(&format!(
                "{function}: internal error: lidar2map panicked: {what} (please report this bug)"
            ));
            l2m_status_t::L2M_ERR_PANIC
        }
    }
}

/// Runs a `_free` body, swallowing (and recording) a panic: a destructor has no status.
pub(crate) fn guard_free(function: &str, body: impl FnOnce()) {
    let _ = guard(function, || {
        body();
        Ok(())
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panics_become_a_status_and_a_message() {
        let s = guard("l2m_test", || panic!("boom"));
        assert_eq!(s, l2m_status_t::L2M_ERR_PANIC);
        let msg = unsafe { std::ffi::CStr::from_ptr(crate::error::l2m_last_error_message()) };
        let msg = msg.to_str().unwrap();
        assert!(msg.contains("l2m_test") && msg.contains("boom"), "{msg}");
        let s = guard("l2m_test", || Err(FfiError::null("l2m_test", "out")));
        assert_eq!(s, l2m_status_t::L2M_ERR_NULL_POINTER);
        assert_eq!(guard("l2m_test", || Ok(())), l2m_status_t::L2M_OK);
    }
}
