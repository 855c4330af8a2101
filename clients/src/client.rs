//! `PlantClient`: the controller side of one plant instance.

use std::time::Duration;

use hdrhistogram::Histogram;
use qrm_plant::State;
use qrm_protocol::clock::{
    monotonic_ns, spin_after_wait_ns, Clock, MonotonicClock, SPIN_BEFORE_YIELD_NS,
};
use qrm_protocol::histogram::HIGHEST_NS;
use qrm_protocol::ports::{
    listener_timeout, send_and_loan_next, ClientPorts, Loan, Pub, ServiceError, Sub,
};
use qrm_protocol::wire::{
    command_flags, sensor_flags, DamperCommand, RoadCommand, SensorSample, OWNERSHIP_GRACE_SAMPLES,
    PROTOCOL_VERSION,
};

/// How a client waits for the next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleWait {
    /// Busy-poll the subscriber (lowest latency; takes a core, yields when starved).
    Poll,
    /// Sleep on the `tick` event (no CPU while waiting; the OS's wake-up latency).
    Event,
    /// Realtime: sleep until `margin_ns` before the next sample is due (the
    /// plant's rate is known), then poll. Lockstep (the sample's `LOCKSTEP`
    /// flag): poll, since the next sample follows the answer at once.
    Hybrid {
        /// How long before the due time to start polling \[ns\].
        margin_ns: u64,
    },
}

impl std::str::FromStr for SampleWait {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "poll" => Ok(SampleWait::Poll),
            "event" => Ok(SampleWait::Event),
            "hybrid" => Ok(SampleWait::Hybrid { margin_ns: 150_000 }),
            _ => Err(format!(
                "`{s}` is not a wait mode: one of poll, event, hybrid"
            )),
        }
    }
}

/// When a hybrid wait stops sleeping: `margin_ns` before the next sample
/// is due, a period after the last one (published at `publish_ns` on the
/// plant's clock, taken at `received_ns` on ours).
///
/// The plant's clock is ours only on one host (or hosts whose clocks are
/// kept in step): then the last sample came within a period of its
/// publication, and the publication times the next one best. Across hosts
/// without that, `publish_ns` means nothing here (a plant's clock ahead of
/// ours would have the wait sleep to its timeout), and the next sample is
/// due a period after we took the last.
fn hybrid_wake_ns(publish_ns: u64, received_ns: u64, dt_ns: u64, margin_ns: u64) -> u64 {
    let same_clock = publish_ns <= received_ns && received_ns - publish_ns < dt_ns;
    let last = if same_clock { publish_ns } else { received_ns };
    (last + dt_ns).saturating_sub(margin_ns)
}

/// Why a client call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Setting up the services failed.
    #[error("ClientError::Service: {0}")]
    Service(#[from] ServiceError),
    /// No plant appeared on the instance within the connect timeout.
    #[error("ClientError::NoPlant: no plant on instance `{instance}` within {waited_s} s")]
    NoPlant {
        /// The instance.
        instance: String,
        /// How long it waited.
        waited_s: f64,
    },
    /// No new sample within the timeout: the plant stopped or is stalled.
    #[error("ClientError::Timeout: no new sample within {0:?}")]
    Timeout(Duration),
    /// A sample with another protocol version.
    #[error("ClientError::WrongVersion: the plant speaks protocol version {0}, this client {PROTOCOL_VERSION}")]
    WrongVersion(u32),
    /// Sending failed.
    #[error("ClientError::Send: {0}")]
    Send(String),
    /// The plant does not apply this client's commands: another publisher
    /// owns the source, or none does (the plant drops them).
    #[error("ClientError::NotOwner: the plant has not applied this client's commands on cmd/{service} for {samples} samples: {}", not_owner_reason(*.owner_pid))]
    NotOwner {
        /// `road` or `damper`.
        service: &'static str,
        /// The owner's process (0: no owner).
        owner_pid: u32,
        /// Samples waited since this client's first command.
        samples: u64,
    },
    /// Another publisher took the source over (`--take-over`).
    #[error("ClientError::TakenOver: {} took cmd/{service} over from this client; its commands are applied from now on, not this client's", process(*.by_pid))]
    TakenOver {
        /// `road` or `damper`.
        service: &'static str,
        /// The new owner's process (0: not known).
        by_pid: u32,
    },
}

fn process(pid: u32) -> String {
    match pid {
        0 => "another publisher (process not known)".into(),
        p => format!("process {p}"),
    }
}

fn not_owner_reason(pid: u32) -> String {
    match pid {
        0 => "no publisher owns the source, so the plant drops them (is the source internal in this run? \
              a wrong protocol version? see the plant's summary.json counts)"
            .into(),
        p => format!(
            "process {p} owns the source; stop it, or take the source over with --take-over"
        ),
    }
}

/// Whether this client's commands on one source are the ones applied, as the
/// samples' owner fields say.
#[derive(Debug, Clone, Copy, Default)]
struct OwnerWatch {
    /// This client's publisher id (0: not publishing on the source).
    me: u128,
    /// A command was sent.
    sent: bool,
    /// The first and the newest `seq` sent (0: none).
    first_seq: u64,
    last_seq: u64,
    /// The samples have shown this client as the owner.
    owned: bool,
    /// Samples since the first command (or since ownership was lost) that
    /// did not show this client as the owner.
    missing: u64,
}

impl OwnerWatch {
    fn new(me: u128) -> OwnerWatch {
        OwnerWatch {
            me,
            ..Default::default()
        }
    }

    fn sent(&mut self, seq: u64) {
        self.sent = true;
        if self.first_seq == 0 {
            self.first_seq = seq;
        }
        self.last_seq = seq;
    }

    /// `relayed`: the owner is a `qrm link` relaying for a client on another
    /// host; then the sample's `applied_seq` being one of ours says the
    /// commands applied are this client's (the relay's id is not).
    fn check(
        &mut self,
        source: &'static str,
        (owner, owner_pid): (u128, u32),
        relayed: bool,
        applied_seq: u64,
    ) -> Result<(), ClientError> {
        if self.me == 0 || !self.sent {
            return Ok(());
        }
        let ours_relayed =
            relayed && (self.first_seq..=self.last_seq).contains(&applied_seq) && applied_seq != 0;
        if owner == self.me || ours_relayed {
            self.owned = true;
            self.missing = 0;
            return Ok(());
        }
        if self.owned && owner != 0 {
            return Err(ClientError::TakenOver {
                service: source,
                by_pid: owner_pid,
            });
        }
        self.missing += 1;
        if self.missing > OWNERSHIP_GRACE_SAMPLES {
            return Err(ClientError::NotOwner {
                service: source,
                owner_pid,
                samples: self.missing,
            });
        }
        Ok(())
    }
}

/// A connection to one plant instance.
pub struct PlantClient {
    instance: String,
    node_name: String,
    ports: ClientPorts,
    recorder: Option<Sub<SensorSample>>,
    recorded_step: Option<u64>,
    recorder_missed: u64,
    /// The newest commands sent, for a lockstep sample sent again.
    last_road_cmd: Option<RoadCommand>,
    last_damper_cmd: Option<DamperCommand>,
    resent: u64,
    wait: SampleWait,
    // The chunk of each next command, loaned ahead (while the plant works
    // on the last one); declared before their publishers.
    road_next: Option<Loan<RoadCommand>>,
    damper_next: Option<Loan<DamperCommand>>,
    road: Option<Pub<RoadCommand>>,
    damper: Option<Pub<DamperCommand>>,
    last_step: Option<u64>,
    last_publish_ns: u64,
    dt_ns: u64,
    road_seq: u64,
    damper_seq: u64,
    sample_age: Histogram<u64>,
    reaction: Histogram<u64>,
    received_at_ns: u64,
    /// How long the next wait spins before it yields \[ns\]: none after a
    /// long wait (a plant far away or paced), where spinning only keeps a
    /// process sharing our core (a `qrm link`) from running.
    spin_ns: u64,
    road_watch: OwnerWatch,
    damper_watch: OwnerWatch,
    take_over: bool,
    final_seen: bool,
    last_lockstep: bool,
}

impl PlantClient {
    /// Connects to `instance`, retrying until its plant is up or `timeout`.
    pub fn connect(
        instance: &str,
        node_name: &str,
        wait: SampleWait,
        timeout: Duration,
    ) -> Result<PlantClient, ClientError> {
        let ports = open_retrying(instance, node_name, wait == SampleWait::Event, timeout)?;
        Ok(PlantClient {
            instance: instance.to_string(),
            node_name: node_name.to_string(),
            ports,
            recorder: None,
            recorded_step: None,
            recorder_missed: 0,
            last_road_cmd: None,
            last_damper_cmd: None,
            resent: 0,
            wait,
            road_next: None,
            damper_next: None,
            road: None,
            damper: None,
            last_step: None,
            last_publish_ns: 0,
            dt_ns: 0,
            road_seq: 0,
            damper_seq: 0,
            sample_age: histogram(),
            reaction: histogram(),
            received_at_ns: 0,
            spin_ns: SPIN_BEFORE_YIELD_NS,
            road_watch: OwnerWatch::default(),
            damper_watch: OwnerWatch::default(),
            take_over: false,
            final_seen: false,
            last_lockstep: false,
        })
    }

    /// Opens the instance again after its plant went silent (killed or
    /// restarted): waits up to `timeout` for a plant, keeps the publishers
    /// this client had, and takes the new plant's samples from its step 0.
    pub fn reconnect(&mut self, timeout: Duration) -> Result<(), ClientError> {
        (self.road_next, self.damper_next) = (None, None);
        let had_road = self.road.take().is_some();
        let had_damper = self.damper.take().is_some();
        self.ports = open_retrying(
            &self.instance,
            &self.node_name,
            self.wait == SampleWait::Event,
            timeout,
        )?;
        self.recorder = None;
        self.last_step = None;
        self.final_seen = false;
        self.dt_ns = 0;
        if had_road {
            self.enable_road()?;
        }
        if had_damper {
            self.enable_damper()?;
        }
        Ok(())
    }

    /// Publishes on `cmd/damper` from now on.
    pub fn enable_damper(&mut self) -> Result<(), ClientError> {
        let name = self.ports.names.damper.clone();
        let publisher = self.ports.command_publisher::<DamperCommand>(&name)?;
        self.damper_watch = OwnerWatch::new(publisher.id().value());
        self.damper_next = None;
        self.damper = Some(publisher);
        Ok(())
    }

    /// Publishes on `cmd/road` from now on.
    pub fn enable_road(&mut self) -> Result<(), ClientError> {
        let name = self.ports.names.road.clone();
        let publisher = self.ports.command_publisher::<RoadCommand>(&name)?;
        self.road_watch = OwnerWatch::new(publisher.id().value());
        self.road_next = None;
        self.road = Some(publisher);
        Ok(())
    }

    /// Take the sources over from a live owner: commands carry `TAKE_OVER`
    /// until the samples show this client as the owner.
    pub fn set_take_over(&mut self, on: bool) {
        self.take_over = on;
    }

    /// Ownership is not checked on this source any more (a tool that sends
    /// while another client owns the source on purpose, e.g. an e-stop button).
    pub fn ignore_ownership(&mut self) {
        self.road_watch.me = 0;
        self.damper_watch.me = 0;
    }

    fn take_over_flag(&self, watch: &OwnerWatch) -> u32 {
        if self.take_over && !watch.owned {
            command_flags::TAKE_OVER
        } else {
            0
        }
    }

    /// The plant's step \[ns\] (0 before the first sample).
    pub fn dt_ns(&self) -> u64 {
        self.dt_ns
    }

    /// Sample age at receipt: now - publish time \[ns\], one entry per sample.
    pub fn sample_age(&self) -> &Histogram<u64> {
        &self.sample_age
    }

    /// Receipt of a sample to the command answering it sent \[ns\], one entry per command.
    pub fn reaction(&self) -> &Histogram<u64> {
        &self.reaction
    }

    /// The newest sample if one newer than the last returned is there now,
    /// without waiting (a caller with its own wait loop, e.g. the Python module).
    #[inline]
    pub fn try_next_sample(&mut self) -> Result<Option<SensorSample>, ClientError> {
        self.try_take()
    }

    /// Whether the last sample returned came from a lockstep plant (its
    /// next sample follows this client's answer at once).
    pub fn last_was_lockstep(&self) -> bool {
        self.last_lockstep
    }

    /// How this client waits for samples.
    pub fn wait(&self) -> SampleWait {
        self.wait
    }

    /// Recorder mode, for data work: fills `out` with consecutive samples
    /// (every one the plant publishes, from a subscriber of its own with
    /// the largest buffer, not only the newest) until it is full or the
    /// plant's last (`FINAL`) sample; returns how many were written and
    /// whether the last one was final. A gap in `step` means the caller
    /// did not keep up ([`Self::recorder_missed`] counts the samples lost).
    /// Polls, yielding the core when nothing comes.
    pub fn record_into(
        &mut self,
        out: &mut [SensorSample],
        timeout: Duration,
    ) -> Result<(usize, bool), ClientError> {
        if self.recorder.is_none() {
            self.recorder = Some(self.ports.recorder_subscriber()?);
        }
        let recorder = self.recorder.as_ref().expect("made above");
        let timeout_ns = timeout.as_nanos() as u64;
        let mut n = 0;
        let mut idle_since = None;
        while n < out.len() {
            match recorder.receive() {
                Ok(Some(s)) => {
                    let s = *s.payload();
                    if s.version != PROTOCOL_VERSION {
                        return Err(ClientError::WrongVersion(s.version));
                    }
                    // A lockstep plant sends a late-answered sample again:
                    // the copy is dropped (the FINAL one is news).
                    let again =
                        self.recorded_step == Some(s.step) && s.flags & sensor_flags::FINAL == 0;
                    if again {
                        continue;
                    }
                    if let Some(prev) = self.recorded_step {
                        self.recorder_missed += s.step.saturating_sub(prev + 1);
                    }
                    self.recorded_step = Some(s.step);
                    out[n] = s;
                    n += 1;
                    idle_since = None;
                    if s.flags & sensor_flags::FINAL != 0 {
                        return Ok((n, true));
                    }
                }
                _ => {
                    let now = monotonic_ns();
                    let since = *idle_since.get_or_insert(now);
                    if now - since > timeout_ns {
                        return Err(ClientError::Timeout(timeout));
                    }
                    std::thread::yield_now();
                }
            }
        }
        Ok((n, false))
    }

    /// Samples the recorder ([`Self::record_into`]) missed so far, from
    /// the gaps in `step` between the first sample it took and the last:
    /// 0 when it kept up.
    pub fn recorder_missed(&self) -> u64 {
        self.recorder_missed
    }

    fn try_take(&mut self) -> Result<Option<SensorSample>, ClientError> {
        // The subscriber's buffer holds one sample, the newest: one receive
        // takes it (a second would only say "nothing", on the round trip).
        let Ok(Some(sample)) = self.ports.sensors.receive() else {
            return Ok(None);
        };
        let s = *sample.payload();
        drop(sample);
        if s.version != PROTOCOL_VERSION {
            return Err(ClientError::WrongVersion(s.version));
        }
        // The same sample again: nothing new. An older step means a new
        // plant took the instance over and started again from 0.
        // After an e-stop or a signal the plant publishes the state it
        // stopped in once more, flagged FINAL: same step, news all the same.
        if self.last_step == Some(s.step) && (s.flags & sensor_flags::FINAL == 0 || self.final_seen)
        {
            if s.flags & (sensor_flags::LOCKSTEP | sensor_flags::FINAL) == sensor_flags::LOCKSTEP {
                self.answer_again(s.step)?;
            }
            return Ok(None);
        }
        self.final_seen = s.flags & sensor_flags::FINAL != 0;
        self.road_watch.check(
            "road",
            (s.road_owner(), s.road_owner_pid),
            s.flags & sensor_flags::ROAD_OWNER_RELAYED != 0,
            s.road_seq,
        )?;
        self.damper_watch.check(
            "damper",
            (s.damper_owner(), s.damper_owner_pid),
            s.flags & sensor_flags::DAMPER_OWNER_RELAYED != 0,
            s.damper_seq,
        )?;
        let now = monotonic_ns();
        self.sample_age
            .saturating_record(now.saturating_sub(s.publish_time_ns));
        self.received_at_ns = now;
        self.last_step = Some(s.step);
        self.last_lockstep = s.flags & sensor_flags::LOCKSTEP != 0;
        self.last_publish_ns = s.publish_time_ns;
        self.dt_ns = s.dt_ns;
        Ok(Some(s))
    }

    /// The next sample newer than the last one returned (poll and hybrid:
    /// busy; event: asleep on `tick`).
    pub fn next_sample(&mut self, timeout: Duration) -> Result<SensorSample, ClientError> {
        let clock = MonotonicClock;
        let t0 = clock.now_ns();
        let deadline = t0 + timeout.as_nanos() as u64;
        // In lockstep the next sample follows our answer at once: nothing
        // to sleep for, so hybrid polls (the LOCKSTEP flag of the last sample).
        if let SampleWait::Hybrid { margin_ns } = self.wait {
            if self.dt_ns > 0 && self.last_step.is_some() && !self.last_lockstep {
                let wake = hybrid_wake_ns(
                    self.last_publish_ns,
                    self.received_at_ns,
                    self.dt_ns,
                    margin_ns,
                );
                if wake > clock.now_ns() {
                    clock.sleep_until_ns(wake.min(deadline));
                }
            }
        }
        // How long this wait has lasted, as of the last look: no extra clock
        // read on the way out with the sample.
        let mut waited = 0;
        loop {
            if let Some(s) = self.try_take()? {
                self.spin_ns = spin_after_wait_ns(waited);
                return Ok(s);
            }
            let now = clock.now_ns();
            waited = now - t0;
            if now >= deadline {
                return Err(ClientError::Timeout(timeout));
            }
            match self.wait {
                SampleWait::Event => {
                    let left = Duration::from_nanos((deadline - now).min(50_000_000));
                    if let Some(tick) = &self.ports.tick {
                        let _ = tick.timed_wait(|_| {}, listener_timeout(left));
                    }
                }
                _ => {
                    // Spin while a sample is due soon; past the spin window
                    // (none after a long wait), yield each turn so that a
                    // process sharing our core (three on two in the demo) can run.
                    if waited >= self.spin_ns {
                        std::thread::yield_now();
                    } else {
                        std::hint::spin_loop();
                    }
                }
            }
        }
    }

    fn stamp_reaction(&mut self, now: u64) {
        self.reaction
            .saturating_record(now.saturating_sub(self.received_at_ns));
    }

    /// A lockstep plant sends sample `step` again when its answer is late
    /// (20 ms): the answer may have been lost on the way (a link that
    /// re-opened its bridge), so the same commands go again, unchanged; one
    /// that did arrive is counted by the plant as a duplicate and dropped.
    #[cold]
    fn answer_again(&mut self, step: u64) -> Result<(), ClientError> {
        if let (Some(p), Some(c)) = (&self.damper, self.last_damper_cmd) {
            if c.answers_step == step {
                p.send_copy(c)
                    .map_err(|e| ClientError::Send(format!("{e:?}")))?;
                self.resent += 1;
            }
        }
        if let (Some(p), Some(c)) = (&self.road, self.last_road_cmd) {
            if c.answers_step == step {
                p.send_copy(c)
                    .map_err(|e| ClientError::Send(format!("{e:?}")))?;
                self.resent += 1;
            }
        }
        Ok(())
    }

    /// Commands sent again because a lockstep plant sent their sample again.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    /// Sends a torque answering `sample`.
    pub fn send_damper(
        &mut self,
        sample: &SensorSample,
        t_a_nm: f64,
        flags: u32,
    ) -> Result<(), ClientError> {
        let flags = flags | self.take_over_flag(&self.damper_watch);
        let Some(publisher) = &self.damper else {
            return Err(ClientError::Send("call enable_damper first".into()));
        };
        self.damper_seq += 1;
        self.damper_watch.sent(self.damper_seq);
        let now = monotonic_ns();
        let cmd = DamperCommand {
            version: PROTOCOL_VERSION,
            flags,
            seq: self.damper_seq,
            answers_step: sample.step,
            sent_time_ns: now,
            t_a_nm,
        };
        send_and_loan_next(publisher, &mut self.damper_next, cmd).map_err(ClientError::Send)?;
        self.last_damper_cmd = Some(cmd);
        self.stamp_reaction(now);
        Ok(())
    }

    /// Asks the plant to trip its e-stop, on every command service this
    /// client publishes on (any publisher's request is obeyed).
    pub fn send_estop(&mut self, sample: &SensorSample) -> Result<(), ClientError> {
        let now = monotonic_ns();
        if let Some(p) = &self.damper {
            self.damper_seq += 1;
            p.send_copy(DamperCommand {
                version: PROTOCOL_VERSION,
                flags: command_flags::ESTOP_REQUEST,
                seq: self.damper_seq,
                answers_step: sample.step,
                sent_time_ns: now,
                t_a_nm: 0.0,
            })
            .map_err(|e| ClientError::Send(format!("{e:?}")))?;
        }
        if let Some(p) = &self.road {
            self.road_seq += 1;
            p.send_copy(RoadCommand {
                version: PROTOCOL_VERSION,
                flags: command_flags::ESTOP_REQUEST,
                seq: self.road_seq,
                answers_step: sample.step,
                sim_time_ns: sample.sim_time_ns,
                sent_time_ns: now,
                u_m: sample.u_m,
                u_dot_m_s: 0.0,
            })
            .map_err(|e| ClientError::Send(format!("{e:?}")))?;
        }
        if self.damper.is_none() && self.road.is_none() {
            return Err(ClientError::Send(
                "call enable_damper or enable_road first".into(),
            ));
        }
        Ok(())
    }

    /// Sends a damper payload exactly as given (tests, fuzzing, other tools).
    pub fn send_damper_raw(&mut self, cmd: DamperCommand) -> Result<(), ClientError> {
        let Some(publisher) = &self.damper else {
            return Err(ClientError::Send("call enable_damper first".into()));
        };
        publisher
            .send_copy(cmd)
            .map_err(|e| ClientError::Send(format!("{e:?}")))?;
        Ok(())
    }

    /// Sends a plate command answering `sample`; `u_m` is the plate at sim
    /// time `sim_time_ns`.
    pub fn send_road(
        &mut self,
        sample: &SensorSample,
        sim_time_ns: u64,
        u_m: f64,
        u_dot_m_s: f64,
    ) -> Result<(), ClientError> {
        let flags = self.take_over_flag(&self.road_watch);
        let Some(publisher) = &self.road else {
            return Err(ClientError::Send("call enable_road first".into()));
        };
        self.road_seq += 1;
        self.road_watch.sent(self.road_seq);
        let now = monotonic_ns();
        let cmd = RoadCommand {
            version: PROTOCOL_VERSION,
            flags,
            seq: self.road_seq,
            answers_step: sample.step,
            sim_time_ns,
            sent_time_ns: now,
            u_m,
            u_dot_m_s,
        };
        send_and_loan_next(publisher, &mut self.road_next, cmd).map_err(ClientError::Send)?;
        self.last_road_cmd = Some(cmd);
        self.stamp_reaction(now);
        Ok(())
    }
}

fn histogram() -> Histogram<u64> {
    let mut h = Histogram::new_with_bounds(1, HIGHEST_NS, 3).expect("static bounds");
    // Touch the counters now so the resident size stays flat over a long run.
    h.reset();
    h
}

fn open_retrying(
    instance: &str,
    node_name: &str,
    listen: bool,
    timeout: Duration,
) -> Result<ClientPorts, ClientError> {
    qrm_protocol::ports::open_waiting(timeout, || ClientPorts::open(instance, node_name, listen))
        .map_err(|e| match e {
            ServiceError::NoPlant(_) => ClientError::NoPlant {
                instance: instance.to_string(),
                waited_s: timeout.as_secs_f64(),
            },
            e => e.into(),
        })
}

/// The plant state carried by a sample.
pub fn state_of(s: &SensorSample) -> State {
    State {
        z_m: s.z_m,
        beta_rad: s.beta_rad,
        phi_rad: s.phi_rad,
        z_dot_m_s: s.z_dot_m_s,
        beta_dot_rad_s: s.beta_dot_rad_s,
        phi_dot_rad_s: s.phi_dot_rad_s,
        delta_m: s.delta_m,
    }
}

/// The sample is the plant's last.
pub fn is_final(s: &SensorSample) -> bool {
    s.flags & sensor_flags::FINAL != 0
}

/// The plant runs in lockstep (answers act over the same step).
pub fn is_lockstep(s: &SensorSample) -> bool {
    s.flags & sensor_flags::LOCKSTEP != 0
}

#[cfg(test)]
mod tests {
    use super::*;

    const ME: u128 = 7;
    const RELAY: u128 = 99;

    fn sent(seqs: std::ops::RangeInclusive<u64>) -> OwnerWatch {
        let mut w = OwnerWatch::new(ME);
        for s in seqs {
            w.sent(s);
        }
        w
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn on_one_clock_a_hybrid_wait_wakes_a_margin_before_the_next_publication() {
        // Published at 10 ms, taken 0.3 ms later: the next is due at 11 ms.
        let wake = hybrid_wake_ns(10 * MS, 10 * MS + 300_000, MS, 150_000);
        assert_eq!(wake, 11 * MS - 150_000);
    }

    #[test]
    fn across_hosts_a_hybrid_wait_times_the_next_sample_on_its_own_clock() {
        // The plant's clock an hour ahead of ours: its times would have the
        // wait sleep for an hour (to its timeout).
        let hour = 3_600_000 * MS;
        let wake = hybrid_wake_ns(hour + 10 * MS, 10 * MS, MS, 150_000);
        assert_eq!(wake, 11 * MS - 150_000);
        // And an hour behind: the sample looks an hour old (it would poll
        // through every period).
        let wake = hybrid_wake_ns(10 * MS, hour + 10 * MS, MS, 150_000);
        assert_eq!(wake, hour + 11 * MS - 150_000);
    }

    #[test]
    fn behind_a_relay_our_applied_seq_says_the_commands_are_ours() {
        let mut w = sent(1..=5);
        for _ in 0..2 * OWNERSHIP_GRACE_SAMPLES {
            w.check("damper", (RELAY, 1234), true, 4).unwrap();
        }
        assert!(w.owned);
    }

    #[test]
    fn behind_a_relay_a_seq_we_never_sent_is_not_ours() {
        let mut w = sent(1..=5);
        let mut err = None;
        for _ in 0..=OWNERSHIP_GRACE_SAMPLES {
            err = w.check("damper", (RELAY, 1234), true, 40).err();
        }
        assert!(matches!(err, Some(ClientError::NotOwner { .. })), "{err:?}");
    }

    #[test]
    fn a_relay_that_is_not_flagged_is_another_owner() {
        let mut w = sent(1..=5);
        let mut err = None;
        for _ in 0..=OWNERSHIP_GRACE_SAMPLES {
            err = w.check("damper", (RELAY, 1234), false, 4).err();
        }
        assert!(matches!(err, Some(ClientError::NotOwner { .. })), "{err:?}");
    }
}
