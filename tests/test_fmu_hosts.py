"""The FMUs in real co-simulation hosts: a ship surge FMU towing the cable FMU through a compressed
release manoeuvre on fmpy, OSP libcosim and ecos (identical results), and a plain C host with an
empty environment, an odd unpack folder, clean exits and reloads."""
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pythonfmu")
fmpy = pytest.importorskip("fmpy")

from fmu.build import build_fmu, build_ship_fmu  # noqa: E402
from fmu.cabletow_ship_slave import ShipSurge  # noqa: E402
from fmu.cosim_example import HOSTS, Manoeuvre, load_ecospy  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHIP = {"mass": 2.0e4, "resistance_coefficient": 2100.0, "initial_velocity": 0.0}
THRUST = 5000.0      # N, the ShipSurge default thrust input
RELEASE = Manoeuvre(stop_time=75.0, step=0.2, payout_start=30.0, payout_stop=55.0, rate=1.0, ramp=2.0,
                    cable={"cable.elements": 4, "solver.dt": 0.1, "winch.element_length": 15.0}, ship=SHIP)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmu_hosts")
    return build_fmu(out_dir=out), build_ship_fmu(out)


@pytest.fixture(scope="module")
def fmpy_run(fmus):
    return HOSTS["fmpy"](*fmus, RELEASE)


def _at(res, t):
    return int(np.argmin(np.abs(res["time"] - t)))


def test_payout_adds_the_commanded_length(fmpy_run):
    r = fmpy_run
    assert r["cable_length"][_at(r, 29.0)] == 60.0
    # trapezoid 0 -> 1 m/s -> 0 with equal ramps: area = rate * (payout_stop - payout_start) = 25 m, paid
    # out through the winch drive, whose tail 18 s after the ramp is below 0.5 e^-18 m ~ 1e-8 m
    assert r["cable_length"][-1] == pytest.approx(85.0, abs=1e-7)
    assert r["depth"][-1] > r["depth"][_at(r, 29.0)] + 10.0       # the released body goes deeper


def test_ship_feels_the_tow_force_every_step(fmpy_run):
    """Each step's mean ship acceleration equals (thrust - k u|u| + F_x) / m with F_x the cable force
    passed at the step start: the coupling is closed both ways."""
    r, m, k = fmpy_run, SHIP["mass"], SHIP["resistance_coefficient"]
    u = np.concatenate([[SHIP["initial_velocity"]], r["ship_velocity"]])
    fx = np.concatenate([[0.0], r["force_x"][:-1]])      # force held over each step (at its start)
    u_mid = 0.5 * (u[1:] + u[:-1])
    lhs = m * np.diff(u) / RELEASE.step
    rhs = THRUST - k * u_mid * np.abs(u_mid) + fx
    assert np.max(np.abs(lhs - rhs)) < 2e-3 * THRUST
    assert np.min(fx[5:]) < -300.0                          # the cable does pull the ship back


def test_ship_slows_as_tension_rises_during_payout(fmpy_run):
    r = fmpy_run
    free_speed = np.sqrt(THRUST / SHIP["resistance_coefficient"])       # 1.543 m/s without the cable
    before, after = _at(r, 30.0), _at(r, 75.0)
    assert r["ship_velocity"][before] < free_speed - 0.05
    # quasi-steady tow (the body still trails back slowly): thrust ~ hull resistance + cable pull
    u0, k = r["ship_velocity"][before], SHIP["resistance_coefficient"]
    assert np.sqrt((THRUST + r["force_x"][before]) / k) == pytest.approx(u0, rel=1e-2)
    assert np.sqrt((THRUST + r["force_x"][after]) / k) == pytest.approx(r["ship_velocity"][after], rel=3e-3)
    assert r["ship_velocity"][after] < u0 - 0.005
    pull_before = -np.mean(r["force_x"][_at(r, 25.0):before])
    pull_after = -np.mean(r["force_x"][_at(r, 70.0):after])
    assert pull_after > pull_before + 100.0
    assert np.mean(r["tension_top"][_at(r, 70.0):after]) > np.mean(r["tension_top"][_at(r, 25.0):before])


@pytest.mark.parametrize("host", ["libcosim", "ecos"])
def test_hosts_give_identical_results(fmus, fmpy_run, host):
    if host == "libcosim":
        pytest.importorskip("libcosimpy")
    else:
        try:
            load_ecospy()
        except (ImportError, OSError) as exc:
            pytest.skip(f"ecospy not usable: {exc}")
    other = HOSTS[host](*fmus, RELEASE)
    assert other.keys() == fmpy_run.keys()
    for key, values in fmpy_run.items():
        assert np.array_equal(other[key], values), key


def test_ship_fmu_agrees_with_its_python_class(fmus):
    """The ShipSurge FMU in fmpy equals the slave class stepped directly."""
    res = fmpy.simulate_fmu(str(fmus[1]), start_time=0.0, stop_time=10.0, output_interval=0.5,
                            start_values={"mass": 2.0e4, "initial_velocity": 0.0},
                            output=["velocity_x", "position_x"])
    ship = ShipSurge(instance_name="direct")
    ship.mass, ship.initial_velocity = 2.0e4, 0.0
    ship.exit_initialization_mode()
    for _ in range(20):
        ship.do_step(0.0, 0.5)
    assert res["velocity_x"][-1] == ship.velocity_x and res["position_x"][-1] == ship.position_x
    # no cable: u(t) = u_inf tanh(t u_inf k / m) from rest
    u_inf = np.sqrt(THRUST / 2100.0)
    assert ship.velocity_x == pytest.approx(u_inf * np.tanh(10.0 * u_inf * 2100.0 / 2.0e4), rel=1e-6)


ODD_FOLDER = "unpack a b ø#%"      # a space, a non-ASCII letter, '#' and '%' (Windows user folders)
EXITS = 10                         # bench/fmu_host_exits.py runs 100 (and 20 load/unload cycles)


@pytest.fixture(scope="module")
def c_host(fmus, tmp_path_factory):
    """(host executable, unpack folder with odd characters, guid, value references)."""
    tmp = tmp_path_factory.mktemp("c_host")
    exe = tmp / "cabletow_host"
    subprocess.run(["cc", "-O2", "-o", str(exe), str(REPO / "fmu" / "c_host" / "cabletow_host.c"), "-ldl"],
                   check=True, timeout=120)
    unzip = tmp / ODD_FOLDER / "CableTow"
    zipfile.ZipFile(fmus[0]).extractall(unzip)
    root = ET.parse(unzip / "modelDescription.xml").getroot()
    vr = {sv.get("name"): sv.get("valueReference") for sv in root.find("ModelVariables")}
    return exe, unzip, root.get("guid"), vr


def _run_c_host(c_host, steps=10, cycles=1):
    exe, unzip, guid, vr = c_host
    args = ["env", "-i", str(exe), "--cycles", str(cycles), str(unzip), guid, str(steps), "0.2",
            f"{vr['ship.velocity_x']}=1.543", f"{vr['solver.dt']}=0.1", "--", vr["cable.tension_top"],
            vr["vehicle.depth"]]
    return subprocess.run(args, capture_output=True, text=True, timeout=300)


def _fmpy_reference(fmus, unzip, vr, steps=10):
    md = fmpy.read_model_description(str(fmus[0]))
    ref = fmpy.fmi2.FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier="CableTow",
                              instanceName="py")
    ref.instantiate()
    ref.setupExperiment(startTime=0.0)
    ref.enterInitializationMode()
    ref.setReal([int(vr["ship.velocity_x"]), int(vr["solver.dt"])], [1.543, 0.1])
    ref.exitInitializationMode()
    outs = [int(vr["cable.tension_top"]), int(vr["vehicle.depth"])]
    expected = [[0.0, *ref.getReal(outs)]]
    for k in range(steps):
        ref.doStep(currentCommunicationPoint=k * 0.2, communicationStepSize=0.2)
        expected.append([(k + 1) * 0.2, *ref.getReal(outs)])
    ref.terminate()
    ref.freeInstance()
    return np.array(expected)


def _rows(stdout):
    return np.array([[float(x) for x in line.split(",")] for line in stdout.split()])


def _only_fmu_log_lines(stderr):
    return [line for line in stderr.splitlines() if not line.startswith("[c_host ")] == []


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_c_host_with_an_empty_environment_and_an_odd_unpack_folder(fmus, c_host):
    """No LD_PRELOAD, PYTHONHOME or PYTHONPATH (env -i), an unpack folder with ' ', 'ø', '#' and '%'
    (percent-encoded in the URI), a host that returns from main: the same numbers as fmpy, bit for bit."""
    run = _run_c_host(c_host)
    assert run.returncode == 0, run.stderr
    assert _only_fmu_log_lines(run.stderr), run.stderr
    assert ODD_FOLDER in run.stderr                  # the FMU's log names its core's folder, '%' intact
    rows = _rows(run.stdout)
    assert rows.shape == (11, 3)
    assert np.array_equal(rows, _fmpy_reference(fmus, c_host[1], c_host[3]))


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_c_host_exits_cleanly_every_time_and_reloads(c_host):
    runs = [_run_c_host(c_host, steps=2) for _ in range(EXITS)]
    assert [r.returncode for r in runs] == [0] * EXITS, [r.stderr[-300:] for r in runs if r.returncode]
    assert all(_only_fmu_log_lines(r.stderr) and r.stdout == runs[0].stdout for r in runs)
    cycles = _run_c_host(c_host, steps=2, cycles=3)   # dlopen, run, free, dlclose, three times
    assert cycles.returncode == 0, cycles.stderr
    assert cycles.stdout == runs[0].stdout * 3


def _ecos_cli(tmp_path):
    """The ecos command line from the ecospy wheel, made runnable in tmp_path (the wheel installs it
    without the execute bit; its libtbb.so.12 comes from the tbb wheel in sys.prefix/lib), or None."""
    try:
        import ecospy
    except (ImportError, OSError):
        return None
    binaries = Path(ecospy.__file__).parent / "binaries"
    tbb = sorted(Path(sys.prefix, "lib").glob("libtbb.so.12*"))
    if not (binaries / "ecos").is_file() or not (binaries / "proxyfmu").is_file() or not tbb:
        return None
    folder = tmp_path / "ecos_cli"
    folder.mkdir()
    for name in ("ecos", "proxyfmu"):
        shutil.copy2(binaries / name, folder / name)
        (folder / name).chmod(0o755)
    for lib in tbb:
        shutil.copy2(lib, folder / lib.name)
    return folder


def test_ecos_command_line_runs_the_fmu_with_an_empty_environment(fmus, tmp_path):
    """The ecos CLI (a C++ host without Python; issue 11: exit 139, no output) in an odd folder. Its own
    libtbb is the only thing on its library path; the FMU needs no environment."""
    folder = _ecos_cli(tmp_path)
    if folder is None:
        pytest.skip("the ecos command line (ecospy + tbb wheels) is not installed")
    work = tmp_path / ODD_FOLDER
    work.mkdir()
    shutil.copy2(fmus[0], work / "CableTow.fmu")
    run = subprocess.run(["env", "-i", f"LD_LIBRARY_PATH={folder}", str(folder / "ecos"), "simulate", "--path",
                          "CableTow.fmu", "--stopTime", "2", "--stepSize", "0.1"], cwd=work, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    rows = (work / "CableTow.csv").read_text().splitlines()
    header = [h.strip() for h in rows[0].split(",")]
    depth = header.index("instance::vehicle.depth[REAL]")
    assert len(rows) >= 20
    assert float(rows[-1].split(",")[depth]) == pytest.approx(60.0, rel=1e-3)


def test_ssp_package_runs_in_libcosim_like_the_coupled_example(fmus, tmp_path):
    """fmu/ssp.py packs ship + cable, their connections and parameters into CableTowShip.ssp; libcosim runs it
    and gives exactly the coupled example's results on libcosim for the same constant payout."""
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from fmu.cosim_example import CABLE_OUTPUTS, SHIP_OUTPUTS
    from fmu.ssp import build_ssp

    m = Manoeuvre(stop_time=10.0, step=0.2, payout_start=-100.0, payout_stop=1e6, rate=0.5, ramp=1.0,
                  cable=RELEASE.cable, ship=SHIP)                  # 0.5 m/s all the way
    ssp = build_ssp(tmp_path, *fmus, cable=m.cable, ship=m.ship, payout_rate=m.rate, stop_time=m.stop_time)
    expected = HOSTS["libcosim"](*fmus, m)

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_ssp_file(str(ssp), step_size=int(round(m.step * 1e9)))
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    index = {name: ex.slave_index_from_instance_name(name) for name in ("cable", "ship")}
    vrs = {name: {v.name: v.valueReference for v in fmpy.read_model_description(str(f)).modelVariables}
           for name, f in zip(("cable", "ship"), fmus)}
    rows = {key: [] for key in [*CABLE_OUTPUTS, *SHIP_OUTPUTS]}
    for _ in range(m.steps):
        assert ex.step()
        for name, outputs in (("cable", CABLE_OUTPUTS), ("ship", SHIP_OUTPUTS)):
            values = observer.last_real_values(index[name], [vrs[name][v] for v in outputs.values()])
            for key, value in zip(outputs, values):
                rows[key].append(value)
    for key, values in rows.items():
        assert np.array_equal(np.array(values), expected[key]), key
    # 0.5 m/s from the start through the winch drive (0.5 m/s^2, 1 s): the step is within its linear band,
    # r = 0.5 (1 - e^-t), which pays out 0.5 (T - (1 - e^-T)) m
    assert rows["cable_length"][-1] == pytest.approx(60.0 + 0.5 * (m.stop_time - 1.0 + np.exp(-m.stop_time)),
                                                     abs=1e-9)


def test_ecos_command_line_runs_the_ssp_package_out_of_process(fmus, tmp_path):
    """The SSP package with ecos's proxyfmu:// sources: each FMU in a process of its own (proxyfmu, no Python
    in it), parameters from the package's parameter set; the winch pays out 0.5 m/s for 10 s."""
    from fmu.ssp import build_ssp

    folder = _ecos_cli(tmp_path)
    if folder is None:
        pytest.skip("the ecos command line (ecospy + tbb wheels) is not installed")
    ssp = build_ssp(tmp_path / ODD_FOLDER, *fmus, cable=RELEASE.cable, ship=SHIP, payout_rate=0.5, stop_time=10.0,
                    proxy=True)
    # ecos finds proxyfmu on PATH and unpacks with the system's unzip (/usr/bin)
    env = ["env", "-i", f"PATH={folder}:/usr/bin:/bin", f"LD_LIBRARY_PATH={folder}"]
    run = subprocess.run([*env, str(folder / "ecos"), "simulate", "--path", str(ssp), "--stopTime", "10",
                          "--stepSize", "0.1", "--parameterSet", "initial"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert "External process for instance 'cable' returned with status 0" in run.stdout + run.stderr
    rows = (tmp_path / "CableTowShip.csv").read_text().splitlines()
    header = [h.strip() for h in rows[0].split(",")]
    last = rows[-1].split(",")
    # 0.5 m/s through the winch drive from rest (see the libcosim test above): 60 + 0.5 (10 - 1 + e^-10) m,
    # exact to 1e-9 there; ecos's CSV prints six decimals (64.500023), so to half a unit of the sixth
    assert float(last[header.index("cable::cable.unstretched_length[REAL]")]) == \
        pytest.approx(60.0 + 0.5 * (9.0 + np.exp(-10.0)), abs=5e-7 + 1e-9)
    assert float(last[header.index("ship::velocity_x[REAL]")]) > 0.1          # the ship got going
