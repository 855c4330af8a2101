"""The pure-Python backend: the client on the PyPI iceoryx2 package (pinned: iceoryx2==0.10.0), for a
machine without a Rust toolchain. Same API as the native one (qrm_client._native), slower."""

import ctypes
import time

import iceoryx2 as iox2

from ._errors import NoPlant, NotOwner, Refused, TakenOver, Timeout
from ._wire import (ALLOW_LOOSER, DAMPER_OWNER_RELAYED, DELAY_ROAD_SHIFT, ESTOP_REQUEST, FINAL, ROAD_OWNER_RELAYED, LOCKSTEP, OWNERSHIP_GRACE_SAMPLES, PARAM_GET, RECORDER_BUFFER,
                    PARAM_LIST, PARAM_SET, PROTOCOL_VERSION, TAKE_OVER, DamperCommandV2, ParamRequestV2, ParamResponseV2,
                    RoadCommandV2, SensorSampleV2, sample_dtype)


def _starved(deadline, timeout_s: float):
    """Called every ~1000 empty polls: starts the timeout, or raises Timeout past it, and yields the
    core once (a lockstep loop never gets here; a waiting one shares its core)."""
    now = time.monotonic()
    if deadline is None:
        return now + timeout_s
    if now > deadline:
        raise Timeout(f"no new sample within {timeout_s} s")
    time.sleep(0)
    return deadline


class _OwnerWatch:
    """Whether this client's commands on one source are the ones applied, as the samples say."""

    def __init__(self, service: str, me: int):
        self.service, self.me, self.sent, self.owned, self.missing = service, me, False, False, 0
        self.first_seq = self.last_seq = 0

    def note_sent(self, seq: int) -> None:
        self.sent = True
        self.first_seq = self.first_seq or seq
        self.last_seq = seq

    def check(self, owner: int, owner_pid: int, relayed: bool = False, applied_seq: int = 0) -> None:
        if not self.sent:
            return
        # Behind a link the owner is the relay: our seq applied says it is us.
        if owner == self.me or (relayed and applied_seq and self.first_seq <= applied_seq <= self.last_seq):
            self.owned, self.missing = True, 0
            return
        if self.owned and owner != 0:
            raise TakenOver(f"process {owner_pid} took cmd/{self.service} over from this client")
        self.missing += 1
        if self.missing > OWNERSHIP_GRACE_SAMPLES:
            who = (f"process {owner_pid} owns the source; stop it, or take it over (take_over=True)" if owner
                   else "no publisher owns the source, so the plant drops them (internal source? see the plant's "
                        "summary.json counts)")
            raise NotOwner(f"the plant has not applied this client's commands on cmd/{self.service} "
                           f"for {self.missing} samples: {who}")


class PlantClient:
    """A connection to one plant instance: newest samples in, commands out."""

    backend = "pure"

    def __init__(self, instance: str, node_name: str = "qrm-py-client", connect_timeout_s: float = 10.0,
                 take_over: bool = False, iox_config: str = None, wait: str = "poll",
                 damper: bool = True, road: bool = False):
        # This backend always busy-polls (yielding the core when starved); the
        # names are checked so that code written for the native backend runs.
        if wait not in ("poll", "hybrid", "event"):
            raise ValueError(f"wait: `{wait}` is not a wait mode: one of poll, event, hybrid")
        # The built-in iceoryx2 configuration, or the file given: never a file
        # that happens to be in the working directory (the plant does the same).
        config = iox2.config.from_file(iox2.FilePath.new(iox_config)) if iox_config else iox2.config.default()
        self.node = (iox2.NodeBuilder.new().name(iox2.NodeName.new(node_name)).config(config)
                     .create(iox2.ServiceType.Ipc))
        self.take_over = take_over
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                sensors = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/sensors"))
                           .publish_subscribe(SensorSampleV2).open())
                damper_svc = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/cmd/damper"))
                              .publish_subscribe(DamperCommandV2).open())
                road_svc = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/cmd/road"))
                            .publish_subscribe(RoadCommandV2).open())
                break
            except Exception as e:  # the plant may not be up yet
                if time.monotonic() > deadline:
                    raise NoPlant(f"no plant on instance {instance!r} within {connect_timeout_s} s: {e}")
                time.sleep(0.01)
        self.sensors_service = sensors
        self.sensors = sensors.subscriber_builder().buffer_size(1).create()
        self.recorder = None
        self.recorder_missed = 0  # samples the recorder skipped (gaps in step)
        # Publishers for the sources asked for now (a lockstep plant waits for
        # its external sources' publishers); the other one at its first send.
        self._services = {"damper": damper_svc, "road": road_svc}
        self.damper = damper_svc.publisher_builder().create() if damper else None
        self.road = road_svc.publisher_builder().create() if road else None
        self.last_step = None
        self.final_seen = False
        self.last = None
        self.damper_seq = 0
        self.road_seq = 0
        self.damper_watch = _OwnerWatch("damper", self.damper.id.value if damper else 0)
        self.road_watch = _OwnerWatch("road", self.road.id.value if road else 0)

    def next_sample(self, timeout_s: float = 5.0) -> SensorSampleV2:
        """The newest sample with a step not returned before, as a copy (busy-poll; it yields the
        core only after about a thousand empty polls, so a lockstep loop never sleeps)."""
        receive = self.sensors.receive
        deadline = None
        polls = 0
        while True:
            s = receive()
            if s is not None:
                while True:  # drain: the newest one counts
                    t = receive()
                    if t is None:
                        break
                    s = t
                p = SensorSampleV2.from_buffer_copy(s.payload().contents)
                del s
                step = p.step
                # The state a plant stopped in comes once more, flagged FINAL.
                if step == self.last_step and p.flags & (LOCKSTEP | FINAL) == LOCKSTEP:
                    self._answer_again(step)
                if step != self.last_step or (p.flags & FINAL and not self.final_seen):
                    if p.version != PROTOCOL_VERSION:
                        raise RuntimeError(f"the plant speaks protocol version {p.version}, not {PROTOCOL_VERSION}")
                    if self.damper_watch.sent:
                        self.damper_watch.check(p.damper_owner_hi << 64 | p.damper_owner_lo, p.damper_owner_pid,
                                                bool(p.flags & DAMPER_OWNER_RELAYED), p.damper_seq)
                    if self.road_watch.sent:
                        self.road_watch.check(p.road_owner_hi << 64 | p.road_owner_lo, p.road_owner_pid,
                                              bool(p.flags & ROAD_OWNER_RELAYED), p.road_seq)
                    self.last_step = step
                    self.final_seen = bool(p.flags & FINAL)
                    self.last = p
                    return p
            polls += 1
            if polls & 1023 == 0:
                deadline = _starved(deadline, timeout_s)

    def samples(self, timeout_s: float = 5.0, batch: int = 0):
        """Every new sample until the plant's last (`FINAL`) one:
        `for s in client.samples(): client.send(torque_nm=...)`.

        With `batch=N` (a recorder, for data work): NumPy structured arrays of N consecutive
        samples each (dtype `sample_dtype()`, fields as in SensorSampleV2), the last one shorter,
        read from a subscriber of its own with the largest buffer (RECORDER_BUFFER, 1024), so none
        is skipped as long as the recorder keeps up on average; a gap in `step` means it did not,
        and `recorder_missed` counts the samples lost."""
        if batch:
            yield from self._batches(batch, timeout_s)
            return
        while True:
            s = self.next_sample(timeout_s)
            yield s
            if s.flags & FINAL:
                return

    def _batches(self, n: int, timeout_s: float):
        import numpy as np  # only recorders need it

        if n < 1:
            raise ValueError(f"batch = {n} is not allowed: must be >= 1")
        if self.recorder is None:
            self.recorder = self.sensors_service.subscriber_builder().buffer_size(RECORDER_BUFFER).create()
        receive = self.recorder.receive
        size = ctypes.sizeof(SensorSampleV2)
        memmove = ctypes.memmove
        last = None
        while True:
            out = np.empty(n, dtype=sample_dtype())
            base = out.ctypes.data
            i, polls, deadline = 0, 0, None
            done = False
            while i < n and not done:
                s = receive()
                if s is None:
                    polls += 1
                    if polls & 1023 == 0:
                        deadline = _starved(deadline, timeout_s)
                    continue
                polls, deadline = 0, None
                p = s.payload().contents
                # A lockstep plant sends a late-answered sample again: drop the copy.
                if p.step == last and not p.flags & FINAL:
                    del p, s
                    continue
                if last is not None and p.step > last + 1:
                    self.recorder_missed += p.step - last - 1
                last = p.step
                memmove(base + i * size, ctypes.addressof(p), size)
                done = bool(p.flags & FINAL)
                del p, s
                i += 1
            yield out[:i]
            if done:
                return

    def send(self, torque_nm: float = None, u_m: float = None, u_dot_m_s: float = 0.0,
             sim_time_ns: int = None, flags: int = 0) -> None:
        """Answers the last sample returned: a damper torque [N m], and/or a plate position [m] and
        velocity [m/s] at `sim_time_ns` (default: the step the answer acts over, the sample's own in
        lockstep, the next in realtime, later by an injected delay)."""
        s = self.last
        if s is None:
            raise RuntimeError("no sample to answer yet: call next_sample() or iterate samples() first")
        if torque_nm is not None:
            self.send_damper(s, torque_nm, flags)
        if u_m is not None:
            if sim_time_ns is None:
                lead = (0 if s.flags & LOCKSTEP else 1) + (s.flags >> DELAY_ROAD_SHIFT & 0xFF)
                sim_time_ns = s.sim_time_ns + lead * s.dt_ns
            self.send_road(s, sim_time_ns, u_m, u_dot_m_s)

    def send_damper(self, answers: SensorSampleV2, t_a_nm: float, flags: int = 0) -> None:
        """A torque answering `answers`, written in place into a loaned sample."""
        self.damper_seq += 1
        if self.take_over and not self.damper_watch.owned:
            flags |= TAKE_OVER
        if self.damper is None:
            self.damper = self._services["damper"].publisher_builder().create()
            self.damper_watch = _OwnerWatch("damper", self.damper.id.value)
        self.damper_watch.note_sent(self.damper_seq)
        u = self.damper.loan_uninit()
        c = u.payload().contents
        c.version = PROTOCOL_VERSION
        c.flags = flags
        c.seq = self.damper_seq
        c.answers_step = answers.step
        c.sent_time_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        c.t_a_nm = t_a_nm
        u.assume_init().send()
        self._last_damper = (flags, self.damper_seq, answers.step, c.sent_time_ns, t_a_nm)

    def send_road(self, answers: SensorSampleV2, sim_time_ns: int, u_m: float, u_dot_m_s: float) -> None:
        """A plate command answering `answers`: u_m at sim time sim_time_ns."""
        self.road_seq += 1
        flags = TAKE_OVER if self.take_over and not self.road_watch.owned else 0
        if self.road is None:
            self.road = self._services["road"].publisher_builder().create()
            self.road_watch = _OwnerWatch("road", self.road.id.value)
        self.road_watch.note_sent(self.road_seq)
        u = self.road.loan_uninit()
        c = u.payload().contents
        c.version = PROTOCOL_VERSION
        c.flags = flags
        c.seq = self.road_seq
        c.answers_step = answers.step
        c.sim_time_ns = sim_time_ns
        c.sent_time_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        c.u_m = u_m
        c.u_dot_m_s = u_dot_m_s
        u.assume_init().send()
        self._last_road = (flags, self.road_seq, answers.step, sim_time_ns, c.sent_time_ns, u_m, u_dot_m_s)

    def _answer_again(self, step: int) -> None:
        """A lockstep plant sent sample `step` again (its answer was late, maybe lost on a link):
        the same commands go again, unchanged; the plant drops one it already has as a duplicate."""
        d, r = getattr(self, "_last_damper", None), getattr(self, "_last_road", None)
        if d is not None and d[2] == step:
            c = DamperCommandV2(PROTOCOL_VERSION, *d)
            self.damper.send_copy(c)
        if r is not None and r[2] == step:
            c = RoadCommandV2(PROTOCOL_VERSION, *r)
            self.road.send_copy(c)

    def estop(self) -> None:
        """Asks the plant to trip its e-stop (obeyed from any publisher)."""
        s = self.last
        if s is None:
            raise RuntimeError("no sample to answer yet: call next_sample() or iterate samples() first")
        self.send_damper(s, 0.0, ESTOP_REQUEST)


class PendingTune:
    """A request sent by `Tuner.submit`, not yet answered."""

    def __init__(self, pending, timeout_s: float):
        self._pending, self._timeout_s = pending, timeout_s

    def poll(self):
        """The answer as a dict, or None if it has not come."""
        r = self._pending.receive()
        return None if r is None else ParamResponseV2.from_buffer_copy(r.payload().contents).as_dict()

    def wait(self, timeout_s: float = None) -> dict:
        """Waits for the answer; raises Refused when the plant refused (nothing changed)."""
        deadline = time.monotonic() + (self._timeout_s if timeout_s is None else timeout_s)
        while True:
            r = self.poll()
            if r is not None:
                if r["status"] != "ok":
                    raise Refused(f"{r['reason']} ({r['status']})")
                return r
            if time.monotonic() > deadline:
                raise Timeout("no answer from the plant on params")
            time.sleep(50e-6)


class Tuner:
    """Live tuning of a running plant (qrm/<instance>/params); the native backend's API."""

    backend = "pure"

    def __init__(self, instance: str, timeout_s: float = 5.0, iox_config: str = None):
        config = iox2.config.from_file(iox2.FilePath.new(iox_config)) if iox_config else iox2.config.default()
        self.node = (iox2.NodeBuilder.new().name(iox2.NodeName.new("qrm-py-tuner")).config(config)
                     .create(iox2.ServiceType.Ipc))
        self.timeout_s, self._next_id = timeout_s, 1
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                # Opened with the defaults: the plant created it, its settings stand.
                svc = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/params"))
                       .request_response(ParamRequestV2, ParamResponseV2).open())
                # A request reaches the servers there when it is sent: before
                # the plant's server exists it would wait for no answer.
                if svc.dynamic_config.number_of_servers > 0:
                    break
                raise NoPlant("the plant's params server is not up yet")
            except Exception as e:  # the plant may not be up yet
                if time.monotonic() > deadline:
                    raise NoPlant(f"no plant on instance {instance!r} within {timeout_s} s: {e}")
                time.sleep(0.01)
        self.client = svc.client_builder().create()

    def _send(self, op: int, name: str = "", value: float = 0.0, flags: int = 0, index: int = 0) -> PendingTune:
        req = ParamRequestV2(version=PROTOCOL_VERSION, op=op, flags=flags, index=index, request_id=self._next_id,
                             value=value, name=name.encode("utf-8")[:31])
        self._next_id += 1
        return PendingTune(self.client.send_copy(req), self.timeout_s)

    def submit(self, name: str, value: float, allow_looser: bool = False) -> PendingTune:
        """Sends the change without waiting for the answer."""
        return self._send(PARAM_SET, name, value, ALLOW_LOOSER if allow_looser else 0)

    def set(self, name: str, value: float, allow_looser: bool = False) -> dict:
        """Changes `name` to `value` from the plant's next step boundary; the answer's `step` says which."""
        return self.submit(name, value, allow_looser).wait()

    def get(self, name: str) -> dict:
        """The current value of `name`, with its unit and range."""
        return self._send(PARAM_GET, name).wait()

    def list(self) -> list:
        """Every tunable parameter."""
        first = self._send(PARAM_LIST, index=0).wait()
        return [first] + [self._send(PARAM_LIST, index=i).wait() for i in range(1, first["count"])]
