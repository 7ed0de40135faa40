//! Progress bars (indicatif) for the library's [`Progress`] reports.

use crosswatch_orchestrate::Progress;
use indicatif::{ProgressBar, ProgressStyle};

/// A bar drawn with `template` (indicatif's syntax); a spinner until a total is known.
pub struct Bar(ProgressBar);

impl Bar {
    pub fn new(template: &str) -> Bar {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(template)
                .expect("valid template")
                .progress_chars("=> "),
        );
        Bar(bar)
    }

    /// A spinner that shows the job's messages.
    pub fn spinner() -> Bar {
        let bar = ProgressBar::new_spinner();
        bar.enable_steady_tick(std::time::Duration::from_millis(120));
        Bar(bar)
    }

    /// The indicatif bar, for work the binary drives itself.
    pub fn inner(&self) -> &ProgressBar {
        &self.0
    }
}

impl Progress for Bar {
    fn set_total(&self, total: Option<u64>) {
        self.0.set_length(total.unwrap_or(0));
    }

    fn advance(&self, steps: u64) {
        self.0.inc(steps);
    }

    fn reset(&self) {
        self.0.reset();
    }

    fn message(&self, message: &str) {
        self.0.set_message(message.to_owned());
    }

    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}
