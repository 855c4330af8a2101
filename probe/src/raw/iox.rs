//! The raw iceoryx2 ping-pong: two latest-value services
//! `qrm-bench/<name>/{ping,pong}`, the plant's and a controller's sends as
//! they make them (the next chunk loaned between round trips).

use std::path::Path;

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use qrm_protocol::clock::monotonic_ns;
use qrm_protocol::ports::{send_and_loan_next, send_in};
use qrm_protocol::wire::{DamperCommand, SensorSample, PROTOCOL_VERSION};

use super::echo;
use super::error::{PingError, ServeError};
use crate::pace::{poll_wait, Pace};
use crate::summary::histogram;

/// A ping not answered within this is sent again: the echo side's
/// subscriber may not be connected yet \[ns\].
const RESEND_AFTER_NS: u64 = 50_000_000;

type Factory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// A latest-value service `qrm-bench/<name>/<leg>` of `T`.
fn latest_value<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    leg: &str,
) -> Result<Factory<T>, String> {
    let service = format!("qrm-bench/{name}/{leg}");
    node.service_builder(&service.as_str().try_into().map_err(|e| format!("{e:?}"))?)
        .publish_subscribe::<T>()
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| format!("{e:?}"))
}

/// The ping (sample-sized) and pong (command-sized) services.
fn services(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<(Factory<SensorSample>, Factory<DamperCommand>), String> {
    Ok((
        latest_value(node, name, "ping")?,
        latest_value(node, name, "pong")?,
    ))
}

/// `qrm bench serve iox`: answers every new ping of `name` with a pong
/// (busy-polling) until a ping with a non-zero `flags`; `ready` is told
/// `ready` once the ports exist.
pub fn serve(name: &str, ready: &mut dyn FnMut(&str)) -> Result<(), ServeError> {
    let node = qrm_protocol::ports::node(&format!("qrm-bench-echo-{}", std::process::id()))?;
    let (ping, pong) = services(&node, name).map_err(ServeError::Port)?;
    let sub = ping
        .subscriber_builder()
        .create()
        .map_err(|e| ServeError::Port(format!("{e:?}")))?;
    let publ = pong
        .publisher_builder()
        .create()
        .map_err(|e| ServeError::Port(format!("{e:?}")))?;
    ready("ready");
    let mut last = u64::MAX;
    let mut spins = 0;
    let mut next = None;
    loop {
        let Some(s) = sub
            .receive()
            .map_err(|e| ServeError::Port(format!("{e:?}")))?
        else {
            poll_wait(true, &mut spins);
            continue;
        };
        let p = *s.payload();
        if p.step == last {
            continue;
        }
        spins = 0;
        last = p.step;
        let c = DamperCommand {
            version: PROTOCOL_VERSION,
            answers_step: p.step,
            seq: p.step + 1,
            ..Default::default()
        };
        send_and_loan_next(&publ, &mut next, c).map_err(ServeError::Port)?;
        if p.flags != 0 {
            return Ok(());
        }
    }
}

/// `n` round trips to a `qrm bench serve iox` of `qrm_exe` under `name`,
/// paced at `period_ns` (0: back to back); `poll`: the echo side polls.
/// The first and the last (which stops the echo side) are not recorded.
pub fn ping(
    qrm_exe: &Path,
    name: &str,
    n: u64,
    poll: bool,
    period_ns: u64,
) -> Result<Histogram<u64>, PingError> {
    let node = qrm_protocol::ports::node(&format!("qrm-bench-ping-{}", std::process::id()))?;
    let (ping, pong) = services(&node, name).map_err(PingError::Port)?;
    let publ = ping
        .publisher_builder()
        .create()
        .map_err(|e| PingError::Port(format!("{e:?}")))?;
    let sub = pong
        .subscriber_builder()
        .create()
        .map_err(|e| PingError::Port(format!("{e:?}")))?;
    let mut server = echo::spawn(qrm_exe, "iox", name, poll)?;
    echo::first_line(&mut server)?;
    let mut h = histogram();
    let mut pace = Pace::new(period_ns);
    let mut next = None;
    for i in 0..=n {
        pace.wait();
        let mut s = SensorSample::new();
        s.step = i;
        s.flags = u32::from(i == n);
        let t0 = monotonic_ns();
        // Resend until the echo side's subscriber is connected and answers.
        let mut sent_at = 0;
        let mut spins = 0;
        loop {
            if monotonic_ns() - sent_at > RESEND_AFTER_NS {
                send_in(&publ, next.take(), s).map_err(PingError::Port)?;
                sent_at = monotonic_ns();
            }
            match sub
                .receive()
                .map_err(|e| PingError::Port(format!("{e:?}")))?
            {
                Some(r) if r.payload().answers_step == i => break,
                _ => poll_wait(true, &mut spins),
            }
        }
        if i > 0 && i < n {
            h.saturating_record(monotonic_ns() - t0);
        }
        // Raw at its best, as the plant publishes: the next chunk loaned
        // between round trips.
        next = publ.loan_uninit().ok();
    }
    server.wait().map_err(echo::EchoError::Io)?;
    Ok(h)
}
