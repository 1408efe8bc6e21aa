//! Progress bars for the library's [`Report`]; hidden when stderr is not a
//! terminal.

use std::cell::RefCell;
use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressStyle};
use oodtool::Report;

pub struct Bars {
    bar: RefCell<Option<ProgressBar>>,
    enabled: bool,
}

impl Bars {
    pub fn new() -> Bars {
        Bars {
            bar: RefCell::new(None),
            enabled: std::io::stderr().is_terminal(),
        }
    }
}

impl Report for Bars {
    fn stage(&self, label: &str, total: u64) {
        if !self.enabled {
            return;
        }
        let bar = if total > 0 {
            ProgressBar::new(total).with_style(
                ProgressStyle::with_template("{msg:>24} [{bar:30}] {pos}/{len} ({eta})")
                    .expect("valid template")
                    .progress_chars("=> "),
            )
        } else {
            ProgressBar::new_spinner()
        };
        bar.set_message(label.to_owned());
        if let Some(old) = self.bar.replace(Some(bar)) {
            old.finish_and_clear();
        }
    }

    fn position(&self, done: u64, total: u64, message: &str) {
        if let Some(bar) = self.bar.borrow().as_ref() {
            if total > 0 && bar.length() != Some(total) {
                bar.set_length(total);
            }
            bar.set_position(done);
            if !message.is_empty() {
                bar.set_message(message.to_owned());
            }
        }
    }

    fn finish(&self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}
