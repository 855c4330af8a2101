//! [`Tuner`]: live tuning of a running plant over `qrm/<instance>/params`.
//!
//! ```no_run
//! use qrm_clients::Tuner;
//! # fn main() -> Result<(), qrm_clients::TuneError> {
//! let mut tuner = Tuner::connect("lab", std::time::Duration::from_secs(5))?;
//! let r = tuner.set("c_s_nm_rad", 12000.0)?;
//! println!("{} = {} {} from step {}", r.name(), r.value, r.unit(), r.step);
//! # Ok(())
//! # }
//! ```

use std::time::Duration;

use qrm_protocol::clock::monotonic_ns;
use qrm_protocol::params::{param_flags, param_status, ParamRequest, ParamResponse};
use qrm_protocol::ports::{ParamPort, ServiceError};

/// Why a tuning request has no accepted answer.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// Opening `params` failed.
    #[error("TuneError::Service: {0}")]
    Service(#[from] ServiceError),
    /// No plant appeared on the instance within the connect timeout.
    #[error("TuneError::NoPlant: no plant on instance `{instance}` within {waited_s} s")]
    NoPlant {
        /// The instance.
        instance: String,
        /// How long it waited.
        waited_s: f64,
    },
    /// The request could not be sent (the plant's queue for this client is full).
    #[error("TuneError::Send: {0}")]
    Send(String),
    /// No answer within the timeout (the plant stopped, or is between runs).
    #[error("TuneError::Timeout: no answer from the plant within {0:?}")]
    Timeout(Duration),
    /// The plant refused the request; nothing changed.
    #[error("TuneError::Refused: {} ({})", .0.reason(), param_status::name(.0.status))]
    Refused(Box<ParamResponse>),
}

/// A request sent and not yet answered ([`Tuner::submit`]).
pub struct Submitted {
    pending: qrm_protocol::ports::ParamPending,
}

impl Submitted {
    /// The answer, if it came.
    pub fn poll(&self) -> Option<ParamResponse> {
        self.pending.receive().ok().flatten().map(|r| *r.payload())
    }

    /// Waits up to `timeout` for the answer.
    pub fn wait(&self, timeout: Duration) -> Result<ParamResponse, TuneError> {
        let deadline = monotonic_ns() + timeout.as_nanos() as u64;
        loop {
            if let Some(r) = self.poll() {
                return Ok(r);
            }
            if monotonic_ns() > deadline {
                return Err(TuneError::Timeout(timeout));
            }
            // The plant answers in its slack, within a step or two: a short
            // sleep costs the answer nothing that matters and spares a core.
            std::thread::sleep(Duration::from_micros(50));
        }
    }
}

/// A client on a plant's `params` service.
pub struct Tuner {
    port: ParamPort,
    next_id: u64,
    timeout: Duration,
}

impl Tuner {
    /// Connects to `instance`, waiting up to `timeout` for its plant; each
    /// request then waits up to `timeout` for its answer.
    pub fn connect(instance: &str, timeout: Duration) -> Result<Tuner, TuneError> {
        let node_name = format!("qrm-tuner-{}", std::process::id());
        let port =
            qrm_protocol::ports::open_waiting(timeout, || ParamPort::open(instance, &node_name))
                .map_err(|e| match e {
                    ServiceError::NoPlant(_) => TuneError::NoPlant {
                        instance: instance.to_string(),
                        waited_s: timeout.as_secs_f64(),
                    },
                    e => e.into(),
                })?;
        Ok(Tuner {
            port,
            next_id: 1,
            timeout,
        })
    }

    /// Sends `req` (its `request_id` set here) without waiting for the
    /// answer: a lockstep controller sends it, answers its sample, and the
    /// plant takes the request at the next step (its change acting from the
    /// step after).
    pub fn submit(&mut self, mut req: ParamRequest) -> Result<Submitted, TuneError> {
        req.request_id = self.next_id;
        self.next_id += 1;
        let pending = self
            .port
            .client
            .send_copy(req)
            .map_err(|e| TuneError::Send(format!("{e:?}")))?;
        Ok(Submitted { pending })
    }

    /// Sends `req` and returns the plant's answer, accepted or not.
    pub fn request(&mut self, req: ParamRequest) -> Result<ParamResponse, TuneError> {
        let timeout = self.timeout;
        self.submit(req)?.wait(timeout)
    }

    fn accepted(r: ParamResponse) -> Result<ParamResponse, TuneError> {
        if r.ok() {
            Ok(r)
        } else {
            Err(TuneError::Refused(Box::new(r)))
        }
    }

    /// The current value of `name` (with its unit and range).
    pub fn get(&mut self, name: &str) -> Result<ParamResponse, TuneError> {
        let r = self.request(ParamRequest::get(name, 0))?;
        Tuner::accepted(r)
    }

    /// Changes `name` to `value` from the plant's next step boundary; the
    /// answer says from which step.
    pub fn set(&mut self, name: &str, value: f64) -> Result<ParamResponse, TuneError> {
        let r = self.request(ParamRequest::set(name, value, 0, 0))?;
        Tuner::accepted(r)
    }

    /// As [`Tuner::set`], letting a safety limit become looser.
    pub fn set_looser(&mut self, name: &str, value: f64) -> Result<ParamResponse, TuneError> {
        let r = self.request(ParamRequest::set(name, value, param_flags::ALLOW_LOOSER, 0))?;
        Tuner::accepted(r)
    }

    /// Every tunable parameter with its value, unit and range.
    pub fn list(&mut self) -> Result<Vec<ParamResponse>, TuneError> {
        let first = Tuner::accepted(self.request(ParamRequest::list(0, 0))?)?;
        let mut all = vec![first];
        for i in 1..first.count {
            all.push(Tuner::accepted(self.request(ParamRequest::list(i, 0))?)?);
        }
        Ok(all)
    }
}
