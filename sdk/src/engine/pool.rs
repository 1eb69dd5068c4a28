//! A pool of ONNX Runtime sessions, so one [`crate::engine::Engine`] serves several threads.
//!
//! `ort::session::Session::run` takes `&mut self`: a session runs one inference at a time.
//! The pool holds `k` sessions of the same model, each behind its own mutex. A call takes the
//! first free session, starting from a rotating offset so load spreads evenly; when all are
//! busy it waits for the session at that offset. With `k` sessions, up to `k` inferences run
//! at once; each session has its own intra-op thread pool and its own copy of the weights.
//! Each session keeps the buffer its FP16 inputs are converted into, so a steady stream of
//! frames allocates none.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, TryLockError};

use half::f16;
use ort::session::Session;

use crate::error::{Error, Result};

/// One session and the scratch that goes with it.
pub(crate) struct SessionSlot {
    pub(crate) session: Session,
    /// The point features as f16, for FP16 models (reused from frame to frame).
    pub(crate) features_f16: Vec<f16>,
}

/// `k` sessions of one model.
pub(crate) struct SessionPool {
    sessions: Vec<Mutex<SessionSlot>>,
    next: AtomicUsize,
}

impl std::fmt::Debug for SessionPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SessionPool").field("sessions", &self.sessions.len()).finish()
    }
}

impl SessionPool {
    /// A pool of the given sessions (at least one).
    pub(crate) fn new(sessions: Vec<Session>) -> Result<SessionPool> {
        if sessions.is_empty() {
            return Err(Error::Internal("session pool needs at least one session".into()));
        }
        Ok(SessionPool {
            sessions: sessions
                .into_iter()
                .map(|session| Mutex::new(SessionSlot { session, features_f16: Vec::new() }))
                .collect(),
            next: AtomicUsize::new(0),
        })
    }

    /// Number of sessions.
    pub(crate) fn len(&self) -> usize {
        self.sessions.len()
    }

    /// Runs `f` on a free session (waiting for one when all are busy).
    pub(crate) fn with_session<R>(&self, f: impl FnOnce(&mut SessionSlot) -> Result<R>) -> Result<R> {
        let n = self.sessions.len();
        let start = self.next.fetch_add(1, Ordering::Relaxed) % n.max(1);
        for i in 0..n {
            let Some(slot) = self.sessions.get((start + i) % n) else { continue };
            match slot.try_lock() {
                Ok(mut guard) => return f(&mut guard),
                // A panic in another caller cannot leave an ONNX Runtime session half-updated
                // from our side (runs are atomic calls), so a poisoned session stays usable.
                Err(TryLockError::Poisoned(p)) => return f(&mut p.into_inner()),
                Err(TryLockError::WouldBlock) => {}
            }
        }
        let slot = self.sessions.get(start).ok_or_else(|| Error::Internal("empty session pool".into()))?;
        let mut guard: MutexGuard<'_, SessionSlot> = slot.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut guard)
    }

    /// Runs `f` on the first session, for inspection at load time.
    pub(crate) fn first<R>(&self, f: impl FnOnce(&mut Session) -> R) -> Result<R> {
        let slot = self.sessions.first().ok_or_else(|| Error::Internal("empty session pool".into()))?;
        let mut guard = slot.lock().unwrap_or_else(|p| p.into_inner());
        Ok(f(&mut guard.session))
    }
}
