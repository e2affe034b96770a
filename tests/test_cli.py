"""The `cable-sim` command line, run as a subprocess (`python -m cable_core.cli`).

Physical expectations are independent of the code: the release scenario starts with 60 m of
cable (d = 20 mm, 1.0 kg/m, sea water 1025 kg/m^3) hanging vertically at rest under a body of
1200 N wet weight, so at t = 0 the top tension is 1200 N + 60 m x (1.0 - 1025 pi 0.01^2) g
and the body hangs 60 m deep (plus an elastic stretch of ~5 mm).
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cable_core import kernels

ROOT = Path(__file__).resolve().parents[1]
RELEASE = ROOT / "scenarios" / "paper_release_1p543.toml"
G, RHO_W = 9.80665, 1025.0
WET_PER_LENGTH = (1.0 - RHO_W * math.pi * 0.010 ** 2) * G       # N/m, cable in sea water
TOP_TENSION_AT_REST = 1200.0 + 60.0 * WET_PER_LENGTH            # N, about 1599 N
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
    assert set(cable_core.OUTPUT_UNITS) <= {h.split(" [")[0] for h in header}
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
    assert summary["tension_top_min"] == pytest.approx(tension.min())
    assert summary["tension_top_max"] == pytest.approx(tension.max())
    assert summary["final_outputs"]["time"] == pytest.approx(2.0)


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


def test_plotting_handles_ragged_snapshots(tmp_path):
    from cable_core import plotting
    s = [np.c_[np.zeros(n), np.zeros(n), -np.linspace(0, 10, n)] for n in (5, 9, 30)]
    path = plotting.plot_shapes([0.0, 1.0, 2.0], s, tmp_path / "s.png")
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert plotting.pick_indices(3, 8) == [0, 1, 2]
    chosen = plotting.pick_indices(100, 5)
    assert len(chosen) == 5 and chosen[0] == 0 and chosen[-1] == 99 and chosen == sorted(set(chosen))
