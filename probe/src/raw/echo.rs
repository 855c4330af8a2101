//! The echo side's process: `qrm bench serve KIND`, started by the pinging
//! side, which reads its first line (ready, or the address to send to).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

/// Why the echo side could not be started or heard from.
#[derive(Debug, thiserror::Error)]
pub enum EchoError {
    /// The `qrm bench serve` process could not be started.
    #[error("cannot start the {kind} echo server: {source}")]
    Spawn {
        /// The transport: iox, udp, unix or zenoh.
        kind: String,
        /// What the system said.
        source: std::io::Error,
    },
    /// Its standard output was not piped to this process.
    #[error("server stdout")]
    NoStdout,
    /// Its first line could not be read, or it could not be waited for.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// `poll` or `event`: the echo side's `--wait`.
pub fn wait_flag(poll: bool) -> &'static str {
    if poll {
        "poll"
    } else {
        "event"
    }
}

/// Starts `qrm bench serve KIND --name NAME --wait poll|event` of `qrm_exe`.
pub fn spawn(qrm_exe: &Path, kind: &str, name: &str, poll: bool) -> Result<Child, EchoError> {
    Command::new(qrm_exe)
        .args([
            "bench",
            "serve",
            kind,
            "--name",
            name,
            "--wait",
            wait_flag(poll),
        ])
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|source| EchoError::Spawn {
            kind: kind.to_string(),
            source,
        })
}

/// The first line the echo side prints, trimmed: `ready` once its ports
/// exist, or the address of its socket.
pub fn first_line(child: &mut Child) -> Result<String, EchoError> {
    let out = child.stdout.take().ok_or(EchoError::NoStdout)?;
    let mut line = String::new();
    BufReader::new(out).read_line(&mut line)?;
    Ok(line.trim().to_string())
}
