"""Checks a plant FMU with FMPy against a `qrm simulate --inputs sampled` trajectory.

    check_plant_fmu.py PLANT.fmu TRAJECTORY.csv

The FMU gets the trajectory's plate (unless its road is baked in) and torque
sequence; every check compares bits (the IEEE 754 pattern of each float):
1. FMPy's own loop (FMU2Slave / FMU3Slave): inputs set at t_k, every output
   read, doStep to t_k+1: each row equals the trajectory's, outputs that
   depend on the inputs at once (z_ddot, F_z, F_x) included;
2. get-state, ten steps, set-state, the same ten steps: the same bits twice;
3. fmpy.simulate_fmu with the sequence as an input signal, and the
   `fmpy simulate` command with it as an input CSV: the state columns equal
   the trajectory's (FMPy reads an output after doStep and before it sets
   the next inputs, so outputs that feed through are not of row k there).
Prints one line per check; exits 1 on the first difference, naming it.
"""

import csv
import struct
import subprocess
import sys
import tempfile
import os

import numpy as np
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

STATE = ["z_m", "beta_rad", "phi_rad", "z_dot_m_s", "beta_dot_rad_s", "phi_dot_rad_s", "delta_m"]
FEEDTHROUGH = ["z_ddot_m_s2", "fz_n", "fx_n"]
PLATE = ["u_m", "u_dot_m_s"]


def bits(x):
    return struct.pack("<d", float(x))


def fail(what):
    print(f"DIFFERENT: {what}")
    sys.exit(1)


def read_trajectory(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return rows


def same(a, b, what):
    if bits(a) != bits(b):
        fail(f"{what}: FMU {a!r} trajectory {b!r}")


class Loop:
    """The FMU stepped by FMPy's slave classes, row by row."""

    def __init__(self, path):
        self.md = read_model_description(path)
        self.dir = extract(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        cs = self.md.coSimulation
        cls = FMU2Slave if self.md.fmiVersion == "2.0" else FMU3Slave
        self.fmi3 = self.md.fmiVersion == "3.0"
        self.fmu = cls(guid=self.md.guid, unzipDirectory=self.dir,
                       modelIdentifier=cs.modelIdentifier, instanceName="check")
        self.fmu.instantiate()
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()

    def get(self, names):
        refs = [self.vr[n] for n in names]
        return self.fmu.getFloat64(refs) if self.fmi3 else self.fmu.getReal(refs)

    def get_flags(self):
        return self.fmu.getBoolean([self.vr["contact"], self.vr["slip"]])

    def set_inputs(self, row):
        refs = [self.vr[n] for n in self.inputs]
        values = [float(row[n]) for n in self.inputs]
        if self.fmi3:
            self.fmu.setFloat64(refs, values)
        else:
            self.fmu.setReal(refs, values)

    def step(self, t, h):
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


def check_loop(path, rows, dt):
    loop = Loop(path)
    loop.set_inputs(rows[0])
    loop.fmu.exitInitializationMode()
    baked = "u_m" not in loop.inputs
    columns = STATE + FEEDTHROUGH + (PLATE if baked else [])
    for k, row in enumerate(rows):
        if k > 0:
            loop.set_inputs(row)
        for name, value in zip(columns, loop.get(columns)):
            same(value, float(row[name]), f"loop row {k} {name}")
        contact, slip = loop.get_flags()
        if (int(bool(contact)), int(bool(slip))) != (int(row["contact"]), int(row["slip"])):
            fail(f"loop row {k} contact/slip: FMU {contact}/{slip} trajectory {row['contact']}/{row['slip']}")
        if k + 1 < len(rows):
            loop.step(k * dt, dt)
    print(f"loop: {len(rows)} rows equal, {len(columns) + 2} columns each "
          f"(FMI {loop.md.fmiVersion}, {'baked road' if baked else 'plate inputs'})")
    return loop


def check_state(path, rows, dt):
    loop = Loop(path)
    loop.set_inputs(rows[0])
    loop.fmu.exitInitializationMode()
    k0 = min(len(rows) // 2, 500)
    for k in range(k0):
        if k > 0:
            loop.set_inputs(rows[k])
        loop.step(k * dt, dt)
    saved = loop.fmu.getFMUState()
    runs = []
    for _ in range(2):
        loop.fmu.setFMUState(saved)
        got = []
        for k in range(k0, k0 + 10):
            loop.set_inputs(rows[k])
            got.append([bits(v) for v in loop.get(STATE)])
            loop.step(k * dt, dt)
        runs.append(got)
    if runs[0] != runs[1]:
        fail("get-state/step/set-state/step: the two runs differ")
    for i, k in enumerate(range(k0, k0 + 10)):
        if runs[0][i] != [bits(float(rows[k][n])) for n in STATE]:
            fail(f"state run row {k}: differs from the trajectory")
    if loop.fmi3:
        blob = loop.fmu.serializeFMUState(saved)
        again = loop.fmu.deserializeFMUState(blob)
    else:
        blob = loop.fmu.serializeFMUstate(saved)
        again = loop.fmu.deSerializeFMUstate(blob)
    loop.fmu.setFMUState(again)
    loop.set_inputs(rows[k0])
    if [bits(v) for v in loop.get(STATE)] != runs[0][0]:
        fail("a serialized and deserialized state differs")
    print(f"state: set back at step {k0} twice, 10 steps each: the same bits, the trajectory's; "
          f"serialized ({len(blob)} bytes) and back: the same")
    # A reset starts the run again from the start values: the first rows again.
    loop.fmu.reset()
    if loop.fmi3:
        loop.fmu.enterInitializationMode(startTime=0.0)
    else:
        loop.fmu.setupExperiment(startTime=0.0)
        loop.fmu.enterInitializationMode()
    loop.set_inputs(rows[0])
    loop.fmu.exitInitializationMode()
    for k in range(10):
        if k > 0:
            loop.set_inputs(rows[k])
        for name, value in zip(STATE, loop.get(STATE)):
            same(value, float(rows[k][name]), f"after reset, row {k} {name}")
        loop.step(k * dt, dt)
    print("reset: the first 10 rows again, bit for bit")


def signal(rows, inputs, dt):
    dtype = [("time", np.float64)] + [(n, np.float64) for n in inputs]
    sig = np.zeros(len(rows), dtype=dtype)
    sig["time"] = np.arange(len(rows)) * dt
    for n in inputs:
        sig[n] = [float(r[n]) for r in rows]
    return sig


def compare_states(result, rows, what):
    if len(result) != len(rows):
        fail(f"{what}: {len(result)} rows, the trajectory {len(rows)}")
    for k, row in enumerate(rows):
        for n in STATE:
            same(result[n][k], float(row[n]), f"{what} row {k} {n}")
    print(f"{what}: {len(rows)} rows, the state equal bit for bit")


def check_simulate(path, rows, dt, inputs):
    stop = (len(rows) - 1) * dt
    sig = signal(rows, inputs, dt) if inputs else None
    result = simulate_fmu(path, start_time=0.0, stop_time=stop, output_interval=dt,
                          input=sig, output=STATE, fmi_type="CoSimulation")
    compare_states(result, rows, "fmpy.simulate_fmu")
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "out.csv")
        cmd = [sys.executable, "-m", "fmpy", "simulate", path, "--interface-type", "CoSimulation",
               "--start-time", "0", "--stop-time", repr(stop), "--output-interval", repr(dt),
               "--output-file", out, "--output-variables"] + STATE
        if inputs:
            inp = os.path.join(tmp, "in.csv")
            with open(inp, "w") as f:
                f.write(",".join(["time"] + inputs) + "\n")
                for t, row in zip(sig["time"], rows):
                    f.write(",".join([repr(float(t))] + [row[n] for n in inputs]) + "\n")
            cmd += ["--input-file", inp]
        subprocess.run(cmd, check=True)
        with open(out) as f:
            got = list(csv.DictReader(f))
        result = {n: [float(r[n]) for r in got] for n in STATE}
        result_len = len(got)

        class R(dict):
            def __len__(self):
                return result_len

        compare_states(R(result), rows, "fmpy simulate")


def main():
    path, trajectory = sys.argv[1], sys.argv[2]
    rows = read_trajectory(trajectory)
    dt = float(rows[1]["t_s"]) - float(rows[0]["t_s"])
    dt = round(dt * 1e9) / 1e9
    loop = check_loop(path, rows, dt)
    check_state(path, rows, dt)
    check_simulate(path, rows, dt, loop.inputs)


if __name__ == "__main__":
    main()
