"""A skyhook damper controller for a qrm-hil plant, in plain Python.

    python clients/python/skyhook.py INSTANCE [--take-over]

Exits 1 when the plant does not apply its commands (another controller owns the
damper, or took it over), naming the owner's process.
"""

import math
import sys
import time

from qrm_client import FINAL, NotOwner, PlantClient, TakenOver

C_SKY_N_S_M = 2000.0   # skyhook damping on the chassis [N s/m]
ARM_M = 0.4            # joint B to wheel centre [m] (Table 1)
MAX_TORQUE_NM = 400.0  # actuator limit [N m]


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    instance = args[0] if args else "default"
    plant = PlantClient(instance, node_name="qrm-py-skyhook", take_over="--take-over" in sys.argv)
    answered, t0 = 0, time.monotonic()
    while True:
        try:
            s = plant.next_sample()
        except (NotOwner, TakenOver) as e:
            print(f"skyhook.py: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        # Push the chassis with F = -c z_dot: T_a = -F a cos(beta) (docs/model.md §5).
        t_a = C_SKY_N_S_M * s.z_dot_m_s * ARM_M * math.cos(s.beta_rad)
        plant.send_damper(s, max(-MAX_TORQUE_NM, min(MAX_TORQUE_NM, t_a)))
        answered += 1
        if s.flags & FINAL:
            break
    rate = answered / max(time.monotonic() - t0, 1e-9)
    print(f"skyhook.py: answered {answered} samples ({rate:.0f} per second)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
