"""Bad calls into a plant FMU through FMPy, each refused with a logged reason.

    check_refusals.py PLANT.fmu

FMPy prints the FMU's log messages (`[ERROR] ...`); this script prints one
`refused: <call>` line per refusal and `usable: <what>` where the instance
went on working afterwards. The test reads both.
"""

import math
import os
import shutil
import sys
import tempfile

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.fmi1 import FMICallException


def open_fmu(path, unzip=None):
    md = read_model_description(path)
    unzip = unzip or extract(path)
    cls = FMU2Slave if md.fmiVersion == "2.0" else FMU3Slave
    fmu = cls(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="refusals")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return md, fmu, vr, unzip


def refused(what, call):
    try:
        call()
    except FMICallException as e:
        print(f"refused: {what} (status {e.status})", flush=True)
        return
    except Exception as e:  # instantiate raises a plain Exception
        print(f"refused: {what} ({e})", flush=True)
        return
    print(f"ACCEPTED: {what}", flush=True)
    sys.exit(1)


def main():
    path = sys.argv[1]
    md, fmu, vr, unzip = open_fmu(path)
    fmi3 = md.fmiVersion == "3.0"
    set_real = fmu.setFloat64 if fmi3 else fmu.setReal
    get_real = fmu.getFloat64 if fmi3 else fmu.getReal
    fmu.instantiate()
    if fmi3:
        fmu.enterInitializationMode(startTime=0.0)
    else:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    refused("c_s_nm_rad = -1", lambda: set_real([vr["c_s_nm_rad"]], [-1.0]))
    refused("dt_s = inf", lambda: set_real([vr["dt_s"]], [math.inf]))
    refused("a value reference of no variable", lambda: set_real([9999], [1.0]))
    refused("setting the output z_m", lambda: set_real([vr["z_m"]], [0.0]))
    print(f"usable: c_s_nm_rad is still {get_real([vr['c_s_nm_rad']])[0]}", flush=True)
    fmu.exitInitializationMode()
    refused("u_m = NaN", lambda: set_real([vr["u_m"]], [math.nan]))
    refused("t_a_nm = 1e9", lambda: set_real([vr["t_a_nm"]], [1e9]))
    refused("a fixed parameter after initialization", lambda: set_real([vr["m_c_kg"]], [150.0]))
    dt = get_real([vr["dt_s"]])[0]
    refused("a step of 1.5 dt_s", lambda: fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.5 * dt))
    refused("a step from another time", lambda: fmu.doStep(currentCommunicationPoint=1.0, communicationStepSize=dt))
    refused("a step of -dt_s", lambda: fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=-dt))
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=dt)
    fmu.doStep(currentCommunicationPoint=dt, communicationStepSize=3 * dt)
    print(f"usable: stepped to t = {get_real([vr['time']])[0]} after the refusals", flush=True)
    fmu.terminate()
    refused("doStep after terminate", lambda: fmu.doStep(currentCommunicationPoint=4 * dt, communicationStepSize=dt))
    fmu.reset()
    print(f"usable: reset, time {get_real([vr['time']])[0]}", flush=True)
    fmu.freeInstance()

    # Resources changed after export: the token no longer matches.
    tampered = tempfile.mkdtemp()
    try:
        shutil.copytree(unzip, tampered, dirs_exist_ok=True)
        manifest = os.path.join(tampered, "resources", "qrm_fmu.toml")
        with open(manifest) as f:
            text = f.read()
        with open(manifest, "w") as f:
            f.write(text.replace("duration_s = ", "duration_s = 1", 1))
        _, fmu2, _, _ = open_fmu(path, unzip=tampered)
        refused("instantiate with changed resources", lambda: fmu2.instantiate())
    finally:
        shutil.rmtree(tampered, ignore_errors=True)


if __name__ == "__main__":
    main()
