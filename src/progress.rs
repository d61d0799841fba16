//! The one progress reporter: an `indicatif` bar on stderr with the crate's style, hidden when
//! stderr is not a terminal (logs and tests stay clean) or when the caller asks for silence.
//!
//! Below every other floor, so that data generation, training and the CLI all report the same way.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A bar over `total` items named `what` ("steps", "predicting", …), starting at `pos`. The
/// caller's live figures (a loss, a rate) go into [`ProgressBar::set_message`].
pub fn bar(what: &str, total: u64, pos: u64, show: bool) -> ProgressBar {
    let target = if show {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(Some(total), target);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} [{elapsed} < {eta}] {msg}")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(what.to_string());
    bar.set_position(pos);
    bar
}
