//! The CLI's progress bar: one indicatif bar on stderr implementing the libraries' one
//! progress shape ([`grifdata_format::Progress`]), hidden when stderr is not a terminal or
//! with `--quiet`.

use std::io::IsTerminal;

use grifdata_format::Progress;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A progress bar for every command.
pub struct Bar(ProgressBar);

impl Bar {
    /// A bar counting items of `unit` (steps, episodes, frames).
    pub fn new(unit: &str, quiet: bool) -> Self {
        Self::styled(
            &format!(
                "{{spinner}} {{prefix}} [{{bar:30}}] {{human_pos}}/{{human_len}} {unit} ({{per_sec}}, eta {{eta}}) {{msg}}"
            ),
            quiet,
        )
    }

    /// A bar counting bytes (of sources read).
    pub fn bytes(quiet: bool) -> Self {
        Self::styled(
            "{spinner} {prefix} [{bar:30}] {binary_bytes}/{binary_total_bytes} ({binary_bytes_per_sec}, eta {eta}) {msg}",
            quiet,
        )
    }

    fn styled(template: &str, quiet: bool) -> Self {
        let bar = ProgressBar::new(0);
        if quiet || !std::io::stderr().is_terminal() {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style.progress_chars("=> "));
        }
        Self(bar)
    }

    /// Removes the bar (the command prints its summary next).
    pub fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl Progress for Bar {
    fn stage(&self, name: &str, total: u64) {
        self.0.set_prefix(name.to_owned());
        self.0.set_length(total);
        self.0.set_position(0);
        self.0.set_message("");
    }
    fn set_done(&self, done: u64) {
        self.0.set_position(done);
    }
    fn status(&self, text: &str) {
        self.0.set_message(text.to_owned());
    }
    fn line(&self, text: &str) {
        self.0.suspend(|| crate::output::note(text));
    }
}
