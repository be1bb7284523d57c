//! The progress bar of `fit`, on stderr, drawn only when stderr is a terminal.

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use lfm_kernel::{FitProgress as Progress, FitStage as Stage};

/// Renders the fit observer's reports: restart, iteration, log-likelihood, relative
/// improvement and elapsed time.
pub struct FitProgress {
    bar: ProgressBar,
    n_init: usize,
    max_init: usize,
    restart: Option<usize>,
    stage: Option<Stage>,
}

impl FitProgress {
    /// A bar of `max_iter` iterations per restart (hidden when stderr is not a terminal).
    pub fn new(n_init: usize, max_init: usize, max_iter: usize) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let target = if terminal {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        let bar = ProgressBar::with_draw_target(Some(max_iter as u64), target);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix} [{elapsed_precise}] {bar:24} iteration {pos}/{len} {msg}",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(format!("restart 1/{n_init}"));
        bar.set_message("initialising");
        if terminal {
            bar.enable_steady_tick(Duration::from_millis(250));
        }
        Self {
            bar,
            n_init,
            max_init,
            restart: None,
            stage: None,
        }
    }

    /// One report of the fit.
    pub fn update(&mut self, p: &Progress) {
        if self.restart != Some(p.restart) || self.stage != Some(p.stage) {
            self.restart = Some(p.restart);
            self.stage = Some(p.stage);
            let restart = if p.restart < self.n_init {
                format!("restart {}/{}", p.restart + 1, self.n_init)
            } else {
                format!(
                    "restart {} of at most {} (confirming the best)",
                    p.restart + 1,
                    self.max_init
                )
            };
            self.bar.set_prefix(match p.stage {
                Stage::FixedStart => format!("{restart}, fixed-length start"),
                _ => restart,
            });
        }
        self.bar.set_position(p.iteration as u64);
        self.bar.set_message(match p.relative_improvement {
            Some(r) => format!(
                "log-likelihood {:.4}, improvement {r:.2e}",
                p.log_likelihood
            ),
            None => format!("log-likelihood {:.4}", p.log_likelihood),
        });
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
