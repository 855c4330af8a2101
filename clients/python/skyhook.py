"""A skyhook damper controller for a qrm-hil plant, in plain Python.

    python clients/python/skyhook.py INSTANCE [--take-over]

The law is the plant's internal skyhook (docs/model.md §11), bit for bit. Exits 1 when the plant
does not apply its commands (another controller owns the damper, or took it over), naming the owner.
"""

import math
import sys
import time

from qrm_client import NotOwner, PlantClient, TakenOver

C_SKY_N_S_M, ARM_M, MAX_TORQUE_NM = 2000.0, 0.4, 400.0  # skyhook gain, Table 1's a, actuator limit


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    plant = PlantClient(args[0] if args else "default", "qrm-py-skyhook", take_over="--take-over" in sys.argv)
    answered, t0, cos = 0, time.monotonic(), math.cos
    try:
        for s in plant.samples():
            t_a = C_SKY_N_S_M * s.z_dot_m_s * ARM_M * cos(s.beta_rad)
            plant.send(torque_nm=min(max(t_a, -MAX_TORQUE_NM), MAX_TORQUE_NM))
            answered += 1
    except (NotOwner, TakenOver) as e:
        print(f"skyhook.py: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    print(f"skyhook.py: answered {answered} samples ({answered / (time.monotonic() - t0):.0f} per second)")
    if plant.backend == "native":  # its own cost per step, sample taken to torque sent
        print(f"skyhook.py: step cost p50 {plant.reaction_ns(0.5)} ns p99 {plant.reaction_ns(0.99)} ns")
    return 0


if __name__ == "__main__":
    sys.exit(main())
