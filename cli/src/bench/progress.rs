//! Progress bars of the phases (hidden with `--json`).

use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A bar over `frames` frames of `phase` (e.g. "sdk"), prefixed with `label` when given.
pub fn frames(frames: usize, phase: &str, label: Option<&str>, hidden: bool) -> ProgressBar {
    let bar = ProgressBar::new(frames as u64).with_style(
        ProgressStyle::with_template("{prefix}{bar:30} {pos}/{len} frames [{elapsed} < {eta}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    finish_setup(bar, phase, label, hidden)
}

/// A spinner for work without steps (the Python baseline's subprocess).
pub fn spinner(phase: &str, label: Option<&str>, message: String, hidden: bool) -> ProgressBar {
    let bar = ProgressBar::new_spinner().with_style(
        ProgressStyle::with_template("{prefix}{spinner} {msg} [{elapsed}]")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let bar = finish_setup(bar, phase, label, hidden);
    bar.set_message(message);
    if !hidden {
        bar.enable_steady_tick(Duration::from_millis(200));
    }
    bar
}

fn finish_setup(bar: ProgressBar, phase: &str, label: Option<&str>, hidden: bool) -> ProgressBar {
    if hidden {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_prefix(match label {
        Some(label) => format!("{label} {phase:6} "),
        None => format!("{phase:6} "),
    });
    bar
}
