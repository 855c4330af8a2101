//! The raw socket ping-pongs: UDP over loopback and a Unix datagram socket,
//! the step number in the ping's bytes 8..16 and the last ping's mark in
//! byte 4.

use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::Path;

use hdrhistogram::Histogram;
use qrm_protocol::clock::monotonic_ns;

use super::echo;
use super::error::{PingError, ServeError};
use super::{PING, PONG};
use crate::pace::{poll_wait, Pace};
use crate::summary::histogram;

/// The socket of a ping-pong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Socket {
    /// UDP over loopback.
    Udp,
    /// A Unix datagram socket in the temporary folder.
    Unix,
}

impl Socket {
    /// Its name as `qrm bench serve` takes it.
    pub fn name(self) -> &'static str {
        match self {
            Socket::Udp => "udp",
            Socket::Unix => "unix",
        }
    }
}

/// `qrm bench serve udp`: echoes each datagram's first pong-sized bytes
/// until one is marked last; `ready` is told the socket's address.
/// `poll`: non-blocking receives in a busy poll.
pub fn serve_udp(poll: bool, ready: &mut dyn FnMut(&str)) -> Result<(), ServeError> {
    let sock = UdpSocket::bind("127.0.0.1:0")?;
    sock.set_nonblocking(poll)?;
    ready(&sock.local_addr()?.to_string());
    let mut buf = [0u8; PING];
    let mut spins = 0;
    loop {
        match sock.recv_from(&mut buf) {
            Ok((n, from)) => {
                spins = 0;
                sock.send_to(&buf[..PONG.min(n)], from)?;
                if buf[4] != 0 {
                    return Ok(());
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => poll_wait(true, &mut spins),
            Err(e) => return Err(e.into()),
        }
    }
}

/// `qrm bench serve unix`: as [`serve_udp`], on the socket
/// `qrm-bench-<name>.sock` in the temporary folder (removed at the end).
pub fn serve_unix(name: &str, poll: bool, ready: &mut dyn FnMut(&str)) -> Result<(), ServeError> {
    let path = std::env::temp_dir().join(format!("qrm-bench-{name}.sock"));
    let _ = std::fs::remove_file(&path);
    let sock = UnixDatagram::bind(&path)?;
    sock.set_nonblocking(poll)?;
    ready(&path.display().to_string());
    let mut buf = [0u8; PING];
    let mut spins = 0;
    loop {
        match sock.recv_from(&mut buf) {
            Ok((n, from)) => {
                spins = 0;
                if let Some(p) = from.as_pathname() {
                    sock.send_to(&buf[..PONG.min(n)], p)?;
                }
                if buf[4] != 0 {
                    let _ = std::fs::remove_file(&path);
                    return Ok(());
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => poll_wait(true, &mut spins),
            Err(e) => return Err(e.into()),
        }
    }
}

type SendFn = Box<dyn Fn(&[u8]) -> std::io::Result<usize>>;
type RecvFn = Box<dyn Fn(&mut [u8]) -> std::io::Result<usize>>;

/// The pinging side's socket, connected to the echo side's `addr`: its
/// send and its receive (a Unix socket is bound to `mine`).
fn connect(kind: Socket, addr: &str, mine: &Path, poll: bool) -> std::io::Result<(SendFn, RecvFn)> {
    Ok(if kind == Socket::Udp {
        let udp = std::rc::Rc::new(UdpSocket::bind("127.0.0.1:0")?);
        udp.connect(addr)?;
        udp.set_nonblocking(poll)?;
        let (a, b) = (udp.clone(), udp);
        (Box::new(move |d| a.send(d)), Box::new(move |d| b.recv(d)))
    } else {
        let _ = std::fs::remove_file(mine);
        let unix = std::rc::Rc::new(UnixDatagram::bind(mine)?);
        unix.connect(addr)?;
        unix.set_nonblocking(poll)?;
        let (a, b) = (unix.clone(), unix);
        (Box::new(move |d| a.send(d)), Box::new(move |d| b.recv(d)))
    })
}

/// `n` round trips over `kind` to a `qrm bench serve` of `qrm_exe` under
/// `name`, paced at `period_ns` (0: back to back); `poll`: both sides
/// busy-poll non-blocking sockets. The first and the last are not recorded.
pub fn ping(
    qrm_exe: &Path,
    kind: Socket,
    name: &str,
    n: u64,
    poll: bool,
    period_ns: u64,
) -> Result<Histogram<u64>, PingError> {
    let mut server = echo::spawn(qrm_exe, kind.name(), name, poll)?;
    let addr = echo::first_line(&mut server)?;
    let mut h = histogram();
    let mut pace = Pace::new(period_ns);
    let mut ping = [0u8; PING];
    let mut pong = [0u8; PING];
    let mine = std::env::temp_dir().join(format!("qrm-bench-{name}-client.sock"));
    let (send, recv) = connect(kind, &addr, &mine, poll)?;
    for i in 0..=n {
        pace.wait();
        ping[4] = u8::from(i == n);
        ping[8..16].copy_from_slice(&i.to_le_bytes());
        let t0 = monotonic_ns();
        send(&ping)?;
        let mut spins = 0;
        loop {
            match recv(&mut pong) {
                Ok(_) => break,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => poll_wait(true, &mut spins),
                Err(e) => return Err(e.into()),
            }
        }
        if i > 0 && i < n {
            h.saturating_record(monotonic_ns() - t0);
        }
    }
    server.wait().map_err(echo::EchoError::Io)?;
    let _ = std::fs::remove_file(&mine);
    Ok(h)
}
