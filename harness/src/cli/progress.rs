//! The live line of a long subcommand: an `indicatif` bar over the run's
//! steps with what the step is doing now, on stderr; plain lines when stderr
//! is not a terminal (CI logs), so a log still says what happened when.

use std::time::{Duration, Instant};

use bpc_harness::commission::Progress;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Progress on stderr.
pub struct Bar {
    bar: ProgressBar,
    start: Instant,
    plain: bool,
    quiet: bool,
}

impl Bar {
    /// A bar of `total` steps; `quiet` prints nothing.
    pub fn new(total: u64, quiet: bool) -> Bar {
        let plain = !console_is_terminal();
        let bar = if quiet || plain {
            ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::hidden())
        } else {
            let b = ProgressBar::new(total);
            b.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] step {pos}/{len} {prefix:.bold} {wide_msg}",
                )
                .expect("a valid template"),
            );
            b.enable_steady_tick(Duration::from_millis(120));
            b
        };
        Bar {
            bar,
            start: Instant::now(),
            plain,
            quiet,
        }
    }

    /// Clear the bar (before the summary is printed).
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

fn console_is_terminal() -> bool {
    use std::io::IsTerminal as _;
    std::io::stderr().is_terminal()
}

impl Progress for Bar {
    fn step(&mut self, index: usize, total: usize, name: &str) {
        self.bar.set_length(total as u64);
        self.bar.set_position(index as u64);
        self.bar.set_prefix(name.to_string());
        if self.plain && !self.quiet {
            eprintln!(
                "[{:7.1} s] step {index}/{total}: {name}",
                self.start.elapsed().as_secs_f64()
            );
        }
    }

    fn doing(&mut self, what: &str) {
        self.bar.set_message(what.to_string());
        if self.plain && !self.quiet {
            eprintln!("[{:7.1} s]   {what}", self.start.elapsed().as_secs_f64());
        }
    }
}
