//! The raw Zenoh publish-subscribe ping-pong, the step number in the
//! ping's bytes 8..16 and the last ping's mark in byte 4.

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use hdrhistogram::Histogram;
use qrm_protocol::clock::monotonic_ns;
use zenoh::qos::Reliability;
use zenoh::sample::Locality;
use zenoh::Wait;

use super::hosts::Hosts;
use super::link_loop::free_port;
use super::session::ZenohSetup;
use crate::pace::{poll_wait, Pace};
use crate::raw::echo::{self, EchoError};
use crate::raw::{PingError, ServeError, PING, PONG};
use crate::summary::histogram;

/// A ping not answered within this is sent again: the echo side's
/// subscriber may not be matched yet \[ns\].
const RESEND_AFTER_NS: u64 = 50_000_000;

fn serve_err(e: impl std::fmt::Display) -> ServeError {
    ServeError::Zenoh(e.to_string())
}

fn ping_err(e: impl std::fmt::Display) -> PingError {
    PingError::Zenoh(e.to_string())
}

/// `qrm bench serve zenoh`: connects to `endpoint` and answers every new
/// ping of `name` until one marked last; `ready` is told `ready` once its
/// ports exist. `poll`: a busy poll instead of blocking receives.
pub fn serve(
    setup: &ZenohSetup,
    name: &str,
    endpoint: &str,
    poll: bool,
    ready: &mut dyn FnMut(&str),
) -> Result<(), ServeError> {
    let s = setup
        .session(Some(endpoint), None)
        .map_err(ServeError::Zenoh)?;
    let sub = s
        .declare_subscriber(format!("qrm-bench/{name}/ping"))
        .allowed_origin(Locality::Remote)
        .wait()
        .map_err(serve_err)?;
    let publ = s
        .declare_publisher(format!("qrm-bench/{name}/pong"))
        .allowed_destination(Locality::Remote)
        .reliability(Reliability::Reliable)
        .wait()
        .map_err(serve_err)?;
    ready("ready");
    let mut last = u64::MAX;
    let mut spins = 0;
    let mut out = [0u8; PONG];
    loop {
        let sample = if poll {
            match sub.try_recv().map_err(serve_err)? {
                Some(s) => s,
                None => {
                    poll_wait(true, &mut spins);
                    continue;
                }
            }
        } else {
            sub.recv().map_err(serve_err)?
        };
        spins = 0;
        let bytes = sample.payload().to_bytes();
        if bytes.len() < 16 {
            continue;
        }
        let step = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
        if step == last {
            continue;
        }
        last = step;
        out[..16].copy_from_slice(&bytes[..16]);
        publ.put(out.to_vec()).wait().map_err(serve_err)?;
        if bytes[4] != 0 {
            // Let the last pong leave before the session closes.
            std::thread::sleep(Duration::from_millis(100));
            return Ok(());
        }
    }
}

/// `n` round trips to a `qrm bench serve zenoh` of `qrm_exe` on host B,
/// this thread on host A, paced at `period_ns` (0: back to back); `poll`:
/// both sides busy-poll. The first and the last are not recorded.
pub fn ping(
    setup: &ZenohSetup,
    qrm_exe: &Path,
    name: &str,
    n: u64,
    poll: bool,
    period_ns: u64,
    hosts: Hosts,
) -> Result<Histogram<u64>, PingError> {
    let _on_a = hosts.run_here_on(0);
    let listen = format!("tcp/127.0.0.1:{}", free_port()?);
    let s = setup
        .session(None, Some(&listen))
        .map_err(PingError::Zenoh)?;
    let publ = s
        .declare_publisher(format!("qrm-bench/{name}/ping"))
        .allowed_destination(Locality::Remote)
        .reliability(Reliability::Reliable)
        .wait()
        .map_err(ping_err)?;
    let sub = s
        .declare_subscriber(format!("qrm-bench/{name}/pong"))
        .allowed_origin(Locality::Remote)
        .wait()
        .map_err(ping_err)?;
    let mut server = hosts
        .command(qrm_exe, 1)
        .args(["bench", "serve", "zenoh", "--name", name])
        .args(["--wait", echo::wait_flag(poll), "--endpoint", &listen])
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|source| EchoError::Spawn {
            kind: "zenoh".into(),
            source,
        })?;
    echo::first_line(&mut server)?;
    let mut h = histogram();
    let mut pace = Pace::new(period_ns);
    let mut buf = [0u8; PING];
    for i in 0..=n {
        pace.wait();
        buf[4] = u8::from(i == n);
        buf[8..16].copy_from_slice(&i.to_le_bytes());
        let t0 = monotonic_ns();
        // Resend until the echo side's subscriber is matched and answers.
        let mut sent_at = 0;
        let mut spins = 0;
        loop {
            if monotonic_ns() - sent_at > RESEND_AFTER_NS {
                publ.put(buf.to_vec()).wait().map_err(ping_err)?;
                sent_at = monotonic_ns();
            }
            let got = if poll {
                sub.try_recv().map_err(ping_err)?
            } else {
                sub.recv_timeout(Duration::from_millis(50))
                    .map_err(ping_err)?
            };
            match got {
                Some(r) => {
                    let b = r.payload().to_bytes();
                    if b.len() >= 16 && b[8..16] == i.to_le_bytes() {
                        break;
                    }
                }
                None => poll_wait(poll, &mut spins),
            }
        }
        if i > 0 && i < n {
            h.saturating_record(monotonic_ns() - t0);
        }
    }
    server.wait().map_err(EchoError::Io)?;
    Ok(h)
}
