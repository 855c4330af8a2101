//! A Zenoh session configured as `qrm link` configures its own.

use zenoh::Wait;

/// How `qrm link` configures Zenoh and words its errors, handed in by the
/// binary that owns the link: the benches' sessions are the link's.
#[derive(Debug, Clone, Copy)]
pub struct ZenohSetup {
    /// A configuration with these `connect` and `listen` endpoints; what
    /// is wrong with them, as text.
    pub config: fn(connect: &[String], listen: &[String]) -> Result<zenoh::Config, String>,
    /// A Zenoh error as a user reads it.
    pub reason: fn(&dyn std::fmt::Display) -> String,
}

impl ZenohSetup {
    /// A session connecting to `connect` or listening on `listen`; why not, as text.
    pub fn session(
        &self,
        connect: Option<&str>,
        listen: Option<&str>,
    ) -> Result<zenoh::Session, String> {
        let connect: Vec<String> = connect.map(String::from).into_iter().collect();
        let listen: Vec<String> = listen.map(String::from).into_iter().collect();
        let config = (self.config)(&connect, &listen)?;
        zenoh::open(config)
            .wait()
            .map_err(|e| format!("zenoh session: {}", (self.reason)(&e)))
    }
}
