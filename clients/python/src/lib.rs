//! `qrm_client._native`: the Rust [`qrm_clients::PlantClient`] as a Python
//! extension module (PyO3), the fast backend of the `qrm_client` package.
//!
//! The hot path of a controller, `for s in client.samples(): client.send(torque_nm=...)`,
//! is one call into Rust each way: taking a sample copies its 208 bytes out of
//! the shared memory into a small immutable `Sample`, and `send` writes the
//! command with the Rust client. A lockstep wait polls with the GIL held for a
//! short while (the next sample follows the answer within microseconds), then
//! releases the GIL and waits in Rust, checking for Ctrl-C every 50 ms.

use std::time::{Duration, Instant};

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use pyo3::types::{PyByteArray, PyBytes, PyType};
use qrm_clients::{
    ClientError, PlantClient as RustClient, SampleWait, TuneError, Tuner as RustTuner,
};
use qrm_protocol::params::{param_flags, param_status, ParamRequest, ParamResponse};
use qrm_protocol::wire::{command_flags, sensor_flags, SensorSample, PROTOCOL_VERSION};

/// How long a lockstep or polling wait spins with the GIL held before it
/// releases the GIL and waits in Rust \[ns\].
const SPIN_WITH_GIL_NS: u64 = 50_000;
/// Longest wait without a look at Python's signals (Ctrl-C) \[ms\].
const SIGNAL_CHECK_MS: u64 = 50;

/// Moves a value into a closure that runs without the GIL on this same
/// thread: the client is not `Send`, but `Python::detach` runs the closure
/// synchronously on the calling thread, so it never changes threads.
struct SameThread<T>(T);
// SAFETY: see above; the value is only used on the thread that made it,
// and what the closure returns is handed back to that thread.
unsafe impl<T> Send for SameThread<T> {}
impl<T> SameThread<T> {
    // A method, so that the closure captures the whole wrapper, not its field.
    fn into_inner(self) -> T {
        self.0
    }
}

/// One sample of the plant (`qrm::SensorSampleV2`), read-only.
#[pyclass(frozen, module = "qrm_client", name = "Sample")]
#[derive(Clone, Copy)]
pub struct Sample {
    s: SensorSample,
}

macro_rules! sample_methods {
    ($($field:ident: $ty:ty),* $(,)?) => {
        /// The field names, in wire order.
        const SAMPLE_FIELDS: &[&str] = &[$(stringify!($field)),*];

        #[pymethods]
        impl Sample {
            $(
                #[getter]
                fn $field(&self) -> $ty {
                    self.s.$field
                }
            )*

            /// The 208 bytes of the sample as on the wire (for NumPy:
            /// `numpy.frombuffer(bytes(s), qrm_client.sample_dtype())[0]`).
            fn __bytes__<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
                PyBytes::new(py, sample_bytes(std::slice::from_ref(&self.s)))
            }

            /// The road source's owner, as one 128-bit iceoryx2 publisher id (0: none).
            #[getter]
            fn road_owner(&self) -> u128 {
                self.s.road_owner()
            }

            /// The damper source's owner, as one 128-bit iceoryx2 publisher id (0: none).
            #[getter]
            fn damper_owner(&self) -> u128 {
                self.s.damper_owner()
            }

            fn __repr__(&self) -> String {
                format!(
                    "Sample(step={}, flags={:#x}, z_m={}, beta_rad={}, z_dot_m_s={}, u_m={}, t_a_nm={})",
                    self.s.step, self.s.flags, self.s.z_m, self.s.beta_rad, self.s.z_dot_m_s,
                    self.s.u_m, self.s.t_a_nm
                )
            }
        }
    };
}

sample_methods! {
    version: u32, flags: u32, step: u64, sim_time_ns: u64, publish_time_ns: u64, dt_ns: u64,
    z_m: f64, beta_rad: f64, phi_rad: f64, z_dot_m_s: f64, beta_dot_rad_s: f64,
    phi_dot_rad_s: f64, delta_m: f64, z_ddot_m_s2: f64, fz_n: f64, fx_n: f64, u_m: f64,
    u_dot_m_s: f64, t_a_nm: f64, road_seq: u64, damper_seq: u64, overruns: u64,
    road_owner_lo: u64, road_owner_hi: u64, damper_owner_lo: u64, damper_owner_hi: u64,
    road_owner_pid: u32, damper_owner_pid: u32,
}

fn sample_bytes(s: &[SensorSample]) -> &[u8] {
    // SAFETY: SensorSample is repr(C), Copy, with no padding (pinned by the
    // protocol's layout tests), so its bytes are all initialized.
    unsafe { std::slice::from_raw_parts(s.as_ptr().cast::<u8>(), std::mem::size_of_val(s)) }
}

/// Raises the `qrm_client` exception named `name` (the same classes as the
/// pure-Python backend's, from `qrm_client._errors`).
fn raise(py: Python<'_>, name: &str, msg: String) -> PyErr {
    let class = py
        .import("qrm_client._errors")
        .and_then(|m| m.getattr(name))
        .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
    match class {
        Ok(class) => PyErr::from_type(class, msg),
        Err(e) => e,
    }
}

fn to_py(py: Python<'_>, e: ClientError) -> PyErr {
    let msg = e.to_string();
    match e {
        ClientError::Timeout(_) => raise(py, "Timeout", msg),
        ClientError::NotOwner { .. } => raise(py, "NotOwner", msg),
        ClientError::TakenOver { .. } => raise(py, "TakenOver", msg),
        ClientError::NoPlant { .. } => raise(py, "NoPlant", msg),
        _ => PyRuntimeError::new_err(msg),
    }
}

fn wait_mode(wait: &str) -> PyResult<SampleWait> {
    wait.parse()
        .map_err(|e: String| PyValueError::new_err(format!("wait: {e}")))
}

fn seconds(name: &str, s: f64) -> PyResult<Duration> {
    if s.is_finite() && s > 0.0 && s <= 1e6 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(PyValueError::new_err(format!(
            "{name} = {s} is not allowed: must be > 0 and <= 1e6 s"
        )))
    }
}

/// A connection to one plant instance: newest samples in, commands out.
///
/// `PlantClient(instance, node_name="qrm-py-client", connect_timeout_s=10.0,
/// take_over=False, iox_config=None, wait="hybrid", damper=True, road=False)`.
/// `wait`: `"poll"` (busy), `"event"` (asleep on `tick`), `"hybrid"` (lockstep
/// polls; realtime sleeps until shortly before the next sample is due, then
/// polls). `damper`/`road`: publish on that command service from the start
/// (a lockstep plant waits for its external sources' publishers); sending on
/// the other one opens its publisher at the first send.
#[pyclass(unsendable, module = "qrm_client")]
pub struct PlantClient {
    inner: RustClient,
    last: Option<SensorSample>,
    damper_on: bool,
    road_on: bool,
}

impl PlantClient {
    fn keep(&mut self, s: SensorSample) -> Sample {
        self.last = Some(s);
        Sample { s }
    }

    fn wait_for(&mut self, py: Python<'_>, timeout: Duration) -> PyResult<Sample> {
        if let Some(s) = self.inner.try_next_sample().map_err(|e| to_py(py, e))? {
            return Ok(self.keep(s));
        }
        let t0 = Instant::now();
        let polls = self.inner.wait() == SampleWait::Poll || self.inner.last_was_lockstep();
        if polls {
            while t0.elapsed() < Duration::from_nanos(SPIN_WITH_GIL_NS) {
                if let Some(s) = self.inner.try_next_sample().map_err(|e| to_py(py, e))? {
                    return Ok(self.keep(s));
                }
                std::hint::spin_loop();
            }
        }
        loop {
            let left = timeout.saturating_sub(t0.elapsed());
            if left.is_zero() {
                return Err(to_py(py, ClientError::Timeout(timeout)));
            }
            let chunk = left.min(Duration::from_millis(SIGNAL_CHECK_MS));
            let inner = SameThread(&mut self.inner);
            match py.detach(move || inner.into_inner().next_sample(chunk)) {
                Ok(s) => return Ok(self.keep(s)),
                Err(ClientError::Timeout(_)) => py.check_signals()?,
                Err(e) => return Err(to_py(py, e)),
            }
        }
    }

    fn answered(&self) -> PyResult<SensorSample> {
        self.last.ok_or_else(|| {
            PyRuntimeError::new_err(
                "no sample to answer yet: call next_sample() or iterate samples() first",
            )
        })
    }

    fn send_torque(
        &mut self,
        py: Python<'_>,
        s: &SensorSample,
        t_a_nm: f64,
        flags: u32,
    ) -> PyResult<()> {
        if !self.damper_on {
            self.inner.enable_damper().map_err(|e| to_py(py, e))?;
            self.damper_on = true;
        }
        self.inner
            .send_damper(s, t_a_nm, flags)
            .map_err(|e| to_py(py, e))
    }

    fn send_plate(
        &mut self,
        py: Python<'_>,
        s: &SensorSample,
        sim_time_ns: u64,
        u_m: f64,
        u_dot_m_s: f64,
    ) -> PyResult<()> {
        if !self.road_on {
            self.inner.enable_road().map_err(|e| to_py(py, e))?;
            self.road_on = true;
        }
        self.inner
            .send_road(s, sim_time_ns, u_m, u_dot_m_s)
            .map_err(|e| to_py(py, e))
    }
}

#[pymethods]
impl PlantClient {
    #[new]
    #[pyo3(signature = (instance, node_name="qrm-py-client", connect_timeout_s=10.0, take_over=false, iox_config=None, wait="hybrid", damper=true, road=false))]
    #[allow(clippy::too_many_arguments)] // Python's keyword arguments
    fn new(
        py: Python<'_>,
        instance: &str,
        node_name: &str,
        connect_timeout_s: f64,
        take_over: bool,
        iox_config: Option<std::path::PathBuf>,
        wait: &str,
        damper: bool,
        road: bool,
    ) -> PyResult<Self> {
        let wait = wait_mode(wait)?;
        let timeout = seconds("connect_timeout_s", connect_timeout_s)?;
        qrm_protocol::ports::quiet_iceoryx_logs();
        qrm_protocol::ports::use_iox_config(iox_config.as_deref())
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let (instance, node_name) = (instance.to_string(), node_name.to_string());
        let mut inner = py
            .detach(move || SameThread(RustClient::connect(&instance, &node_name, wait, timeout)))
            .into_inner()
            .map_err(|e| to_py(py, e))?;
        inner.set_take_over(take_over);
        // The publishers come up now: a lockstep plant starts only once its
        // external sources have one.
        if damper {
            inner.enable_damper().map_err(|e| to_py(py, e))?;
        }
        if road {
            inner.enable_road().map_err(|e| to_py(py, e))?;
        }
        Ok(PlantClient {
            inner,
            last: None,
            damper_on: damper,
            road_on: road,
        })
    }

    /// The newest sample with a step not returned before (the plant's last
    /// state comes once more, flagged FINAL). Raises `Timeout` after
    /// `timeout_s` without one, `NotOwner`/`TakenOver` when the plant does not
    /// apply this client's commands.
    #[pyo3(signature = (timeout_s=5.0))]
    fn next_sample(&mut self, py: Python<'_>, timeout_s: f64) -> PyResult<Sample> {
        let timeout = seconds("timeout_s", timeout_s)?;
        self.wait_for(py, timeout)
    }

    /// Every new sample until the plant's last (`FINAL`) one:
    /// `for s in client.samples(): client.send(torque_nm=...)`.
    ///
    /// With `batch=N` (a recorder, for data work): NumPy structured arrays
    /// of N consecutive samples each (dtype `sample_dtype()`), the last one
    /// shorter, read from a subscriber of its own (buffer 1024) that misses
    /// none as long as the recorder keeps up on average; a gap in `step`
    /// means it did not, and `recorder_missed` counts the samples lost.
    #[pyo3(signature = (timeout_s=5.0, batch=0))]
    fn samples(slf: Bound<'_, Self>, timeout_s: f64, batch: i64) -> PyResult<Py<PyAny>> {
        let py = slf.py();
        seconds("timeout_s", timeout_s)?;
        if batch != 0 {
            if batch < 1 {
                return Err(PyValueError::new_err(format!(
                    "batch = {batch} is not allowed: must be >= 1"
                )));
            }
            let batches = py.import("qrm_client._wire")?.getattr("native_batches")?;
            return Ok(batches.call1((slf, batch, timeout_s))?.unbind());
        }
        let iter = Samples {
            client: slf.unbind(),
            timeout: Duration::from_secs_f64(timeout_s),
            done: false,
        };
        Ok(Py::new(py, iter)?.into_any())
    }

    /// Recorder: up to `n` consecutive samples as the bytes of `n` wire
    /// samples, and whether the last one is the plant's final one.
    #[pyo3(signature = (n, timeout_s=5.0))]
    fn _record<'py>(
        &mut self,
        py: Python<'py>,
        n: usize,
        timeout_s: f64,
    ) -> PyResult<(Bound<'py, PyByteArray>, bool)> {
        let timeout = seconds("timeout_s", timeout_s)?;
        let mut out = vec![SensorSample::default(); n];
        let inner = SameThread((&mut self.inner, &mut out));
        let (got, last) = py
            .detach(move || {
                let (client, out) = inner.into_inner();
                client.record_into(out, timeout)
            })
            .map_err(|e| to_py(py, e))?;
        Ok((PyByteArray::new(py, sample_bytes(&out[..got])), last))
    }

    /// Answers the last sample returned: a damper torque \[N m\], and/or a
    /// plate position \[m\] and velocity \[m/s\] at `sim_time_ns` (default:
    /// the step the answer acts over, the sample's own in lockstep, the
    /// next in realtime, later by an injected delay).
    #[pyo3(signature = (torque_nm=None, u_m=None, u_dot_m_s=0.0, sim_time_ns=None, flags=0))]
    fn send(
        &mut self,
        py: Python<'_>,
        torque_nm: Option<f64>,
        u_m: Option<f64>,
        u_dot_m_s: f64,
        sim_time_ns: Option<u64>,
        flags: u32,
    ) -> PyResult<()> {
        let s = self.answered()?;
        if let Some(t) = torque_nm {
            self.send_torque(py, &s, t, flags)?;
        }
        if let Some(u) = u_m {
            let (road_delay, _) = sensor_flags::delay_steps(s.flags);
            let lead = u64::from(s.flags & sensor_flags::LOCKSTEP == 0) + u64::from(road_delay);
            let at = sim_time_ns.unwrap_or(s.sim_time_ns + lead * s.dt_ns);
            self.send_plate(py, &s, at, u, u_dot_m_s)?;
        }
        Ok(())
    }

    /// A torque answering `answers` (a sample this client returned).
    #[pyo3(signature = (answers, t_a_nm, flags=0))]
    fn send_damper(
        &mut self,
        py: Python<'_>,
        answers: &Sample,
        t_a_nm: f64,
        flags: u32,
    ) -> PyResult<()> {
        self.send_torque(py, &answers.s, t_a_nm, flags)
    }

    /// A plate command answering `answers`: `u_m` at sim time `sim_time_ns`.
    fn send_road(
        &mut self,
        py: Python<'_>,
        answers: &Sample,
        sim_time_ns: u64,
        u_m: f64,
        u_dot_m_s: f64,
    ) -> PyResult<()> {
        self.send_plate(py, &answers.s, sim_time_ns, u_m, u_dot_m_s)
    }

    /// Asks the plant to trip its e-stop (obeyed from any publisher).
    fn estop(&mut self, py: Python<'_>) -> PyResult<()> {
        let s = self.answered()?;
        if !self.damper_on && !self.road_on {
            self.inner.enable_damper().map_err(|e| to_py(py, e))?;
            self.damper_on = true;
        }
        self.inner.send_estop(&s).map_err(|e| to_py(py, e))
    }

    /// This client's own cost per step: from taking a sample to sending the
    /// command answering it, at quantile `q` (0..=1) \[ns\]; 0 before any.
    fn reaction_ns(&self, q: f64) -> PyResult<u64> {
        quantile(self.inner.reaction(), q)
    }

    /// Sample age when taken (now - the plant's publish time) at quantile `q` \[ns\].
    fn sample_age_ns(&self, q: f64) -> PyResult<u64> {
        quantile(self.inner.sample_age(), q)
    }

    /// Samples the recorder (`samples(batch=N)`) missed so far, from the
    /// gaps in `step`: 0 when it kept up.
    #[getter]
    fn recorder_missed(&self) -> u64 {
        self.inner.recorder_missed()
    }

    /// `"native"`: this backend.
    #[getter]
    fn backend(&self) -> &'static str {
        "native"
    }
}

fn quantile(h: &hdrhistogram::Histogram<u64>, q: f64) -> PyResult<u64> {
    if !(0.0..=1.0).contains(&q) {
        return Err(PyValueError::new_err(format!(
            "q = {q} is not allowed: must be in 0..=1"
        )));
    }
    Ok(h.value_at_quantile(q))
}

/// The iterator of `PlantClient.samples()`.
#[pyclass(unsendable, module = "qrm_client")]
pub struct Samples {
    client: Py<PlantClient>,
    timeout: Duration,
    done: bool,
}

#[pymethods]
impl Samples {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__(&mut self, py: Python<'_>) -> PyResult<Option<Sample>> {
        if self.done {
            return Ok(None);
        }
        let s = self
            .client
            .bind(py)
            .borrow_mut()
            .wait_for(py, self.timeout)?;
        self.done = s.s.flags & sensor_flags::FINAL != 0;
        Ok(Some(s))
    }
}

fn tune_err(py: Python<'_>, e: TuneError) -> PyErr {
    let msg = e.to_string();
    match e {
        TuneError::Timeout(_) => raise(py, "Timeout", msg),
        TuneError::NoPlant { .. } => raise(py, "NoPlant", msg),
        // The plant's own reason, as the pure backend gives it.
        TuneError::Refused(r) => raise(
            py,
            "Refused",
            format!("{} ({})", r.reason(), param_status::name(r.status)),
        ),
        _ => PyRuntimeError::new_err(msg),
    }
}

/// The answer as a dict: name, value, previous, unit, min, max, step (the
/// first step a change acts over), status, reason, changes, tighter_only.
fn answer_dict<'py>(py: Python<'py>, r: &ParamResponse) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", r.name())?;
    d.set_item("value", r.value)?;
    d.set_item("previous", r.previous)?;
    d.set_item("unit", r.unit())?;
    d.set_item("min", r.min)?;
    d.set_item("max", r.max)?;
    d.set_item("step", r.step)?;
    d.set_item("status", param_status::name(r.status))?;
    d.set_item("reason", r.reason())?;
    d.set_item("changes", r.changes)?;
    d.set_item("tighter_only", r.tighter_only == 1)?;
    d.set_item("index", r.index)?;
    d.set_item("count", r.count)?;
    Ok(d)
}

fn accepted<'py>(py: Python<'py>, r: ParamResponse) -> PyResult<Bound<'py, PyDict>> {
    if r.ok() {
        answer_dict(py, &r)
    } else {
        Err(tune_err(py, TuneError::Refused(Box::new(r))))
    }
}

/// Live tuning of a running plant (`qrm/<instance>/params`).
///
/// `Tuner(instance, timeout_s=5.0, iox_config=None)`; `set(name, value,
/// allow_looser=False)` returns the answer as a dict (its `step`: the first
/// step the change acts over) or raises `qrm_client.Refused` with the
/// plant's reason; `get(name)`, `list()`; `submit(...)` sends without
/// waiting (a lockstep controller submits, answers its sample, and the
/// change acts from the next step).
#[pyclass(unsendable, module = "qrm_client")]
pub struct Tuner {
    inner: RustTuner,
    timeout: Duration,
}

/// A request sent by `Tuner.submit`, not yet answered.
#[pyclass(unsendable, module = "qrm_client")]
pub struct PendingTune {
    inner: qrm_clients::tuner::Submitted,
}

#[pymethods]
impl PendingTune {
    /// The answer as a dict, or None if it has not come.
    fn poll<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.inner.poll().map(|r| answer_dict(py, &r)).transpose()
    }

    /// Waits up to `timeout_s` for the answer; raises `Refused` if refused.
    #[pyo3(signature = (timeout_s=5.0))]
    fn wait<'py>(&self, py: Python<'py>, timeout_s: f64) -> PyResult<Bound<'py, PyDict>> {
        let t = seconds("timeout_s", timeout_s)?;
        let r = self.inner.wait(t).map_err(|e| tune_err(py, e))?;
        accepted(py, r)
    }
}

#[pymethods]
impl Tuner {
    #[new]
    #[pyo3(signature = (instance, timeout_s=5.0, iox_config=None))]
    fn new(
        py: Python<'_>,
        instance: &str,
        timeout_s: f64,
        iox_config: Option<std::path::PathBuf>,
    ) -> PyResult<Tuner> {
        let timeout = seconds("timeout_s", timeout_s)?;
        qrm_protocol::ports::quiet_iceoryx_logs();
        qrm_protocol::ports::use_iox_config(iox_config.as_deref())
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let instance = instance.to_string();
        let inner = py
            .detach(move || SameThread(RustTuner::connect(&instance, timeout)))
            .into_inner()
            .map_err(|e| tune_err(py, e))?;
        Ok(Tuner { inner, timeout })
    }

    /// Changes `name` to `value` from the plant's next step boundary.
    #[pyo3(signature = (name, value, allow_looser=false))]
    fn set<'py>(
        &mut self,
        py: Python<'py>,
        name: &str,
        value: f64,
        allow_looser: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let flags = if allow_looser {
            param_flags::ALLOW_LOOSER
        } else {
            0
        };
        let inner = SameThread(&mut self.inner);
        let req = ParamRequest::set(name, value, flags, 0);
        let r = py
            .detach(move || SameThread(inner.into_inner().request(req)))
            .into_inner()
            .map_err(|e| tune_err(py, e))?;
        accepted(py, r)
    }

    /// Sends the change without waiting for the answer.
    #[pyo3(signature = (name, value, allow_looser=false))]
    fn submit(
        &mut self,
        py: Python<'_>,
        name: &str,
        value: f64,
        allow_looser: bool,
    ) -> PyResult<PendingTune> {
        let flags = if allow_looser {
            param_flags::ALLOW_LOOSER
        } else {
            0
        };
        let inner = self
            .inner
            .submit(ParamRequest::set(name, value, flags, 0))
            .map_err(|e| tune_err(py, e))?;
        Ok(PendingTune { inner })
    }

    /// The current value of `name`, with its unit and range.
    fn get<'py>(&mut self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyDict>> {
        let inner = SameThread(&mut self.inner);
        let req = ParamRequest::get(name, 0);
        let r = py
            .detach(move || SameThread(inner.into_inner().request(req)))
            .into_inner()
            .map_err(|e| tune_err(py, e))?;
        accepted(py, r)
    }

    /// Every tunable parameter (dicts as `get` returns).
    fn list<'py>(&mut self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let inner = SameThread(&mut self.inner);
        let all = py
            .detach(move || SameThread(inner.into_inner().list()))
            .into_inner()
            .map_err(|e| tune_err(py, e))?;
        all.iter().map(|r| answer_dict(py, r)).collect()
    }

    /// The timeout of each request \[s\].
    #[getter]
    fn timeout_s(&self) -> f64 {
        self.timeout.as_secs_f64()
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PlantClient>()?;
    m.add_class::<Tuner>()?;
    m.add_class::<PendingTune>()?;
    m.add_class::<Sample>()?;
    m.add_class::<Samples>()?;
    m.add("PROTOCOL_VERSION", PROTOCOL_VERSION)?;
    m.add("SAMPLE_FIELDS", SAMPLE_FIELDS.to_vec())?;
    m.add("SAMPLE_BYTES", std::mem::size_of::<SensorSample>())?;
    m.add("TAKE_OVER", command_flags::TAKE_OVER)?;
    Ok(())
}
