//! `qrm link`: the flags of crate qrm-link's link across hosts.

use super::args::LinkArgs;

#[cfg(not(feature = "zenoh"))]
pub fn run(_: &LinkArgs) -> anyhow::Result<i32> {
    anyhow::bail!(
        "qrm link: this qrm was built without the `zenoh` feature; build it with \
         `cargo build --release --features zenoh` (README, \"Across hosts\")"
    )
}

/// Runs the link until a signal; exit status 0.
#[cfg(feature = "zenoh")]
pub fn run(a: &LinkArgs) -> anyhow::Result<i32> {
    use qrm_link::{ConfigPart, LinkError, LinkOptions};
    anyhow::ensure!(
        a.answer_window_us <= 1_000_000,
        "--answer-window-us = {} is not allowed: must be in [0, 1000000] us",
        a.answer_window_us
    );
    let options = LinkOptions {
        instance: &a.instance,
        zenoh_config: a.zenoh_config.as_deref(),
        connect: &a.connect,
        listen: &a.listen,
        answer_window: std::time::Duration::from_micros(a.answer_window_us),
        verbose: a.verbose,
    };
    let stop = qrm_bridge::signals::install();
    let report = qrm_link::run(&options, stop).map_err(|e| match e {
        LinkError::Config(c) => {
            let flag = match c.part() {
                ConfigPart::File => "--zenoh-config ",
                ConfigPart::Connect => "--connect ",
                ConfigPart::Listen => "--listen ",
                ConfigPart::Setting => "",
            };
            anyhow::anyhow!("{flag}{c}")
        }
        e => e.into(),
    })?;
    qrm_bridge::note!(
        "qrm link: stopped by {} after {} discovery and {} propagation failures",
        qrm_bridge::signals::received().unwrap_or("request"),
        report.discovery_failures,
        report.propagation_failures
    );
    Ok(0)
}
