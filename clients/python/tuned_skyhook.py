"""The skyhook controller that also tunes the plant it drives (live tuning from Python).

    python clients/python/tuned_skyhook.py INSTANCE AT_STEP NAME VALUE

Before it answers sample AT_STEP - 1 it asks for NAME = VALUE; a lockstep plant takes the request once
that answer is in, and the change acts from step AT_STEP (in realtime the answer says the step).
"""

import math
import sys

from qrm_client import PlantClient, Tuner

C_SKY_N_S_M, ARM_M, MAX_TORQUE_NM = 2000.0, 0.4, 400.0  # skyhook gain, Table 1's a, actuator limit


def main() -> int:
    instance, at, name, value = sys.argv[1], int(sys.argv[2]), sys.argv[3], float(sys.argv[4])
    plant, tuner, asked = PlantClient(instance, "qrm-py-tuned-skyhook"), Tuner(instance), None
    for s in plant.samples():
        if s.step + 1 == at:
            asked = tuner.submit(name, value)
        t_a = C_SKY_N_S_M * s.z_dot_m_s * ARM_M * math.cos(s.beta_rad)
        plant.send(torque_nm=min(max(t_a, -MAX_TORQUE_NM), MAX_TORQUE_NM))
    r = asked.wait()
    print(f"{r['name']} = {r['value']:g} {r['unit']} from step {r['step']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
