"""qrm-hil controller client in Python, on the PyPI iceoryx2 package (pinned: iceoryx2==0.10.0).

ctypes twins of the wire payloads of docs/protocol.md (protocol version 2), with the same
iceoryx2 type names as the Rust definitions, and a small PlantClient.
"""

import ctypes
import time

import iceoryx2 as iox2

PROTOCOL_VERSION = 2
# Samples a client waits after its first command to be shown as the source's owner.
OWNERSHIP_GRACE_SAMPLES = 200
CONTACT, SLIP, OVERRUN, FALLBACK, LIMIT, ESTOP, LOCKSTEP, FINAL = (1 << i for i in range(8))
ESTOP_REQUEST, TAKE_OVER = 1, 2


class SensorSampleV2(ctypes.Structure):
    """qrm::SensorSampleV2, 208 bytes: the plant at the start of step `step`, and who owns each source."""

    _fields_ = [
        ("version", ctypes.c_uint32), ("flags", ctypes.c_uint32),
        ("step", ctypes.c_uint64), ("sim_time_ns", ctypes.c_uint64),
        ("publish_time_ns", ctypes.c_uint64), ("dt_ns", ctypes.c_uint64),
        ("z_m", ctypes.c_double), ("beta_rad", ctypes.c_double), ("phi_rad", ctypes.c_double),
        ("z_dot_m_s", ctypes.c_double), ("beta_dot_rad_s", ctypes.c_double),
        ("phi_dot_rad_s", ctypes.c_double), ("delta_m", ctypes.c_double),
        ("z_ddot_m_s2", ctypes.c_double), ("fz_n", ctypes.c_double), ("fx_n", ctypes.c_double),
        ("u_m", ctypes.c_double), ("u_dot_m_s", ctypes.c_double), ("t_a_nm", ctypes.c_double),
        ("road_seq", ctypes.c_uint64), ("damper_seq", ctypes.c_uint64), ("overruns", ctypes.c_uint64),
        ("road_owner_lo", ctypes.c_uint64), ("road_owner_hi", ctypes.c_uint64),
        ("damper_owner_lo", ctypes.c_uint64), ("damper_owner_hi", ctypes.c_uint64),
        ("road_owner_pid", ctypes.c_uint32), ("damper_owner_pid", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::SensorSampleV2"


class RoadCommandV2(ctypes.Structure):
    """qrm::RoadCommandV2, 56 bytes: the plate at sim time `sim_time_ns`."""

    _fields_ = [
        ("version", ctypes.c_uint32), ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64), ("answers_step", ctypes.c_uint64),
        ("sim_time_ns", ctypes.c_uint64), ("sent_time_ns", ctypes.c_uint64),
        ("u_m", ctypes.c_double), ("u_dot_m_s", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::RoadCommandV2"


class DamperCommandV2(ctypes.Structure):
    """qrm::DamperCommandV2, 40 bytes: a torque on the trailing arm [N m]."""

    _fields_ = [
        ("version", ctypes.c_uint32), ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64), ("answers_step", ctypes.c_uint64),
        ("sent_time_ns", ctypes.c_uint64), ("t_a_nm", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::DamperCommandV2"


assert ctypes.sizeof(SensorSampleV2) == 208 and SensorSampleV2.damper_owner_pid.offset == 204
assert ctypes.sizeof(RoadCommandV2) == 56 and RoadCommandV2.u_dot_m_s.offset == 48
assert ctypes.sizeof(DamperCommandV2) == 40 and DamperCommandV2.t_a_nm.offset == 32


class Timeout(Exception):
    """No new sample within the timeout."""


class NotOwner(RuntimeError):
    """The plant does not apply this client's commands: another client owns the source, or none does."""


class TakenOver(RuntimeError):
    """Another client took the source over (TAKE_OVER)."""


class _OwnerWatch:
    """Whether this client's commands on one source are the ones applied, as the samples say."""

    def __init__(self, service: str, me: int):
        self.service, self.me, self.sent, self.owned, self.missing = service, me, False, False, 0

    def check(self, owner: int, owner_pid: int) -> None:
        if not self.sent:
            return
        if owner == self.me:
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

    def __init__(self, instance: str, node_name: str = "qrm-py-client", connect_timeout_s: float = 10.0,
                 take_over: bool = False, iox_config: str = None):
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
                damper = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/cmd/damper"))
                          .publish_subscribe(DamperCommandV2).open())
                road = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/cmd/road"))
                        .publish_subscribe(RoadCommandV2).open())
                break
            except Exception as e:  # the plant may not be up yet
                if time.monotonic() > deadline:
                    raise RuntimeError(f"no plant on instance {instance!r} within {connect_timeout_s} s: {e}")
                time.sleep(0.01)
        self.sensors = sensors.subscriber_builder().buffer_size(1).create()
        self.damper = damper.publisher_builder().create()
        self.road = road.publisher_builder().create()
        self.last_step = None
        self.final_seen = False
        self.seq = 0
        self.damper_watch = _OwnerWatch("damper", self.damper.id.value)
        self.road_watch = _OwnerWatch("road", self.road.id.value)

    def next_sample(self, timeout_s: float = 5.0) -> SensorSampleV2:
        """The newest sample with a step not returned before (busy-poll, yielding)."""
        deadline = time.monotonic() + timeout_s
        while True:
            newest = None
            while True:
                s = self.sensors.receive()
                if s is None:
                    break
                newest = SensorSampleV2.from_buffer_copy(s.payload().contents)
                s.delete()
            # The state a plant stopped in comes once more, flagged FINAL.
            if newest is not None and (newest.step != self.last_step
                                       or (newest.flags & FINAL and not self.final_seen)):
                if newest.version != PROTOCOL_VERSION:
                    raise RuntimeError(f"the plant speaks protocol version {newest.version}, not {PROTOCOL_VERSION}")
                self.damper_watch.check(newest.damper_owner_hi << 64 | newest.damper_owner_lo, newest.damper_owner_pid)
                self.road_watch.check(newest.road_owner_hi << 64 | newest.road_owner_lo, newest.road_owner_pid)
                self.last_step = newest.step
                self.final_seen = bool(newest.flags & FINAL)
                return newest
            if time.monotonic() > deadline:
                raise Timeout(f"no new sample within {timeout_s} s")
            time.sleep(0)

    def send_damper(self, answers: SensorSampleV2, t_a_nm: float, flags: int = 0) -> None:
        """A torque answering `answers`."""
        self.seq += 1
        if self.take_over and not self.damper_watch.owned:
            flags |= TAKE_OVER
        self.damper_watch.sent = True
        self.damper.send_copy(DamperCommandV2(
            version=PROTOCOL_VERSION, flags=flags, seq=self.seq, answers_step=answers.step,
            sent_time_ns=time.clock_gettime_ns(time.CLOCK_MONOTONIC), t_a_nm=t_a_nm))

    def send_road(self, answers: SensorSampleV2, sim_time_ns: int, u_m: float, u_dot_m_s: float) -> None:
        """A plate command answering `answers`: u_m at sim time sim_time_ns."""
        self.seq += 1
        flags = TAKE_OVER if self.take_over and not self.road_watch.owned else 0
        self.road_watch.sent = True
        self.road.send_copy(RoadCommandV2(
            version=PROTOCOL_VERSION, flags=flags, seq=self.seq, answers_step=answers.step, sim_time_ns=sim_time_ns,
            sent_time_ns=time.clock_gettime_ns(time.CLOCK_MONOTONIC), u_m=u_m, u_dot_m_s=u_dot_m_s))
