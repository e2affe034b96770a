"""Design sweeps (cable_core.sweep, `cable-sim sweep`) on a 2-worker dask LocalCluster shared by the module.

The cluster runs in this process (processes=False: in-process transport, no socket, nothing left
behind). Each sweep's rows are compared with the same case solved alone (solve_static or
Simulation.run) in this process: the same code on the same input, so equal to 1e-12 relative (only the
summation order of nothing differs; the margin covers a different thread).
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import signal
import sys

import pytest

distributed = pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

import cable_core  # noqa: E402
from cable_core import cli, sweep  # noqa: E402
from support import RELEASE, RELEASE_WET_WEIGHT, release_case  # noqa: E402

REL = 1e-12


@pytest.fixture(scope="module")
def client():
    """Two single-threaded in-process workers; the scheduler is not on any network interface."""
    with distributed.LocalCluster(**sweep.local_cluster_kwargs(2, processes=False)) as cluster, \
            distributed.Client(cluster) as c:
        assert cluster.scheduler_address.startswith(("inproc://", "tcp://127.0.0.1:"))
        yield c


def close(a, b, rel=REL):
    return a == pytest.approx(b, rel=rel, abs=1e-9)


def test_static_sweep_equals_each_case_alone(client, tmp_path):
    """A 3 x 2 grid over tow.speed and cable.length: every row equals solve_static of its case, and the
    tidy table (CSV and Parquet) holds those rows. Independent check: at tow speed 0 the cable hangs
    straight down, top tension = 1200 N + L x wet weight per metre (0.1 %: the elastic stretch is
    ~1e-4 of the length, the end element's tension differs from the top reaction by far less)."""
    base = release_case()
    axes = [sweep.parse_vary("tow.speed=0:2:1"), sweep.parse_vary("cable.length=40,80")]
    result = sweep.run_sweep(base, axes, tmp_path, mode="static", client=client, batch=2)
    assert (result.ran, result.skipped, result.failed) == (6, 0, 0)
    assert [(r["tow.speed"], r["cable.length"]) for r in result.rows] == [
        (0, 40), (0, 80), (1, 40), (1, 80), (2, 40), (2, 80)]
    for r in result.rows:
        alone = cable_core.solve_static(base.with_overrides({
            "initial.ship_velocity": [r["tow.speed"], 0, 0], "cable.length": r["cable.length"],
            "top.velocity_schedule": [[0.0, r["tow.speed"], 0, 0]]}))
        assert r["status"] == "completed"
        for name in ("tension_top", "body_depth", "layback", "tension_min", "slack_length"):
            assert close(r[name], alone.outputs[name]), name
        if r["tow.speed"] == 0:
            assert r["tension_top"] == pytest.approx(1200.0 + r["cable.length"] * RELEASE_WET_WEIGHT, rel=1e-3)
    assert result.rows[4]["body_depth"] < result.rows[0]["body_depth"] - 10.0     # towing lifts the body
    with (tmp_path / sweep.TABLE_CSV).open() as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header[:3] == ["case [-]", "tow.speed [m/s]", "cable.length [m]"]
    assert len(rows) == 7
    col = header.index("tension_top [N]")
    assert [float(x[col]) for x in rows[1:]] == [r["tension_top"] for r in result.rows]
    table = pq.read_table(tmp_path / sweep.TABLE_PARQUET)
    assert table.column("tension_top").to_pylist() == [r["tension_top"] for r in result.rows]
    assert table.schema.field("tension_top").metadata[b"unit"] == b"N"


def test_failing_case_is_recorded_and_the_sweep_goes_on(client, tmp_path):
    """Dynamic mode: reel-in at 2 m/s from t = 0 for 1.5 s; with winch.min_length = 58 m the cable
    (60 m) reaches the limit at t = 1 s (ReelInLimitError), with 50 m it does not. The failed row
    carries the error and the extremes up to the failure; the other rows equal Simulation.run alone."""
    base = release_case(**{"winch.payout_schedule": [[0.0, -2.0]], "solver.duration": 1.5,
                            "solver.dt": 0.1, "solver.output_interval": 0.5, "top.velocity_schedule": []})
    axes = [sweep.parse_vary("winch.min_length=50,58"), sweep.parse_vary("body.wet_weight=800,1200")]
    result = sweep.run_sweep(base, axes, tmp_path, mode="dynamic", client=client)
    status = [(r["winch.min_length"], r["status"]) for r in result.rows]
    assert status == [(50, "completed"), (50, "completed"), (58, "failed"), (58, "failed")]
    assert result.failed == 2
    bad = result.rows[2]
    assert "winch.min_length" in bad["error"] and "reel-in" in bad["error"]
    assert bad["tension_top_max"] > 0 and bad["final_time"] < 1.5
    for r in result.rows[:2]:
        sim = cable_core.Simulation(base.with_overrides({"winch.min_length": 50,
                                                         "body.wet_weight": r["body.wet_weight"]}))
        res = sim.run()
        assert close(r["final_cable_length"], res.outputs["cable_length"][-1])
        assert close(r["final_cable_length"], 60.0 - 2.0 * 1.5, rel=1e-9)
        for name, e in sim.extremes.items():
            assert close(r[f"{name}_max"], e["max"]) and close(r[f"{name}_min"], e["min"]), name
            assert r[f"{name}_time_of_max"] == e["time_of_max"]


def test_resume_skips_finished_cases(client, tmp_path):
    """`cable-sim sweep` twice into one folder through --scheduler (this cluster): the second run runs
    nothing; widening an axis runs only the new cases; a changed base scenario (another content hash)
    runs them all again."""
    address = client.scheduler.address

    def run(*extra):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as out:
            code = cli.main(["sweep", str(RELEASE), "--set", "cable.elements=6", "--scheduler", address,
                             "--out", str(tmp_path), "--no-plots", *extra])
        assert code == 0, err.getvalue()
        return json.loads((tmp_path / sweep.SWEEP_JSON).read_text()), out.getvalue()

    summary, _ = run("--vary", "tow.speed=1,2")
    assert (summary["ran"], summary["skipped"], summary["status"]) == (2, 0, "completed")
    log = (tmp_path / sweep.CASES).read_text()
    assert len(log.splitlines()) == 2
    summary, text = run("--vary", "tow.speed=1,2")
    assert (summary["ran"], summary["skipped"]) == (0, 2)
    assert "0 cases run" in text and (tmp_path / sweep.CASES).read_text() == log
    summary, _ = run("--vary", "tow.speed=1,2,3")
    assert (summary["ran"], summary["skipped"]) == (1, 2)
    with (tmp_path / sweep.CASES).open("a") as fh:
        fh.write('{"hash": "cut by a kill')             # a torn last line is ignored
    summary, _ = run("--vary", "tow.speed=1,2,3", "--set", "body.wet_weight=1000")
    assert (summary["ran"], summary["skipped"]) == (3, 0)
    summary, _ = run("--vary", "tow.speed=1,2,3", "--set", "body.wet_weight=1000")
    assert (summary["ran"], summary["skipped"]) == (0, 3)
    with (tmp_path / sweep.TABLE_CSV).open() as fh:
        assert len(list(csv.reader(fh))) == 4      # the table is the last grid's, one row per case


def test_envelope_plots_one_per_combination_of_the_other_keys(client, tmp_path):
    """tow.speed x cable.length x body.wet_weight (2 x 2 x 2 static cases) through the CLI: one envelope
    plot per body weight (the x and line keys are tow.speed and cable.length by default), PNG files."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as out:
        code = cli.main(["sweep", str(RELEASE), "--set", "cable.elements=6", "--scheduler", client.scheduler.address,
                         "--vary", "tow.speed=1,2", "--vary", "cable.length=40,80", "--vary", "body.wet_weight=800,1200",
                         "--max-tension", "1500", "--out", str(tmp_path)])
    assert code == 0, err.getvalue()
    assert "envelope_00.png, envelope_01.png" in out.getvalue()
    for name in ("envelope_00.png", "envelope_01.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "envelope_02.png").exists()


def test_an_interruption_is_not_a_failed_case(client, tmp_path, monkeypatch):
    """SIGTERM while the sweep waits for its second task (the CLI's SignalGuard raises Interrupted
    there): the sweep stops with status 'interrupted', the first task's cases are logged as completed
    and nothing as failed, and the next run runs only the rest."""
    base = release_case()
    axes = [sweep.parse_vary("tow.speed=0.5,1,1.5,2")]
    real, calls = distributed.Future.result, []

    def interrupted_on_the_second(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise cli.Interrupted(signal.SIGTERM)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(distributed.Future, "result", interrupted_on_the_second)
    with pytest.raises(cli.Interrupted):
        sweep.run_sweep(base, axes, tmp_path, client=client, batch=2)
    monkeypatch.undo()
    summary = json.loads((tmp_path / sweep.SWEEP_JSON).read_text())
    assert (summary["status"], summary["ran"], summary["n_failed"]) == ("interrupted", 2, 0)
    logged = [json.loads(line) for line in (tmp_path / sweep.CASES).read_text().splitlines()]
    assert [r["status"] for r in logged] == ["completed", "completed"]
    result = sweep.run_sweep(base, axes, tmp_path, client=client, batch=2)
    assert (result.ran, result.skipped, result.failed) == (2, 2, 0)


@pytest.mark.parametrize("vary, key", [
    ("cable.lenght=10,20", "cable.lenght"),                 # unknown key
    ("cable.length=60,-5", "cable.length"),                 # out of range in the second case
    ("cable.length=10:5:1", "cable.length"),                # STOP < START
    ("cable.length=10:20", "cable.length"),                 # no STEP
    ("body.wet_weight=1000,5000", "body.wet_weight"),       # above the body's weight in air
    ("tow.speed=fast", "tow.speed"),
    ("cable.length", "--vary"),
    ("cable.length=40,80 --plot-x body.mass", "--plot-x"),     # plots against a key that is not varied
])
def test_bad_vary_is_refused_before_anything_runs(tmp_path, vary, key):
    """Exit code 2 with the key named, and no output folder created (nothing submitted)."""
    err = io.StringIO()
    out = tmp_path / "sweep"
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["sweep", str(RELEASE), "--vary", *vary.split(" "), "--out", str(out)]
                        + ([] if vary.startswith("tow.speed") else ["--vary", "tow.speed=1,2"]))
    assert code == 2
    assert f"error: {key}" in err.getvalue()
    assert not out.exists()


class NoClient:
    """Stands in for a dask Client: any use of it is an error (nothing may be submitted)."""

    def __getattr__(self, name):
        raise AssertionError(f"the sweep used the client ({name}) although it cannot write its table")


def test_a_missing_parquet_writer_is_said_before_any_case_runs(tmp_path, monkeypatch):
    """Without pyarrow (its import blocked) the API raises ImportError naming pyarrow and the extra to
    install before it touches the client or writes anything, and the CLI exits 2 with that message."""
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)      # `import pyarrow.parquet` raises
    axes = [sweep.parse_vary("tow.speed=0,1")]
    out = tmp_path / "sweep"
    with pytest.raises(ImportError, match=r"needs pyarrow.*pip install '\.\[sweep\]'"):
        sweep.run_sweep(release_case(), axes, out, client=NoClient())
    assert not out.exists()
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["sweep", str(RELEASE), "--vary", "tow.speed=0,1", "--out", str(out)])
    assert code == 2 and "error: a sweep needs pyarrow" in err.getvalue() and "[sweep]" in err.getvalue()
    assert not out.exists()
