"""The `cable-sim` command line, run as a subprocess (`python -m cable_core.cli`).

Physical expectations are independent of the code: the release scenario starts with 60 m of
cable (d = 20 mm, 1.0 kg/m, sea water 1025 kg/m^3) hanging vertically at rest under a body of
1200 N wet weight, so at t = 0 the top tension is 1200 N + 60 m x (1.0 - 1025 pi 0.01^2) g
and the body hangs 60 m deep (plus an elastic stretch of ~5 mm).
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cable_core import cli, kernels
from support import RELEASE, RELEASE_WET_WEIGHT, ROOT

TOP_TENSION_AT_REST = 1200.0 + 60.0 * RELEASE_WET_WEIGHT        # N, about 1599 N
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def cable_sim(*args, cwd: Path) -> subprocess.CompletedProcess:
    """Run `cable-sim ARGS` in a fresh interpreter; output captured as text."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "cable_core.cli", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=240)


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def column(header: list[str], data: np.ndarray, name: str) -> np.ndarray:
    """The CSV column whose header is `name [unit]`."""
    matches = [i for i, h in enumerate(header) if h.split(" [")[0] == name]
    assert len(matches) == 1, f"column {name!r} missing or repeated in {header}"
    return data[:, matches[0]]


BAD_FILE = """
[cable]
length = 60.0
diameter = -0.02
mass_per_length = 1.0
EA = 2e7
[top]
type = "fixed"
position = [0.0, 0.0, 0.0]
[bottom]
type = "free"
"""


def test_validate_accepts_a_shipped_scenario(tmp_path):
    proc = cable_sim("validate", RELEASE, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "valid" in proc.stdout
    assert "[cable]" in proc.stdout and "[solver]" in proc.stdout


@pytest.mark.parametrize("text, args, key", [
    (BAD_FILE, [], "cable.diameter"),
    (BAD_FILE.replace("diameter = -0.02", "diameter = 0.02\nlenght = 3.0"), [], "cable.lenght"),
    (BAD_FILE.replace("-0.02", "0.02"), ["--set", "solver.dt=-1"], "solver.dt"),
])
def test_validate_rejects_bad_input_naming_the_key(tmp_path, text, args, key):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    proc = cable_sim("validate", bad, *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert key in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_validate_missing_file_is_an_input_error(tmp_path):
    proc = cable_sim("validate", tmp_path / "nope.toml", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_run_bad_duration_option(tmp_path):
    proc = cable_sim("run", RELEASE, "--duration", "-3", "--out", tmp_path / "o", cwd=tmp_path)
    assert proc.returncode == 2 and "--duration" in proc.stderr and "Traceback" not in proc.stderr


def test_unwritable_out_dir_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    proc = cable_sim("run", RELEASE, "--duration", "0.1", "--out", blocker / "sub", cwd=tmp_path)
    assert proc.returncode == 2 and "cannot write" in proc.stderr and "Traceback" not in proc.stderr


def test_existing_read_only_out_dir_is_refused_before_simulating(tmp_path):
    """An existing folder that cannot be written is found before the run starts (no progress line,
    nothing simulated), with one line naming the folder."""
    if os.geteuid() == 0:            # root writes through permission bits: use a folder nobody can write
        out = Path("/proc/self")
    else:
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o555)
    proc = cable_sim("run", RELEASE, "--duration", "700", "--out", out, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert f"--out {out}: cannot write" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "%" not in proc.stderr


@pytest.mark.parametrize("value", ["1e9", "0", "-3", "nan", "inf"])
def test_duration_option_has_the_schema_limits(tmp_path, value):
    proc = cable_sim("run", RELEASE, "--duration", value, "--out", tmp_path / "o", cwd=tmp_path)
    assert proc.returncode == 2
    assert "--duration" in proc.stderr and "(0, 1e+07] s" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()             # refused before anything was written


def test_version_and_exit_codes_in_help(tmp_path):
    proc = cable_sim("--version", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.startswith("cable-sim ")
    from importlib import metadata
    assert proc.stdout.split()[1] == metadata.version("cable-sim")
    for args in (["--help"], ["run", "--help"], ["static", "--help"]):
        text = cable_sim(*args, cwd=tmp_path).stdout
        section = text.split("exit codes:")[1]
        for code in ("0", "2", "3", "4", "130", "143", "129"):
            assert re.search(rf"\b{code}\b", section), (args, code)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """2 s of the paper's release scenario (ship accelerating from rest), all files written."""
    out = tmp_path_factory.mktemp("run") / "release"
    proc = cable_sim("run", RELEASE, "--set", "solver.duration=2", "--set", "solver.output_interval=0.1",
                     "--set", "solver.snapshot_interval=1", "--out", out, cwd=out.parent)
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_run_writes_every_output_file(short_run):
    out, _ = short_run
    for name in ("timeseries.csv", "snapshots.npz", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    for name in ("cable_shapes.png", "body_depth.png", "tension_top.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name


def test_run_csv_has_units_and_the_expected_rows(short_run):
    import cable_core
    out, _ = short_run
    header, data = read_csv(out / "timeseries.csv")
    for h in header:
        name, _, unit = h.partition(" [")
        assert unit.endswith("]"), f"no unit in column header {h!r}"
        assert name in cable_core.OUTPUT_UNITS
    assert header[0] == "time [s]"
    assert "tension_top [N]" in header and "body_depth [m]" in header
    from cable_core.outputs import SEABED_OUTPUTS     # (the paper's tow has no seabed)
    assert set(cable_core.OUTPUT_UNITS) - set(SEABED_OUTPUTS) <= {h.split(" [")[0] for h in header}
    t = column(header, data, "time")
    np.testing.assert_allclose(t, np.linspace(0.0, 2.0, 21), atol=1e-9)
    assert np.all(np.isfinite(data))


def test_run_starts_from_the_hanging_equilibrium(short_run):
    out, _ = short_run
    header, data = read_csv(out / "timeseries.csv")
    assert column(header, data, "tension_top")[0] == pytest.approx(TOP_TENSION_AT_REST, rel=0.01)
    assert column(header, data, "body_depth")[0] == pytest.approx(60.0, abs=0.1)
    assert column(header, data, "cable_length")[0] == pytest.approx(60.0)
    # the ship is accelerating (0 -> 1.543 m/s over 5 s): at 2 s it moves at about 0.62 m/s
    assert column(header, data, "ship_vx")[-1] == pytest.approx(1.543 * 2 / 5, rel=0.02)


def test_run_summary_fields(short_run):
    out, _ = short_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["error"] is None
    assert summary["evaluation"] == ("numba" if kernels.ENABLED else "numpy")   # same environment
    assert summary["scenario"]["cable"]["length"] == pytest.approx(60.0)
    assert summary["scenario"]["solver"]["duration"] == pytest.approx(2.0)
    assert summary["sim_time_s"] == pytest.approx(2.0)
    assert summary["wall_time_s"] > 0
    assert summary["real_time_factor"] == pytest.approx(2.0 / summary["wall_time_s"])
    assert summary["n_output_steps"] == 20
    header, data = read_csv(out / "timeseries.csv")
    tension = column(header, data, "tension_top")
    # the extremes cover every solver step (Simulation.extremes) or at least every recorded row
    assert summary["extremes_over"] in ("every solver step", "recorded rows")
    assert summary["tension_top_min"] <= tension.min() + 1e-9
    assert summary["tension_top_max"] >= tension.max() - 1e-9
    assert summary["extremes"]["tension_top"]["max"] == summary["tension_top_max"]
    assert summary["extremes"]["body_depth"]["max"] >= column(header, data, "body_depth").max() - 1e-9
    assert summary["final_outputs"]["time"] == pytest.approx(2.0)
    assert summary["kind"] == "run" and summary["pid"] > 0 and summary["started"] and summary["finished"]
    assert set(summary["files"]) >= {"timeseries.csv", "snapshots.npz", "cable_shapes.png", "tension_top.png"}
    assert not (out / ".cable-sim.lock").exists() and not (out / "snapshots.parts").exists()


def test_run_snapshots(short_run):
    out, _ = short_run
    with np.load(out / "snapshots.npz") as z:
        times = z["times"]
        np.testing.assert_allclose(times, [0.0, 1.0, 2.0], atol=1e-9)
        for i in range(len(times)):
            pos = z[f"positions_{i:04d}"]
            assert pos.ndim == 2 and pos.shape[1] == 3
        first = z["positions_0000"]
    # hanging vertically from the tow point: x, y constant, node 0 on top, bottom about 60 m lower
    assert np.ptp(first[:, 0]) < 1e-3 and np.ptp(first[:, 1]) < 1e-3
    assert first[0, 2] - first[-1, 2] == pytest.approx(60.0, abs=0.1)


def test_run_default_out_dir_is_results_stem(tmp_path):
    proc = cable_sim("run", RELEASE, "--set", "solver.duration=0.2", "--no-plots", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "results" / "paper_release_1p543"
    assert (out / "timeseries.csv").exists() and not list(out.glob("*.png"))
    assert proc.stdout == ""


def test_static_prints_and_writes(tmp_path):
    proc = cable_sim("static", RELEASE, "--out", tmp_path, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "tension_top" in proc.stdout
    data = json.loads((tmp_path / "static.json").read_text())
    assert data["outputs"]["tension_top"] == pytest.approx(TOP_TENSION_AT_REST, rel=0.01)
    assert data["iterations"] >= 0
    assert np.asarray(data["positions"]).shape[1] == 3
    assert (tmp_path / "static_shape.png").read_bytes()[:8] == PNG_MAGIC


def test_solver_failure_exits_3_and_keeps_partial_results(tmp_path):
    """Reeling in 1 m/s from 10 m with a 9 m minimum must stop at t = 1 s with a clear error."""
    out = tmp_path / "o"
    proc = cable_sim("run", RELEASE, "--set", "cable.length=10", "--set", "winch.min_length=9",
                     "--set", "winch.payout_schedule=[[0.0, -1.0]]", "--set", "solver.duration=3",
                     "--no-plots", "--out", out, cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert "min_length" in proc.stderr and "Traceback" not in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "min_length" in summary["error"]
    header, data = read_csv(out / "timeseries.csv")
    t = column(header, data, "time")
    assert 0.5 < t[-1] <= 1.0 + 1e-6
    assert column(header, data, "cable_length")[-1] >= 9.0 - 1e-9


def test_divergence_exits_3_and_keeps_partial_results(tmp_path):
    """Explicit RK4 with a 0.5 s step on a stiff cable (EA/m = 2e7 m^2/s^2) must blow up."""
    out = tmp_path / "o"
    proc = cable_sim("run", RELEASE, "--set", "solver.integrator=rk4", "--set", "solver.dt=0.5",
                     "--set", "solver.output_interval=0.5", "--duration", "5", "--no-plots", "--out", out,
                     cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert "diverged" in proc.stderr and "Traceback" not in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "diverged" in summary["error"]
    header, data = read_csv(out / "timeseries.csv")
    assert column(header, data, "time")[-1] < 5.0


def test_divergence_leaves_only_finite_outputs(tmp_path):
    out = tmp_path / "o"
    cable_sim("run", RELEASE, "--set", "solver.integrator=rk4", "--set", "solver.dt=0.5",
              "--set", "solver.output_interval=0.5", "--duration", "5", "--no-plots", "--quiet",
              "--out", out, cwd=tmp_path)
    header, data = read_csv(out / "timeseries.csv")
    assert np.all(np.isfinite(data))
    assert np.all(np.abs(column(header, data, "body_depth")) < 1e3)


def test_build_fmu_prints_the_fmu_path(tmp_path):
    import zipfile
    proc = cable_sim("build-fmu", "--scenario", RELEASE, "--out", tmp_path / "fmu", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    path = Path(proc.stdout.strip().splitlines()[-1])
    assert path.suffix == ".fmu" and path.parent == tmp_path / "fmu"
    with zipfile.ZipFile(path) as z:
        assert "modelDescription.xml" in z.namelist()


def test_a_broken_plugin_is_one_warning_and_the_other_subcommands_work(tmp_path, monkeypatch, capsys):
    """Two broken cable_sim.commands entry points, one whose module does not import and one whose
    add_command raises, beside the real build-fmu one: each gives one warning naming it, and the core's
    subcommands and build-fmu still parse and run."""
    from importlib.metadata import EntryPoint
    group = cli.COMMAND_ENTRY_POINTS
    plugins = [EntryPoint("missing", "no_such_module_of_cable_sim:add_command", group),
               EntryPoint("raising", "math:sqrt", group),                 # sqrt(subparsers, fmt): TypeError
               EntryPoint("build-fmu", "fmu.build:add_command", group)]
    monkeypatch.setattr(cli, "entry_points", lambda group: [p for p in plugins if p.group == group])
    assert run_main("validate", RELEASE) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 2
    assert "'missing'" in warnings[0] and "ModuleNotFoundError" in warnings[0]
    assert "'raising'" in warnings[1] and "TypeError" in warnings[1]
    assert cli.build_parser().parse_args(["build-fmu", "--out", str(tmp_path)]).command == "build-fmu"


def test_plotting_handles_ragged_snapshots(tmp_path):
    from cable_core import plotting
    s = [np.c_[np.zeros(n), np.zeros(n), -np.linspace(0, 10, n)] for n in (5, 9, 30)]
    path = plotting.plot_shapes([0.0, 1.0, 2.0], s, tmp_path / "s.png")
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert plotting.pick_indices(3, 8) == [0, 1, 2]
    chosen = plotting.pick_indices(100, 5)
    assert len(chosen) == 5 and chosen[0] == 0 and chosen[-1] == 99 and chosen == sorted(set(chosen))


# ----------------------------------------------------------------------------------------------
# nothing computed is lost, nothing stale looks new
# ----------------------------------------------------------------------------------------------

WAIT_S = 240.0          # generous: the machine may be loaded; nothing below depends on speed


def start_run(out: Path, cwd: Path, *extra) -> subprocess.Popen:
    """A long run (far longer than any test waits) in the background, output to files."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = (cwd / f"{out.name}.log").open("w")
    return subprocess.Popen([sys.executable, "-m", "cable_core.cli", "run", str(RELEASE), "--duration", "1e6",
                             "--set", "solver.output_interval=0.1", "--set", "solver.snapshot_interval=0.1",
                             "--quiet", "--out", str(out), *extra],
                            cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT)


def complete_rows(path: Path) -> tuple[list[str], np.ndarray]:
    """Header and the complete rows of a CSV that may be being written (or was cut by kill -9)."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):     # a row still being written (or cut by a kill -9)
        lines = lines[:-1]
    rows = list(csv.reader(lines))
    if not rows:
        return [], np.zeros((0, 0))
    assert all(len(r) == len(rows[0]) for r in rows), "a CSV row has the wrong number of fields"
    return rows[0], np.array(rows[1:], dtype=float).reshape(len(rows) - 1, len(rows[0]))


def wait_for_rows(proc: subprocess.Popen, csv_path: Path, n: int) -> None:
    """Poll (no timing assumed) until the running CSV holds ``n`` complete rows."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the run ended early with {proc.returncode}"
        if len(complete_rows(csv_path)[1]) >= n:
            return
        time.sleep(0.2)
    raise AssertionError(f"fewer than {n} rows in {csv_path} after {WAIT_S} s")


def read_summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_a_signal_while_a_row_is_recorded_waits_until_it_is_in_memory_and_in_the_file():
    """`cable-sim run` records each row into memory and timeseries.csv within SignalGuard.held(): a
    SIGTERM arriving between the two is raised as Interrupted only after both. (Raised between them,
    as before, it left the CSV one row short of the summary's n_output_steps: seen once under load in
    the test below.) Fails if held() lets the signal through at once (`written` stays empty)."""
    in_memory, written = [], []
    with cli.SignalGuard() as guard:
        guard.arm()
        with pytest.raises(cli.Interrupted):
            with guard.held():
                in_memory.append("row")
                os.kill(os.getpid(), signal.SIGTERM)     # the handler runs before the next line
                written.append("row")
        guard.disarm()
    assert in_memory == written == ["row"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_sigterm_and_sighup_end_the_run_like_ctrl_c(tmp_path, sig):
    """The signal ends the run with the partial results written and status 'interrupted'; while it
    ran, summary.json said 'running', and a second run into the same folder was refused."""
    out = tmp_path / "o"
    proc = start_run(out, tmp_path)
    try:
        wait_for_rows(proc, out / "timeseries.csv", 20)
        assert read_summary(out)["status"] == "running" and read_summary(out)["pid"] == proc.pid
        second = cable_sim("run", RELEASE, "--duration", "1", "--out", out, cwd=tmp_path)
        assert second.returncode == 2 and "another cable-sim run" in second.stderr
        assert f"pid {proc.pid}" in second.stderr and "Traceback" not in second.stderr
        assert read_summary(out)["status"] == "running"           # the second run touched nothing
        proc.send_signal(sig)
        assert proc.wait(timeout=WAIT_S) == 128 + sig
    finally:
        proc.kill()
        proc.wait()
    summary = read_summary(out)
    assert summary["status"] == "interrupted" and signal.Signals(sig).name in summary["reason"]
    header, data = read_csv(out / "timeseries.csv")
    t = column(header, data, "time")
    assert len(t) >= 20 and len(t) == summary["n_output_steps"] + 1
    assert summary["t_end"] == pytest.approx(t[-1]) and summary["sim_time_s"] == pytest.approx(t[-1] - t[0])
    np.testing.assert_allclose(np.diff(t), 0.1, rtol=1e-6)
    with np.load(out / "snapshots.npz") as z:     # a snapshot every row here (the signal may have come
        times = z["times"]                          # between the last row and its snapshot)
    assert len(t) - 1 <= len(times) <= len(t) and summary["n_snapshots"] == len(times)
    np.testing.assert_allclose(times, t[: len(times)], atol=1e-9)
    for name in ("cable_shapes.png", "tension_top.png", "body_depth.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    assert not (out / ".cable-sim.lock").exists() and not (out / "snapshots.parts").exists()
    assert "interrupted by" in (tmp_path / "o.log").read_text()


def test_kill_9_leaves_a_valid_csv_and_a_running_status(tmp_path):
    """kill -9 of a run into a folder holding a completed run: the folder says 'running' (not the old
    'completed'), the CSV is valid up to its last row, the snapshot chunks are readable; the old
    results are in previous/; the next run is allowed (the lock died with the process) and says that
    the run it moves aside did not finish."""
    from cable_core.results import load_snapshots
    out = tmp_path / "o"
    first = cable_sim("run", RELEASE, "--duration", "0.5", "--no-plots", "--quiet", "--out", out, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    proc = start_run(out, tmp_path, "--no-plots")
    try:
        wait_for_rows(proc, out / "timeseries.csv", 40)
        proc.kill()
        proc.wait(timeout=WAIT_S)
    finally:
        proc.kill()
        proc.wait()
    assert "moved the" in (tmp_path / "o.log").read_text()
    assert read_summary(out / "previous")["status"] == "completed"
    summary = read_summary(out)
    assert summary["status"] == "running" and summary["pid"] == proc.pid
    header, data = complete_rows(out / "timeseries.csv")
    assert header[0] == "time [s]" and len(data) >= 40 and np.all(np.isfinite(data))
    t = data[:, 0]
    np.testing.assert_allclose(t, 0.1 * np.arange(len(t)), atol=1e-9)
    times, positions = load_snapshots(out)         # chunks of <= 16 snapshots, each written atomically:
    assert len(times) >= 24                         # of the >= 39 taken, at most 15 were still pending
    np.testing.assert_allclose(times, t[: len(times)], atol=1e-9)
    assert all(p.shape[1] == 3 for p in positions)
    again = cable_sim("run", RELEASE, "--duration", "0.2", "--no-plots", "--quiet", "--out", out, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "did not finish" in again.stderr
    assert read_summary(out / "previous")["status"] == "running"
    assert read_summary(out)["status"] == "completed"


def test_static_and_run_share_a_folder_without_stale_files(tmp_path):
    out = tmp_path / "o"
    proc = cable_sim("static", RELEASE, "--no-plots", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = read_summary(out)
    assert summary["kind"] == "static" and summary["status"] == "completed" and summary["files"] == ["static.json"]
    proc = cable_sim("run", RELEASE, "--duration", "0.2", "--no-plots", "--quiet", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f"to {out / 'previous'}/" in proc.stderr
    assert not (out / "static.json").exists() and (out / "previous" / "static.json").exists()
    assert read_summary(out)["kind"] == "run"


def test_duration_option_is_recorded_as_run(tmp_path):
    out = tmp_path / "o"
    proc = cable_sim("run", RELEASE, "--duration", "1.5", "--no-plots", "--quiet", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = read_summary(out)
    assert summary["scenario"]["solver"]["duration"] == 1.5 and summary["requested_duration_s"] == 1.5
    assert summary["sim_time_s"] == pytest.approx(1.5)


# ----------------------------------------------------------------------------------------------
# in-process: failures injected where a subprocess cannot reach
# ----------------------------------------------------------------------------------------------

def run_main(*args) -> int:
    return cli.main([str(a) for a in args])


def redirect_to_dev_full(monkeypatch, predicate):
    """Files whose name satisfies ``predicate`` are opened on /dev/full: writing them fails with
    ENOSPC, as on a full disk."""
    import builtins
    from cable_core import results
    real_open = builtins.open

    def fake_open(file, mode="r", *args, **kwargs):
        if "w" in mode and predicate(Path(file).name):
            return real_open("/dev/full", mode, *args, **kwargs)
        return real_open(file, mode, *args, **kwargs)
    monkeypatch.setattr(results, "open", fake_open, raising=False)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_full_disk_on_the_final_summary_keeps_the_last_complete_one(tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    redirect_to_dev_full(monkeypatch, lambda name: name.startswith(".summary.json.tmp"))
    code = run_main("run", RELEASE, "--duration", "0.3", "--no-plots", "--quiet", "--out", out)
    err = capsys.readouterr().err
    assert code == 4 and f"cannot write {out / 'summary.json'}" in err
    assert not (out / "summary.json").exists() and not (out / "timeseries.csv").exists()   # nothing run
    monkeypatch.undo()
    calls = []
    from cable_core import results
    real = results.write_json

    def fail_after_first(path, data):          # the 'running' summary goes through, the final one not
        calls.append(data.get("status"))
        if len(calls) > 2:
            redirect_to_dev_full(monkeypatch, lambda name: name.startswith(".summary.json.tmp"))
        return real(path, data)
    monkeypatch.setattr(cli, "write_json", fail_after_first)
    code = run_main("run", RELEASE, "--duration", "0.3", "--no-plots", "--quiet", "--out", out)
    err = capsys.readouterr().err
    assert code == 4, err
    assert f"cannot write {out / 'summary.json'}: No space left on device" in err and "Traceback" not in err
    assert read_summary(out)["status"] == "running"            # complete, valid, and not claiming success
    assert not list(out.glob(".*tmp*"))
    header, data = read_csv(out / "timeseries.csv")
    assert column(header, data, "time")[-1] == pytest.approx(0.3)      # the computed rows are all there


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_full_disk_while_streaming_fails_the_run_naming_the_csv(tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    redirect_to_dev_full(monkeypatch, lambda name: name == "timeseries.csv")
    code = run_main("run", RELEASE, "--duration", "0.3", "--no-plots", "--quiet", "--out", out)
    err = capsys.readouterr().err
    assert code == 4, err
    assert f"cannot write {out / 'timeseries.csv'}: No space left on device" in err and "Traceback" not in err
    assert err.count("timeseries.csv: No space left on device") == 1          # said once
    summary = read_summary(out)
    assert summary["status"] == "failed" and "timeseries.csv" in summary["reason"]
    with np.load(out / "snapshots.npz") as z:        # the other files are still written
        assert z["times"][0] == 0.0


def test_failed_static_start_writes_a_failed_summary(tmp_path, monkeypatch, capsys):
    """A run whose initial static solve fails, and `cable-sim static` failing, both leave
    summary.json with status 'failed' and the reason (exit 3)."""
    import cable_core
    from cable_core import simulation

    def no_equilibrium(*args, **kwargs):
        raise cable_core.SolverDivergence(0.0, 3, "static Newton did not converge (injected)")
    monkeypatch.setattr(simulation, "solve_static", no_equilibrium)
    monkeypatch.setattr(cable_core, "solve_static", no_equilibrium)
    for command in ("run", "static"):
        out = tmp_path / command
        code = run_main(command, RELEASE, "--no-plots", "--out", out)
        err = capsys.readouterr().err
        assert code == 3, err
        assert "injected" in err and "Traceback" not in err
        summary = read_summary(out)
        assert summary["status"] == "failed" and "injected" in summary["reason"]


def test_extremes_cover_every_solver_step(tmp_path, capsys):
    """The fast reel-in stops at 17.7 s and the line snaps taut about 2 s later (about 14 kN against a
    2.5 kN static load): with one output row every 5 s the summary's extremes are those of a run that
    records every output step to 0.5 % (the core tracks them over every internal step,
    Simulation.extremes; the two runs reach the same times by different sums, and a snap is sensitive
    to that round-off: measured 2e-4 at most, 0.3 % on an earlier build), and beat that run's 0.02 s rows
    (by 8.9 %), while the coarse rows alone miss the snap, which comes 0.5-3 s after the stop (18.5 s)."""
    case = ROOT / "scenarios" / "slack_reel_in_stop.toml"
    coarse, fine = tmp_path / "coarse", tmp_path / "fine"
    common = ["--duration", "25", "--no-plots", "--quiet"]
    assert run_main("run", case, *common, "--set", "solver.output_interval=5", "--out", coarse) == 0
    assert run_main("run", case, *common, "--set", "solver.output_interval=0.02", "--out", fine) == 0
    summary, fine_summary = read_summary(coarse), read_summary(fine)
    assert summary["extremes_over"] == "every solver step"
    header, data = read_csv(fine / "timeseries.csv")
    for name in ("tension_top", "tension_bottom", "tension_max"):
        peak = summary["extremes"][name]["max"]
        assert peak == pytest.approx(fine_summary["extremes"][name]["max"], rel=5e-3), name
        assert peak >= column(header, data, name).max(), name
    coarse_rows = column(*read_csv(coarse / "timeseries.csv"), "tension_top")
    assert summary["tension_top_max"] > 1.2 * coarse_rows.max()        # the rows alone miss the snap
    assert 18.2 < summary["time_of_tension_top_max"] < 20.7


def test_summary_extremes_take_the_cores_every_step_values():
    """Simulation.extremes (every solver step) wins over the recorded rows where it is more extreme;
    the rows still count (they are states the solver passed through)."""
    from types import SimpleNamespace
    from cable_core.results import Recorder
    rec = Recorder(1.0)
    rec.rows = [{"time": 0.0, "tension_top": 10.0, "body_depth": 5.0},
                {"time": 1.0, "tension_top": 12.0, "body_depth": 4.0}]
    sim = SimpleNamespace(extremes={"tension_top": {"min": 9.0, "time_of_min": 0.5, "max": 11.0,
                                                    "time_of_max": 0.7},
                                    "slack_length": {"min": 0.0, "time_of_min": 0.0, "max": 2.5,
                                                     "time_of_max": 0.4}})
    ext, over = cli.extremes(sim, rec)
    assert over == "every solver step"
    assert ext["tension_top"] == {"min": 9.0, "time_of_min": 0.5, "max": 12.0, "time_of_max": 1.0}
    assert ext["body_depth"] == {"min": 4.0, "time_of_min": 1.0, "max": 5.0, "time_of_max": 0.0}
    assert ext["slack_length"]["max"] == 2.5
    assert cli.extremes(SimpleNamespace(extremes={}), rec)[1] == "recorded rows"        # no step yet


# ----------------------------------------------------------------------------------------------
# plots
# ----------------------------------------------------------------------------------------------

@pytest.fixture
def figures(monkeypatch):
    """The figures the plotting functions draw, kept open instead of saved."""
    from cable_core import plotting
    kept = []
    monkeypatch.setattr(plotting, "save", lambda fig, path: kept.append(fig) or Path(path))
    return kept


def test_anchored_shapes_are_in_world_coordinates_on_equal_axes(figures):
    from cable_core import plotting
    anchor = np.array([60.0, 0.0, -80.0])
    shapes = [np.c_[np.linspace(dx, anchor[0], 11), np.zeros(11), np.linspace(0.0, anchor[2], 11)]
              for dx in (-2.0, 0.0, 2.0)]
    plotting.plot_shapes([0.0, 1.0, 2.0], shapes, "unused.png", relative_to_top=False, seabed_depth=80.0)
    ax = figures[0].axes[0]
    curves = [line for line in ax.lines if len(line.get_xdata()) == 11]
    assert {float(line.get_xdata()[-1]) for line in curves} == {60.0}      # the anchor stays in one place
    assert ax.get_aspect() == 1.0
    flat = {round(float(line.get_ydata()[0]), 6) for line in ax.lines if line.get_label() in ("surface", "seabed")}
    assert flat == {0.0, 80.0}
    assert not ax.yaxis.get_major_formatter().get_useOffset()


def test_a_sloped_seabed_is_drawn_with_its_slope(figures):
    from cable_core import plotting
    from cable_core.scenario import Seabed
    shape = [np.c_[np.linspace(0.0, 40.0, 9), np.zeros(9), np.linspace(0.0, -30.0, 9)]]
    seabed = Seabed(depth=30.0, slope_x=0.1, stiffness=1.0, damping=0.0, body_stiffness=1.0)
    plotting.plot_shapes([0.0], shape, "unused.png", relative_to_top=False, seabed_depth=seabed.depth_at)
    bed = [line for line in figures[0].axes[0].lines if line.get_label() == "seabed"]
    assert len(bed) == 1
    x, depth = np.asarray(bed[0].get_xdata(), float), np.asarray(bed[0].get_ydata(), float)
    np.testing.assert_allclose(depth, 30.0 - 0.1 * x)       # z_b = -depth + slope_x x: shallower towards +x


def test_seabed_scenarios_draw_the_seabed_under_the_body(tmp_path, figures):
    """A body over a [seabed]: the depth plot shows the seabed under it, the shapes the seabed."""
    out = tmp_path / "o"
    assert run_main("run", ROOT / "scenarios" / "towed_body_grounding.toml", "--duration", "1", "--quiet",
                    "--out", out) == 0
    labels = [[line.get_label() for line in fig.axes[0].lines] for fig in figures]
    assert "seabed" in labels[0]                                   # cable_shapes
    assert "seabed under the bottom end" in labels[1]              # body_depth


def test_deep_shapes_draw_no_surface(figures):
    from cable_core import plotting
    deep = [np.c_[np.zeros(5), np.zeros(5), np.linspace(-500.0, -510.0, 5)]]
    plotting.plot_shapes([0.0], deep, "unused.png")
    assert "surface" not in [line.get_label() for line in figures[0].axes[0].lines]


def test_timeseries_plot_has_no_offset_and_shows_a_ripple_as_flat(figures):
    from cable_core import plotting
    t = np.linspace(0.0, 10.0, 101)
    plotting.plot_timeseries(t, 85.71 + 2e-5 * np.sin(t), "top tension [N]", "unused.png")
    ax = figures[0].axes[0]
    figures[0].canvas.draw()
    assert not ax.yaxis.get_major_formatter().get_useOffset()
    assert ax.yaxis.get_offset_text().get_text() == ""
    lo, hi = ax.get_ylim()
    assert hi - lo >= 1e-3 * 85.71


def test_anchored_bottom_end_gets_no_depth_plot(tmp_path):
    out = tmp_path / "o"
    proc = cable_sim("run", ROOT / "scenarios" / "mooring_oscillating_fairlead.toml", "--duration", "0.5",
                     "--quiet", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (out / "cable_shapes.png").exists() and (out / "tension_top.png").exists()
    assert not (out / "body_depth.png").exists()
    assert "body_depth.png" not in read_summary(out)["files"]


def test_a_plotting_failure_is_a_note_not_a_lost_run(tmp_path, monkeypatch, capsys):
    from cable_core import plotting

    def broken(*args, **kwargs):
        raise RuntimeError("matplotlib broke (injected)")
    monkeypatch.setattr(plotting, "plot_timeseries", broken)
    out = tmp_path / "o"
    assert run_main("run", RELEASE, "--duration", "0.2", "--quiet", "--out", out) == 0
    assert "plots skipped" in capsys.readouterr().err
    summary = read_summary(out)
    assert summary["status"] == "completed" and "timeseries.csv" in summary["files"]
    assert "tension_top.png" not in summary["files"]


def test_signals_outside_the_computation_are_deferred_not_lost():
    """A SIGTERM while the folder is being set up is raised when the computation starts; one while
    the results are written is only remembered, so the files are finished."""
    before = signal.getsignal(signal.SIGTERM)
    with cli.SignalGuard() as guard:
        os.kill(os.getpid(), signal.SIGTERM)          # not armed: remembered
        with pytest.raises(cli.Interrupted) as info:
            guard.arm()
        assert info.value.signum == signal.SIGTERM and info.value.exit_code == 143
    with cli.SignalGuard() as guard:
        guard.arm()
        with pytest.raises(cli.Interrupted):
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(1.0)                           # the handler runs at the next bytecode
        os.kill(os.getpid(), signal.SIGTERM)          # during the writing: no exception
        time.sleep(0.05)
    assert signal.getsignal(signal.SIGTERM) == before             # the handlers are put back
