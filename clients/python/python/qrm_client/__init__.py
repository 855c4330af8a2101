"""qrm-hil controller client for Python.

    from qrm_client import PlantClient
    client = PlantClient("my-instance")
    for s in client.samples():
        client.send(torque_nm=...)

Two backends with one API: the native module (`qrm_client._native`, the Rust client through PyO3,
installed by `pip install ./clients/python`) and, where it is not built, a pure-Python one on the PyPI
`iceoryx2==0.10.0` package. `QRM_CLIENT_BACKEND=native` or `=pure` picks one and fails if it cannot;
`qrm_client.BACKEND` says which is in use. The payload twins (`SensorSampleV2`, ...), the flags and
`sample_dtype()` are the same for both.

Live tuning of a running plant, on both backends: `Tuner(instance).set("c_s", 12000.0)` returns the
answer (its `step`: the first step the change acts over) or raises `Refused` with the plant's reason.
"""

import os

from ._errors import NoPlant, NotOwner, Refused, TakenOver, Timeout
from ._wire import (ALLOW_LOOSER, CONTACT, DELAY_DAMPER_SHIFT, DELAY_ROAD_SHIFT, ESTOP, ESTOP_REQUEST, FALLBACK, FINAL, LIMIT,
                    LOCKSTEP, OVERRUN, OWNERSHIP_GRACE_SAMPLES, PROTOCOL_VERSION, SLIP, TAKE_OVER, TUNED, DamperCommandV2,
                    ParamRequestV2, ParamResponseV2, RoadCommandV2, SensorSampleV2, delay_steps, sample_dtype)

_CHOICE = os.environ.get("QRM_CLIENT_BACKEND", "")
if _CHOICE not in ("", "native", "pure"):
    raise ImportError(f"QRM_CLIENT_BACKEND={_CHOICE!r} is not allowed: one of native, pure (or unset)")

if _CHOICE == "pure":
    from ._pure import PlantClient
else:
    try:
        from ._native import PlantClient
    except ImportError as e:
        if _CHOICE == "native":
            raise ImportError(f"QRM_CLIENT_BACKEND=native, but the native module is not there ({e}): "
                              "build it with `pip install ./clients/python`") from e
        from ._pure import PlantClient

BACKEND = PlantClient.backend if isinstance(PlantClient.backend, str) else "native"

if BACKEND == "pure":
    from ._pure import Tuner
else:
    from ._native import Tuner

__all__ = ["PlantClient", "Tuner", "Refused", "BACKEND", "NoPlant", "NotOwner", "TakenOver", "Timeout", "SensorSampleV2",
           "RoadCommandV2", "DamperCommandV2", "sample_dtype", "PROTOCOL_VERSION", "OWNERSHIP_GRACE_SAMPLES",
           "CONTACT", "SLIP", "OVERRUN", "FALLBACK", "LIMIT", "ESTOP", "LOCKSTEP", "FINAL", "ESTOP_REQUEST",
           "TAKE_OVER", "DELAY_DAMPER_SHIFT", "DELAY_ROAD_SHIFT", "delay_steps", "TUNED", "ALLOW_LOOSER",
           "ParamRequestV2", "ParamResponseV2"]
