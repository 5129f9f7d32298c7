//! The live line every long subcommand shows: a progress bar over the run's
//! steps and a message saying what it is doing (indicatif, on stderr; plain
//! lines when stderr is not a terminal, so CI logs stay readable).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use bpc_harness::commission::Progress;

/// A bar over the steps of a run.
pub struct Bar {
    bar: ProgressBar,
    plain: bool,
}

impl Bar {
    /// A bar on stderr.
    pub fn new() -> Bar {
        let plain = !std::io::IsTerminal::is_terminal(&std::io::stderr());
        let bar = if plain {
            ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::hidden())
        } else {
            let b = ProgressBar::new(0);
            b.set_style(
                ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:24} {pos}/{len} {prefix}: {wide_msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b.enable_steady_tick(std::time::Duration::from_millis(120));
            b
        };
        Bar { bar, plain }
    }

    /// Clear the bar (before the final summary is printed).
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Progress for Bar {
    fn step(&mut self, index: usize, total: usize, name: &str) {
        self.bar.set_length(total as u64);
        self.bar.set_position(index as u64);
        self.bar.set_prefix(name.to_string());
        if self.plain {
            eprintln!("[{}/{total}] {name}", index + 1);
        }
    }

    fn doing(&mut self, what: &str) {
        self.bar.set_message(what.to_string());
        if self.plain {
            eprintln!("      {what}");
        }
    }
}
