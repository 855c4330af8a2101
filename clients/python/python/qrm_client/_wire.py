"""The wire payloads of docs/protocol.md (protocol version 2) as ctypes twins, with the same iceoryx2
type names, sizes and offsets as the Rust definitions; the flags; the NumPy dtype of a sample."""

import ctypes

PROTOCOL_VERSION = 2
# Samples a client waits after its first command to be shown as the source's owner.
OWNERSHIP_GRACE_SAMPLES = 200
# The largest subscriber buffer on qrm/<i>/sensors, a recorder's (qrm::ports::RECORDER_BUFFER).
RECORDER_BUFFER = 1024
CONTACT, SLIP, OVERRUN, FALLBACK, LIMIT, ESTOP, LOCKSTEP, FINAL, TUNED = (1 << i for i in range(9))
# The owner is a relay (`qrm link`) for a client on another host: ownership
# is then told by the applied command's seq (docs/protocol.md, "Across hosts").
ROAD_OWNER_RELAYED, DAMPER_OWNER_RELAYED = 1 << 9, 1 << 10
ESTOP_REQUEST, TAKE_OVER = 1, 2
# Bits 16-23 and 24-31 of a sample's flags: the damper's and the road's injected delay [steps]
# (lockstep --delay-steps: a command answering sample k acts over step k + delay).
DELAY_DAMPER_SHIFT, DELAY_ROAD_SHIFT = 16, 24


def delay_steps(flags: int):
    """The injected delays (road, damper) [steps] a sample's flags carry."""
    return (flags >> DELAY_ROAD_SHIFT) & 0xFF, (flags >> DELAY_DAMPER_SHIFT) & 0xFF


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


def sample_dtype():
    """The NumPy dtype of SensorSampleV2 (208 bytes, the same field names and offsets)."""
    import numpy as np

    return np.dtype(SensorSampleV2)


def native_batches(client, n: int, timeout_s: float):
    """The recorder of the native backend: NumPy arrays of up to n samples each (see samples())."""
    import numpy as np  # only recorders need it

    dtype = sample_dtype()
    while True:
        raw, final = client._record(n, timeout_s)
        yield np.frombuffer(raw, dtype=dtype)
        if final:
            return


# Live tuning (qrm/<instance>/params, request-response).
PARAM_GET, PARAM_SET, PARAM_LIST = 1, 2, 3
ALLOW_LOOSER = 1
PARAM_STATUS = ("ok", "unknown_name", "not_tunable", "not_finite", "out_of_range", "unstable", "looser_limit",
                "wrong_version", "bad_request", "no_such_index", "run_ending", "log_full")


class ParamRequestV2(ctypes.Structure):
    """qrm::ParamRequestV2, 64 bytes: GET, SET or LIST one tunable parameter."""

    _fields_ = [
        ("version", ctypes.c_uint32), ("op", ctypes.c_uint32), ("flags", ctypes.c_uint32),
        ("index", ctypes.c_uint32), ("request_id", ctypes.c_uint64), ("value", ctypes.c_double),
        ("name", ctypes.c_char * 32),
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::ParamRequestV2"


class ParamResponseV2(ctypes.Structure):
    """qrm::ParamResponseV2, 376 bytes: the plant's answer (status 0 accepted, else the reason)."""

    _fields_ = [
        ("version", ctypes.c_uint32), ("status", ctypes.c_uint32), ("request_id", ctypes.c_uint64),
        ("value", ctypes.c_double), ("previous", ctypes.c_double), ("min", ctypes.c_double),
        ("max", ctypes.c_double), ("step", ctypes.c_uint64), ("changes", ctypes.c_uint32),
        ("index", ctypes.c_uint32), ("count", ctypes.c_uint32), ("tighter_only", ctypes.c_uint32),
        ("name", ctypes.c_char * 32), ("unit", ctypes.c_char * 16), ("reason", ctypes.c_char * 256),
    ]

    @staticmethod
    def type_name() -> str:
        return "qrm::ParamResponseV2"

    def as_dict(self) -> dict:
        """The answer as the native backend gives it."""
        text = lambda b: b.decode("utf-8", "replace")  # noqa: E731
        return {"name": text(self.name), "value": self.value, "previous": self.previous,
                "unit": text(self.unit), "min": self.min, "max": self.max, "step": self.step,
                "status": PARAM_STATUS[self.status] if self.status < len(PARAM_STATUS) else "unknown_status",
                "reason": text(self.reason), "changes": self.changes, "tighter_only": self.tighter_only == 1,
                "index": self.index, "count": self.count}
