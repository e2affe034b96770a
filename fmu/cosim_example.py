"""Coupled co-simulation example: ShipSurge.fmu tows CableTow.fmu through the paper's release manoeuvre.

The ship's surge velocity drives the cable's tow point (``ship.velocity_x``); the force the cable
exerts on the ship (``cable.force_x``) acts back on the ship (``tow_force_x``). Both FMUs step at a
fixed communication step with the exchange at the step start (Jacobi), the winch payout rate is
given by the master. The same coupling runs on three hosts: fmpy's FMU2Slave (a hand-written master
loop), OSP libcosim (``libcosimpy``) and ``ecospy``. Each returns a dict of arrays (SI units):
``time``, ``ship_velocity``, ``ship_position``, ``tension_top``, ``force_x``, ``depth``,
``cable_length``, ``payout_rate`` sampled after every communication step.

Command line: ``python -m fmu.cosim_example [--host fmpy|libcosim|ecos] [--out DIR]``.
"""
import argparse
import ctypes
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CABLE_OUTPUTS = {"tension_top": "cable.tension_top", "force_x": "cable.force_x", "depth": "vehicle.depth",
                 "cable_length": "cable.unstretched_length"}
SHIP_OUTPUTS = {"ship_velocity": "velocity_x", "ship_position": "position_x"}
PAYOUT = "winch.payout_rate"


@dataclass
class Manoeuvre:
    """The paper's release manoeuvre, compressible in time: the ship starts from rest under constant
    thrust with the cable hanging, the winch ramps up to ``rate`` (m/s) over ``ramp`` s at
    ``payout_start``, holds, ramps down from ``payout_stop``. Times in s. The paper's own timing is
    ``Manoeuvre(stop_time=700, payout_start=360, payout_stop=420)`` with the 60 m -> 120 m payout."""
    stop_time: float = 700.0
    step: float = 0.1
    payout_start: float = 360.0
    payout_stop: float = 420.0
    rate: float = 1.0
    ramp: float = 2.0
    cable: dict = field(default_factory=dict)    # CableTow parameters {name: value}
    ship: dict = field(default_factory=lambda: {"initial_velocity": 0.0})

    @property
    def steps(self) -> int:
        return int(round(self.stop_time / self.step))

    def payout(self, t: float) -> float:
        """Payout rate (m/s) at time t: trapezoid 0 -> rate -> 0."""
        up = (t - self.payout_start) / self.ramp
        down = (self.payout_stop + self.ramp - t) / self.ramp
        return self.rate * min(1.0, max(0.0, min(up, down)))

    def held_payout(self, k: int) -> float:
        """Payout rate held over step k: its value mid-step (the mean for the linear ramps)."""
        return self.payout((k + 0.5) * self.step)


def _variables(fmu) -> tuple:
    """({name: value reference}, {name: FMI type name}) of an FMU."""
    from fmpy import read_model_description

    variables = read_model_description(str(fmu)).modelVariables
    return {v.name: v.valueReference for v in variables}, {v.name: v.type for v in variables}


def _record(rows: list, k: int, m: Manoeuvre, cable: dict, ship: dict):
    """Row after step k (time (k + 1) * step; payout_rate = the rate held over that step)."""
    rows.append({"time": (k + 1) * m.step, "payout_rate": m.held_payout(k),
                 **{key: cable[name] for key, name in CABLE_OUTPUTS.items()},
                 **{key: ship[name] for key, name in SHIP_OUTPUTS.items()}})


def _arrays(rows: list) -> dict:
    return {key: np.array([r[key] for r in rows]) for key in rows[0]}


def run_fmpy(cable_fmu, ship_fmu, m: Manoeuvre) -> dict:
    """Hand-written fixed-step Jacobi master on fmpy's FMU2Slave."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    slaves, vrs, dirs = {}, {}, []
    for name, path, params in (("cable", cable_fmu, m.cable), ("ship", ship_fmu, m.ship)):
        md = read_model_description(str(path))
        unzip = extract(str(path))
        dirs.append(unzip)
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        vr, types = _variables(path)
        for key, value in params.items():
            setter = {"Integer": s.setInteger, "String": s.setString}.get(types[key], s.setReal)
            setter([vr[key]], [value])
        s.exitInitializationMode()
        slaves[name], vrs[name] = s, vr
    cable, ship = slaves["cable"], slaves["ship"]

    def read(s, vr, names):
        return dict(zip(names, s.getReal([vr[n] for n in names])))

    rows = []
    try:
        c = read(cable, vrs["cable"], list(CABLE_OUTPUTS.values()))
        sh = read(ship, vrs["ship"], list(SHIP_OUTPUTS.values()))
        for k in range(m.steps):
            t = k * m.step
            cable.setReal([vrs["cable"]["ship.velocity_x"], vrs["cable"][PAYOUT]],
                          [sh["velocity_x"], m.held_payout(k)])
            ship.setReal([vrs["ship"]["tow_force_x"]], [c["cable.force_x"]])
            cable.doStep(currentCommunicationPoint=t, communicationStepSize=m.step)
            ship.doStep(currentCommunicationPoint=t, communicationStepSize=m.step)
            c = read(cable, vrs["cable"], list(CABLE_OUTPUTS.values()))
            sh = read(ship, vrs["ship"], list(SHIP_OUTPUTS.values()))
            _record(rows, k, m, c, sh)
    finally:
        for s in slaves.values():
            s.terminate()
            s.freeInstance()
        for d in dirs:
            shutil.rmtree(d, ignore_errors=True)
    return _arrays(rows)


def run_libcosim(cable_fmu, ship_fmu, m: Manoeuvre) -> dict:
    """OSP libcosim fixed-step execution; the payout rate is set through an override manipulator."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    step_ns = int(round(m.step * 1e9))
    ex = CosimExecution.from_step_size(step_ns)
    index, vrs = {}, {}
    for name, path in (("cable", cable_fmu), ("ship", ship_fmu)):
        index[name] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(Path(path).resolve()), instance_name=name))
    for name, params, path in (("cable", m.cable, cable_fmu), ("ship", m.ship, ship_fmu)):
        vrs[name], types = _variables(path)
        for key, value in params.items():
            setter = {"Integer": ex.integer_initial_value, "String": ex.string_initial_value}.get(
                types[key], ex.real_initial_value)
            setter(index[name], vrs[name][key], value)
    ex.connect_real_variables(index["ship"], vrs["ship"]["velocity_x"], index["cable"],
                              vrs["cable"]["ship.velocity_x"])
    ex.connect_real_variables(index["cable"], vrs["cable"]["cable.force_x"], index["ship"],
                              vrs["ship"]["tow_force_x"])
    override = CosimManipulator.create_override()
    ex.add_manipulator(override)
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    cable_vr = [vrs["cable"][n] for n in CABLE_OUTPUTS.values()]
    ship_vr = [vrs["ship"][n] for n in SHIP_OUTPUTS.values()]
    rows = []
    for k in range(m.steps):
        override.slave_real_values(index["cable"], [vrs["cable"][PAYOUT]], [m.held_payout(k)])
        if not ex.step():
            raise RuntimeError(f"libcosim step {k} failed: {ex.status()}")
        c = dict(zip(CABLE_OUTPUTS.values(), observer.last_real_values(index["cable"], cable_vr)))
        sh = dict(zip(SHIP_OUTPUTS.values(), observer.last_real_values(index["ship"], ship_vr)))
        _record(rows, k, m, c, sh)
    return _arrays(rows)


def load_ecospy():
    """Import ecospy after loading the ``tbb`` wheel's libtbb (installed in ``sys.prefix/lib``, which
    is not on the library path unless something else put it there)."""
    for lib in sorted(Path(sys.prefix, "lib").glob("libtbb.so.*"), key=lambda p: len(p.name))[:1]:
        ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
    import ecospy

    return ecospy


def run_ecos(cable_fmu, ship_fmu, m: Manoeuvre) -> dict:
    """ecospy (Vico's ecos) fixed-step simulation; the payout rate is set between steps."""
    ecospy = load_ecospy()
    EcosSimulation, EcosSimulationStructure = ecospy.EcosSimulation, ecospy.EcosSimulationStructure

    structure = EcosSimulationStructure()
    structure.add_model("cable", str(Path(cable_fmu).resolve()))
    structure.add_model("ship", str(Path(ship_fmu).resolve()))
    structure.make_real_connection("ship::velocity_x", "cable::ship.velocity_x")
    structure.make_real_connection("cable::cable.force_x", "ship::tow_force_x")
    params = {f"cable::{k}": v for k, v in m.cable.items()}
    params.update({f"ship::{k}": float(v) for k, v in m.ship.items()})
    structure.add_parameter_set("initial", params)
    rows = []
    with EcosSimulation(structure=structure, step_size=m.step) as sim:
        sim.init(parameter_set="initial")
        for k in range(m.steps):
            sim.set_real(f"cable::{PAYOUT}", m.held_payout(k))
            sim.step()
            c = {n: sim.get_real(f"cable::{n}") for n in CABLE_OUTPUTS.values()}
            sh = {n: sim.get_real(f"ship::{n}") for n in SHIP_OUTPUTS.values()}
            _record(rows, k, m, c, sh)
        sim.terminate()
    structure.free()
    return _arrays(rows)


HOSTS = {"fmpy": run_fmpy, "libcosim": run_libcosim, "ecos": run_ecos}


def main(argv=None) -> int:
    """Build both FMUs into a temp folder (or --out) and print the coupled run's key numbers."""
    from .build import build_fmu, build_ship_fmu

    parser = argparse.ArgumentParser(prog="python -m fmu.cosim_example", description=__doc__.splitlines()[0])
    parser.add_argument("--host", choices=sorted(HOSTS), default="fmpy")
    parser.add_argument("--out", help="folder for the FMUs (default: a temporary folder)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        res = HOSTS[args.host](build_fmu(out_dir=out), build_ship_fmu(out), Manoeuvre())
    for t in np.arange(0.0, res["time"][-1] + 1e-9, 50.0):
        k = int(np.argmin(np.abs(res["time"] - t)))
        print(f"t = {res['time'][k]:6.1f} s  ship u = {res['ship_velocity'][k]:6.3f} m/s  "
              f"tension = {res['tension_top'][k]:8.1f} N  depth = {res['depth'][k]:6.2f} m  "
              f"length = {res['cable_length'][k]:6.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
