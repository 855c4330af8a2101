//! What the commands share: the checks of a wait given by a flag, the
//! rover, the progress bar. A leaf: it uses no command. (The tables they print are crate
//! qrm-view's.)

use std::io::IsTerminal;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use qrm_plant::Params;

use super::args::RoverArg;

/// The longest wait a flag may ask for (one day) \[s\]: longer ones are
/// refused by name, not left to overflow a `Duration`.
pub const MAX_WAIT_S: f64 = 86_400.0;

/// Checks a wait given in seconds by flag `flag`: finite, in
/// \[0, MAX_WAIT_S\] (`zero_ok`) or (0, MAX_WAIT_S\].
pub fn check_wait_s(flag: &str, v: f64, zero_ok: bool) -> Result<()> {
    let above_zero = if zero_ok { v >= 0.0 } else { v > 0.0 };
    anyhow::ensure!(
        v.is_finite() && above_zero && v <= MAX_WAIT_S,
        "{flag} = {} is not allowed: must be in {}0, {MAX_WAIT_S}] s",
        qrm_plant::error::show_number(v),
        if zero_ok { "[" } else { "(" }
    );
    Ok(())
}

/// The rover parameters: the file given, or the paper's Table 1; and where
/// they came from.
pub fn load_rover(arg: &RoverArg) -> Result<(Params, String)> {
    match &arg.rover {
        Some(path) => Ok((
            Params::load(path).context("cannot use the rover file")?,
            path.display().to_string(),
        )),
        None => Ok((Params::TABLE1, "Table 1 (built in)".to_string())),
    }
}

/// A progress bar of `len` on standard error in indicatif's `template`;
/// hidden when standard error is no terminal.
pub fn progress_bar(len: u64, template: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}
