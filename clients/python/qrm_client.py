"""qrm-hil controller client in Python, on the PyPI iceoryx2 package (pinned: iceoryx2==0.10.0).

ctypes twins of the wire payloads of docs/protocol.md (protocol version 1), with the same
iceoryx2 type names as the Rust definitions, and a small PlantClient.
"""

import ctypes
import time

import iceoryx2 as iox2

PROTOCOL_VERSION = 1
CONTACT, SLIP, OVERRUN, FALLBACK, LIMIT, ESTOP, LOCKSTEP, FINAL = (1 << i for i in range(8))
ESTOP_REQUEST = 1


class SensorSampleV1(ctypes.Structure):
    """qrm::SensorSampleV1, 168 bytes: the plant at the start of step `step`."""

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
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::SensorSampleV1"


class RoadCommandV1(ctypes.Structure):
    """qrm::RoadCommandV1, 56 bytes: the plate at sim time `sim_time_ns`."""

    _fields_ = [
        ("version", ctypes.c_uint32), ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64), ("answers_step", ctypes.c_uint64),
        ("sim_time_ns", ctypes.c_uint64), ("sent_time_ns", ctypes.c_uint64),
        ("u_m", ctypes.c_double), ("u_dot_m_s", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::RoadCommandV1"


class DamperCommandV1(ctypes.Structure):
    """qrm::DamperCommandV1, 40 bytes: a torque on the trailing arm [N m]."""

    _fields_ = [
        ("version", ctypes.c_uint32), ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64), ("answers_step", ctypes.c_uint64),
        ("sent_time_ns", ctypes.c_uint64), ("t_a_nm", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::DamperCommandV1"


assert ctypes.sizeof(SensorSampleV1) == 168 and SensorSampleV1.t_a_nm.offset == 136
assert ctypes.sizeof(RoadCommandV1) == 56 and RoadCommandV1.u_dot_m_s.offset == 48
assert ctypes.sizeof(DamperCommandV1) == 40 and DamperCommandV1.t_a_nm.offset == 32


class Timeout(Exception):
    """No new sample within the timeout."""


class PlantClient:
    """A connection to one plant instance: newest samples in, commands out."""

    def __init__(self, instance: str, node_name: str = "qrm-py-client", connect_timeout_s: float = 10.0):
        self.node = iox2.NodeBuilder.new().name(iox2.NodeName.new(node_name)).create(iox2.ServiceType.Ipc)
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                sensors = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/sensors"))
                           .publish_subscribe(SensorSampleV1).open())
                damper = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/cmd/damper"))
                          .publish_subscribe(DamperCommandV1).open())
                road = (self.node.service_builder(iox2.ServiceName.new(f"qrm/{instance}/cmd/road"))
                        .publish_subscribe(RoadCommandV1).open())
                break
            except Exception as e:  # the plant may not be up yet
                if time.monotonic() > deadline:
                    raise RuntimeError(f"no plant on instance {instance!r} within {connect_timeout_s} s: {e}")
                time.sleep(0.01)
        self.sensors = sensors.subscriber_builder().buffer_size(1).create()
        self.damper = damper.publisher_builder().create()
        self.road = road.publisher_builder().create()
        self.last_step = None
        self.seq = 0

    def next_sample(self, timeout_s: float = 5.0) -> SensorSampleV1:
        """The newest sample with a step not returned before (busy-poll, yielding)."""
        deadline = time.monotonic() + timeout_s
        while True:
            newest = None
            while True:
                s = self.sensors.receive()
                if s is None:
                    break
                newest = SensorSampleV1.from_buffer_copy(s.payload().contents)
                s.delete()
            if newest is not None and newest.step != self.last_step:
                if newest.version != PROTOCOL_VERSION:
                    raise RuntimeError(f"the plant speaks protocol version {newest.version}, not {PROTOCOL_VERSION}")
                self.last_step = newest.step
                return newest
            if time.monotonic() > deadline:
                raise Timeout(f"no new sample within {timeout_s} s")
            time.sleep(0)

    def send_damper(self, answers: SensorSampleV1, t_a_nm: float, flags: int = 0) -> None:
        """A torque answering `answers`."""
        self.seq += 1
        self.damper.send_copy(DamperCommandV1(
            version=PROTOCOL_VERSION, flags=flags, seq=self.seq, answers_step=answers.step,
            sent_time_ns=time.clock_gettime_ns(time.CLOCK_MONOTONIC), t_a_nm=t_a_nm))

    def send_road(self, answers: SensorSampleV1, sim_time_ns: int, u_m: float, u_dot_m_s: float) -> None:
        """A plate command answering `answers`: u_m at sim time sim_time_ns."""
        self.seq += 1
        self.road.send_copy(RoadCommandV1(
            version=PROTOCOL_VERSION, flags=0, seq=self.seq, answers_step=answers.step, sim_time_ns=sim_time_ns,
            sent_time_ns=time.clock_gettime_ns(time.CLOCK_MONOTONIC), u_m=u_m, u_dot_m_s=u_dot_m_s))
