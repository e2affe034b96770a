"""The ``cable-sim`` command line: run, static, validate, sweep, and the subcommands other packages of
the project register (build-fmu, from fmu.build).

A run streams its results as it goes (cable_core.results): summary.json says "running" from the
start and "completed" / "interrupted" / "failed" (with the reason) at the end; timeseries.csv gets
each row as it is computed; snapshots are written in chunks. SIGINT, SIGTERM and SIGHUP end a run
the same way: partial results written, status "interrupted". Exit codes: see EXIT_CODES_HELP.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import math
import os
import signal
import socket
import sys
import textwrap
import time as wallclock
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

import cable_core
from cable_core import sweep, validation
from cable_core.errors import CableSimError, InputError, ScenarioError
from cable_core.monitor import EXTREME_OUTPUTS     # the outputs whose extremes summary.json reports
from cable_core.results import (SUMMARY, OutputError, OutputFolder, OutputFolderError,
                                Recorder, RunWriter, record_run, write_json)

EXIT_OK, EXIT_INPUT, EXIT_SOLVER, EXIT_OUTPUT = 0, 2, 3, 4
COMMAND_ENTRY_POINTS = "cable_sim.commands"   # group of the subcommands other packages add
EXIT_CODES_HELP = """\
exit codes:
  0    success
  2    bad input: a scenario key or an option (the message names it), or an --out folder that
       cannot be written or that another run is writing to (found before anything is simulated)
  3    solver failure (divergence, reel-in below winch.min_length, no static equilibrium);
       the results up to the failure are written, summary.json status "failed"
  4    a result file could not be written (the message names it; what was written stays)
  130  interrupted by SIGINT (Ctrl-C), 143 by SIGTERM, 129 by SIGHUP (128 + signal number);
       the results up to the interruption are written, summary.json status "interrupted"
"""


# ----------------------------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------------------------

def column_header(name: str) -> str:
    """CSV column title with its unit, e.g. ``"tension_top [N]"`` (dimensionless -> ``[-]``)."""
    unit = cable_core.OUTPUT_UNITS.get(name, "")
    if unit in ("", "–", "—"):
        unit = "-"
    return f"{name} [{unit}]"


def package_version() -> str:
    """The installed cable-sim version (pyproject.toml), or "unknown" when not installed."""
    from importlib import metadata
    try:
        return metadata.version("cable-sim")
    except metadata.PackageNotFoundError:
        return "unknown"


def now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def default_out_dir(scenario_path: str) -> Path:
    """``results/<scenario file stem>``."""
    return Path("results") / Path(scenario_path).stem


def load_plotting():
    """Import cable_core.plotting (matplotlib) on demand; None with a note if matplotlib is absent."""
    try:
        from cable_core import plotting
    except ImportError as exc:
        print(f"note: plots skipped ({exc}); install them with: pip install 'cable-sim[plot]'",
              file=sys.stderr)
        return None
    return plotting


class Interrupted(Exception):
    """SIGINT, SIGTERM or SIGHUP arrived; ``signum`` says which."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.name = signal.Signals(self.signum).name
        super().__init__(f"interrupted by {self.name}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class SignalGuard:
    """Turns SIGINT, SIGTERM and SIGHUP into one `Interrupted` exception (a context manager) while
    armed: between `arm()` and `disarm()`, i.e. while computing. Outside that (setting up the folder,
    writing the results) a signal is only remembered, so no file is left half-done: `arm()` raises a
    signal that came during the set-up, and the first signal ends the computation once. `kill -9`
    still ends the process at once."""

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))

    def __init__(self):
        self.armed = False
        self.pending: int | None = None
        self._old: dict = {}

    def _handle(self, signum, frame):
        if self.armed:
            self.armed = False
            self.pending = signum
            raise Interrupted(signum)
        self.pending = self.pending or signum

    def arm(self) -> None:
        """Start turning signals into Interrupted; raise at once for one that already came."""
        if self.pending is not None:
            raise Interrupted(self.pending)
        self.armed = True

    def disarm(self) -> None:
        self.armed = False

    @contextlib.contextmanager
    def held(self):
        """A stretch of the computation a signal must not cut (recording a row into memory and its
        file): a signal within is remembered and raised as Interrupted when the stretch ends."""
        was_armed, self.armed = self.armed, False
        try:
            yield
        finally:
            self.armed = was_armed
        if was_armed and self.pending is not None:
            self.armed = False
            raise Interrupted(self.pending)

    def __enter__(self) -> "SignalGuard":
        try:
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        except ValueError:          # not the main thread: leave the signals alone
            pass
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)


class SummaryFile:
    """summary.json of one run, rewritten atomically on every update."""

    def __init__(self, path: Path, **fields):
        self.path, self.data = path, dict(fields)

    def update(self, **fields) -> None:
        self.data.update(fields)
        write_json(self.path, self.data)


def start_summary(out: Path, kind: str, sc, args) -> SummaryFile:
    """Write summary.json with status "running" (what runs, who runs it, since when)."""
    summary = SummaryFile(out / SUMMARY, kind=kind, status="running", reason=None, error=None,
                          started=now_iso(), finished=None, pid=os.getpid(), host=socket.gethostname(),
                          command=["cable-sim", *args.argv], cable_sim_version=package_version(),
                          scenario=sc.to_dict())
    summary.update()
    return summary


def outcome(exc: BaseException) -> tuple[str, str, int]:
    """(status, reason, exit code) of an exception that ended a run or a static solve."""
    if isinstance(exc, Interrupted):
        return "interrupted", str(exc), exc.exit_code
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted", "interrupted by SIGINT", 128 + signal.SIGINT
    if isinstance(exc, OutputError):
        return "failed", str(exc), EXIT_OUTPUT
    if isinstance(exc, ScenarioError):
        return "failed", str(exc), EXIT_INPUT
    return "failed", str(exc), EXIT_SOLVER


def say_notes(folder: OutputFolder) -> None:
    for note in folder.notes:
        print(f"note: {note}", file=sys.stderr)


class Progress:
    """Progress on stderr: a redrawn bar on a terminal, otherwise a line every ~5 %."""

    def __init__(self, t0: float, duration: float, enabled: bool):
        self.t0, self.duration, self.enabled = t0, duration, enabled
        self.tty = sys.stderr.isatty()
        self.last_shown = -1
        self.start = wallclock.perf_counter()

    def update(self, t: float) -> None:
        """Show progress at simulation time ``t`` (s)."""
        if not self.enabled:
            return
        frac = min(max((t - self.t0) / self.duration, 0.0), 1.0)
        step = int(frac * 100) if self.tty else int(frac * 20) * 5
        if step == self.last_shown:
            return
        self.last_shown = step
        wall = wallclock.perf_counter() - self.start
        rtf = (t - self.t0) / wall if wall > 0 else float("inf")
        text = f"{step:3d}%  t = {t:.6g} s  ({rtf:.3g}x real time)"
        if self.tty:
            bar = "#" * (step // 4) + "." * (25 - step // 4)
            sys.stderr.write(f"\r[{bar}] {text}")
            if step == 100:
                sys.stderr.write("\n")
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def close(self) -> None:
        """End a partly drawn bar line."""
        if self.enabled and self.tty and self.last_shown != 100:
            sys.stderr.write("\n")


# ----------------------------------------------------------------------------------------------
# run
# ----------------------------------------------------------------------------------------------

def extremes(sim, recorder: Recorder) -> tuple[dict, str]:
    """Min / max (and their times) of EXTREME_OUTPUTS over every solver step (Simulation.extremes),
    merged with the recorded rows (states the solver passed through, the initial one included; on a
    tie the solver step's time wins), and what they cover: "every solver step", or "recorded rows"
    before the first step."""
    t = recorder.array("time")
    out = {}
    for name in EXTREME_OUTPUTS:
        e = sim.extremes.get(name)
        candidates = [(e["min"], e["time_of_min"], e["max"], e["time_of_max"])] if e else []
        values = recorder.array(name)
        if recorder.rows and np.isfinite(values).any():
            lo, hi = int(np.nanargmin(values)), int(np.nanargmax(values))
            candidates.append((values[lo], t[lo], values[hi], t[hi]))
        if candidates:
            low, high = min(candidates, key=lambda c: c[0]), max(candidates, key=lambda c: c[2])
            out[name] = {"min": float(low[0]), "time_of_min": float(low[1]),
                         "max": float(high[2]), "time_of_max": float(high[3])}
    return out, "every solver step" if sim.extremes else "recorded rows"


def seabed_of(sc) -> tuple:
    """(what plot_shapes draws as the seabed, its label): the scenario's [seabed] (its depth, or its
    depth_at(x, y) when sloped), else the depth of an anchored bottom end, else nothing."""
    bed = sc.seabed
    if bed is not None:
        return (bed.depth if bed.slope_x == bed.slope_y == 0.0 else bed.depth_at), "seabed"
    if sc.bottom.type == "fixed":
        return -sc.bottom.position[2], "seabed (anchor depth)"
    return None, "seabed"


def write_run_plots(out: Path, recorder: Recorder, sc) -> list[Path]:
    """cable_shapes.png, tension_top.png and, when the bottom end moves freely, body_depth.png
    (paper Figs. 5-7). Shapes are drawn in world coordinates when an end is anchored, relative to
    the top end when both ends move with the ship."""
    plotting = load_plotting()
    if plotting is None or not recorder.rows:
        return []
    anchored = "fixed" in (sc.top.type, sc.bottom.type)
    seabed, label = seabed_of(sc)
    t = recorder.array("time")
    paths = [plotting.plot_shapes(recorder.snapshot_times, recorder.snapshots, out / "cable_shapes.png",
                                  relative_to_top=not anchored, seabed_depth=seabed, seabed_label=label,
                                  title=f"{sc.name}: cable shape (dot = bottom end)")]
    if sc.bottom.type in ("free", "body"):
        under = None
        if sc.seabed is not None:     # the seabed depth under the bottom end
            under = sc.seabed.depth_at(recorder.array("body_x"), recorder.array("body_y"))
        paths.append(plotting.plot_timeseries(t, recorder.array("body_depth"), "body depth [m]",
                                              out / "body_depth.png", title=f"{sc.name}: bottom-end depth",
                                              invert_y=True, reference=under,
                                              reference_label="seabed under the bottom end"))
    paths.append(plotting.plot_timeseries(t, recorder.array("tension_top"), "top tension [N]",
                                          out / "tension_top.png", title=f"{sc.name}: tension at the top end"))
    return paths


def run_summary(sim, recorder: Recorder, wall: float, files: list[str]) -> dict:
    """The results part of summary.json (status, reason etc. are set by cmd_run)."""
    summary = {"finished": now_iso(), "wall_time_s": wall, "files": files,
               "evaluation": sim.model.evaluation if sim is not None else None,
               "n_solver_steps": sim.steps if sim is not None else 0,
               "n_output_steps": max(len(recorder.rows) - 1, 0), "n_snapshots": len(recorder.snapshots)}
    if not recorder.rows:
        return summary
    t = recorder.array("time")
    sim_time = float(t[-1] - t[0])
    ext, over = extremes(sim, recorder)
    top = ext.get("tension_top", {})
    summary.update({
        "t_start": float(t[0]), "t_end": float(t[-1]), "sim_time_s": sim_time,
        "real_time_factor": sim_time / wall if wall > 0 else None,
        "final_outputs": dict(recorder.rows[-1]),
        "extremes": ext, "extremes_over": over,
        "tension_top_min": top.get("min"), "time_of_tension_top_min": top.get("time_of_min"),
        "tension_top_max": top.get("max"), "time_of_tension_top_max": top.get("time_of_max"),
        "slack_events": [dict(e) for e in sim.slack_events],
        "units": {k: cable_core.OUTPUT_UNITS.get(k, "") for k in recorder.rows[-1]},
    })
    return summary


def plots_or_note(write, *args) -> list[Path]:
    """Plots are a view of files already written: a plotting failure (other than a write error,
    which names its file) is a note, not a lost run."""
    try:
        return write(*args)
    except OutputError:
        raise
    except Exception as exc:        # matplotlib's own errors: the data are safe, say so and go on
        print(f"note: plots skipped ({type(exc).__name__}: {exc})", file=sys.stderr)
        return []


def finish_files(writer: RunWriter, recorder: Recorder, sim, status: str, errors: list) -> list[str]:
    """Close the streamed files (with the last good state of a failed run, if reached after the last
    row); returns the data file names written, appends write errors to ``errors``."""
    if status == "failed" and sim is not None and recorder.rows and sim.time > recorder.rows[-1]["time"]:
        try:
            recorder.record(sim, force_snapshot=True)     # the last good state, between outputs
        except OutputError as exc:
            errors.append(exc)
    names, failed = writer.finish(recorder)
    errors.extend(failed)
    return names


def cmd_run(args) -> int:
    """``cable-sim run``: simulate, streaming timeseries.csv and snapshots, with summary.json saying
    "running" from the start; then snapshots.npz, plots and the final summary.json."""
    sc = cable_core.load_scenario(args.scenario, overrides=args.set or None)
    if args.duration is not None:     # the summary's scenario says what was run
        sc = sc.with_overrides({"solver.duration": validation.duration("--duration", args.duration)})
    duration = sc.solver.duration
    out = Path(args.out) if args.out else default_out_dir(args.scenario)
    with SignalGuard() as guard, OutputFolder(out) as folder:
        say_notes(folder)
        summary = start_summary(out, "run", sc, args)
        summary.update(requested_duration_s=duration)
        writer = RunWriter(out, column_header)
        recorder = Recorder(sc.solver.snapshot_interval, sink=writer)
        progress = Progress(sc.solver.t_start, duration, enabled=not args.quiet)
        sim = None
        status, reason, code = "completed", None, EXIT_OK
        start = wallclock.perf_counter()
        try:
            guard.arm()
            sim = cable_core.Simulation(sc)
            record_run(sim, duration, sc.solver.output_interval, recorder,
                       on_row=lambda k, n: progress.update(sim.time), whole=guard.held)
        except (CableSimError, Interrupted, KeyboardInterrupt) as exc:
            status, reason, code = outcome(exc)
        finally:
            guard.disarm()
            progress.close()
        wall = wallclock.perf_counter() - start

        write_errors: list[OutputError] = []

        def attempt(fn):
            try:
                return fn()
            except OutputError as exc:
                write_errors.append(exc)
                return None
        files = finish_files(writer, recorder, sim, status, write_errors)
        writer.close()
        if not args.no_plots:
            files += [p.name for p in attempt(lambda: plots_or_note(write_run_plots, out, recorder, sc)) or []]
        if write_errors and code == EXIT_OK:
            status, reason, code = "failed", str(write_errors[0]), EXIT_OUTPUT
        summary_written = attempt(lambda: summary.update(
            status=status, reason=reason, error=reason, write_errors=list(dict.fromkeys(map(str, write_errors))),
            **run_summary(sim, recorder, wall, files)) or True)
    if not summary_written and code == EXIT_OK:
        status, reason, code = "failed", str(write_errors[-1]), EXIT_OUTPUT
    messages = list(dict.fromkeys(str(e) for e in write_errors))     # a file failing twice is said once
    for message in messages:
        print(f"error: {message}", file=sys.stderr)
    if code != EXIT_OK:
        if reason not in messages:
            print(f"error: {reason}", file=sys.stderr)
        reached = f" up to t = {recorder.rows[-1]['time']:.6g} s" if recorder.rows else " (none computed)"
        state = (f"summary.json status {status!r}" if summary_written else
                 "summary.json could not be updated and still says 'running'")
        print(f"partial results{reached} written to {out}/ ({state})", file=sys.stderr)
        return code
    if not args.quiet:
        last = recorder.rows[-1]
        print(f"{sc.name}: {duration:g} s simulated in {wall:.3g} s wall "
              f"({duration / wall:.3g}x real time, {sim.model.evaluation})")
        print(f"  final: top tension {last['tension_top']:.6g} N, body depth {last['body_depth']:.6g} m, "
              f"layback {last['layback']:.6g} m, cable length {last['cable_length']:.6g} m, "
              f"{int(last['n_nodes'])} nodes")
        top = summary.data.get("extremes", {}).get("tension_top")
        if top:
            print(f"  top tension range {top['min']:.6g} .. {top['max']:.6g} N "
                  f"(over {summary.data['extremes_over']})")
        print(f"  wrote {out}/: {', '.join(['summary.json'] + files)}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# static, validate
# ----------------------------------------------------------------------------------------------

def write_static_plot(out: Path, st, sc) -> list[Path]:
    """static_shape.png in world coordinates (seabed drawn under an anchored end)."""
    plotting = load_plotting()
    if plotting is None:
        return []
    seabed, label = seabed_of(sc)
    return [plotting.plot_shapes([sc.solver.t_start], [np.asarray(st.positions)], out / "static_shape.png",
                                 relative_to_top=False, seabed_depth=seabed, seabed_label=label,
                                 title=f"{sc.name}: static equilibrium (dot = bottom end)")]


def cmd_static(args) -> int:
    """``cable-sim static``: solve the static equilibrium, print it, write static.json, a plot and
    summary.json (status "running", then "completed" or "failed")."""
    sc = cable_core.load_scenario(args.scenario, overrides=args.set or None)
    out = Path(args.out) if args.out else default_out_dir(args.scenario)
    with SignalGuard() as guard, OutputFolder(out) as folder:
        say_notes(folder)
        summary = start_summary(out, "static", sc, args)
        status, reason, code, st = "completed", None, EXIT_OK, None
        start = wallclock.perf_counter()
        try:
            guard.arm()
            st = cable_core.solve_static(sc)
        except (CableSimError, Interrupted, KeyboardInterrupt) as exc:
            status, reason, code = outcome(exc)
        finally:
            guard.disarm()
        wall = wallclock.perf_counter() - start
        files, result = [], {"finished": now_iso(), "wall_time_s": wall}
        try:
            if st is not None:
                outputs = dict(st.outputs)
                write_json(out / "static.json", {
                    "scenario": sc.to_dict(), "iterations": st.iterations, "wall_time_s": wall,
                    "outputs": outputs, "units": {k: cable_core.OUTPUT_UNITS.get(k, "") for k in outputs},
                    "positions": np.asarray(st.positions, dtype=float)})
                files.append("static.json")
                result.update(iterations=st.iterations, outputs=outputs)
                if not args.no_plots:
                    files += [p.name for p in plots_or_note(write_static_plot, out, st, sc)]
        except OutputError as exc:
            status, reason, code = outcome(exc)
        result["files"] = files
        summary.update(status=status, reason=reason, error=reason, **result)
    if code != EXIT_OK:
        print(f"error: {reason}", file=sys.stderr)
        print(f"summary.json (status {status!r}) written to {out}/", file=sys.stderr)
        return code
    print(f"{sc.name}: static equilibrium in {st.iterations} iterations ({wall:.3g} s)")
    for name in ("tension_top", "tension_bottom", "body_depth", "layback", "cable_length"):
        if name in st.outputs:
            print(f"  {column_header(name):24s} {st.outputs[name]:.6g}")
    print(f"  wrote {out}/: {', '.join(['summary.json'] + files)}")
    return EXIT_OK


def format_value(value) -> str:
    """Compact text for one resolved scenario value."""
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        if len(value) > 4:
            return f"[{len(value)} rows]"
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


def cmd_validate(args) -> int:
    """``cable-sim validate``: load the scenario, print the resolved values table by table."""
    sc = cable_core.load_scenario(args.scenario, overrides=args.set or None)
    resolved = sc.to_dict()
    print(f"{args.scenario}: valid")
    for key, value in resolved.items():
        if isinstance(value, dict):
            items = ", ".join(f"{k}={format_value(v)}" for k, v in value.items())
            print(textwrap.fill(f"[{key}] {items}", width=100, initial_indent="  ",
                                subsequent_indent="      "))
        elif value not in (None, ""):
            print(f"  {key} = {format_value(value)}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# sweep
# ----------------------------------------------------------------------------------------------

# (depth, tension, slack length) columns the envelope plots draw, by mode: the static equilibrium's
# values, or a dynamic case's extremes (deepest body, largest top tension, any slack)
ENVELOPE_COLUMNS = {"static": ("body_depth", "tension_top", "slack_length"),
                    "dynamic": ("body_depth_max", "tension_top_max", "slack_length_max")}
MAX_ENVELOPE_PLOTS = 50


def axis_label(key: str, units: dict) -> str:
    return f"{key} [{units.get(key, '-')}]"


def write_sweep_plots(out: Path, result, mode: str, x_key: str | None, line_key: str | None,
                      limit: float | None) -> list[Path]:
    """envelope.png (or envelope_NN.png, one per combination of the other varied keys): body depth and
    top tension against ``x_key`` (default tow.speed, else the first varied key), one line per
    ``line_key`` (default cable.length)."""
    keys = result.keys
    x_key = x_key or (sweep.TOW_SPEED if sweep.TOW_SPEED in keys else keys[0])
    if line_key is None:
        line_key = "cable.length" if "cable.length" in keys and x_key != "cable.length" else None
    numeric = all(isinstance(r[k], (int, float)) and not isinstance(r[k], bool)
                  for r in result.rows for k in (x_key, line_key) if k is not None)
    if not numeric:
        print(f"note: envelope plots skipped ({x_key} or {line_key} is not a number)", file=sys.stderr)
        return []
    plotting = load_plotting()
    if plotting is None:
        return []
    others = [k for k in keys if k not in (x_key, line_key)]
    groups: dict[tuple, list[dict]] = {}
    for r in result.rows:
        groups.setdefault(tuple(json.dumps(r[k]) for k in others), []).append(r)
    if len(groups) > MAX_ENVELOPE_PLOTS:
        print(f"note: {len(groups)} envelope plots would be drawn; only the first {MAX_ENVELOPE_PLOTS}",
              file=sys.stderr)
    depth, tension, slack = ENVELOPE_COLUMNS[mode]
    suffix = " (extremes of the run)" if mode == "dynamic" else " (static)"
    paths = []
    for i, (group, rows) in enumerate(list(groups.items())[:MAX_ENVELOPE_PLOTS]):
        name = "envelope.png" if len(groups) == 1 else f"envelope_{i:02d}.png"
        fixed = ", ".join(f"{k} = {v}" for k, v in zip(others, group))
        col = {c: np.array([r[c] for r in rows], dtype=float)
               for c in (x_key, depth, tension, slack)}
        lines = (np.array([r[line_key] for r in rows], dtype=float) if line_key else np.zeros(len(rows)))
        with np.errstate(invalid="ignore"):
            is_slack = col[slack] > 0.0
        paths.append(plotting.plot_envelope(
            col[x_key], lines, col[depth], col[tension], out / name, slack=is_slack, overload_limit=limit,
            x_label=axis_label(x_key, result.units),
            line_label=axis_label(line_key, result.units) if line_key else "all cases",
            depth_label=f"{depth} [m]", tension_label=f"{tension} [N]",
            title=f"{result.scenario_name}: envelope{suffix}" + (f"\n{fixed}" if fixed else "")))
    return paths


def cmd_sweep(args) -> int:
    """``cable-sim sweep``: the grid of --vary values over the scenario on dask.distributed, into the
    tidy table sweep.csv / sweep.parquet (one row per case) and envelope plots; resumable."""
    base = cable_core.load_scenario(args.scenario, overrides=args.set or None)
    axes = [sweep.parse_vary(v) for v in args.vary or []]
    if args.batch is not None and args.batch < 1:
        raise ScenarioError("--batch", f"must be an integer >= 1, got {args.batch}")
    if args.workers is not None and args.workers < 1:
        raise ScenarioError("--workers", f"must be an integer >= 1, got {args.workers}")
    if args.max_tension is not None and not (math.isfinite(args.max_tension) and args.max_tension > 0):
        raise ScenarioError("--max-tension", f"must be a positive number of N, got {args.max_tension}")
    cases = sweep.plan(base, axes, args.mode)       # refuses a bad grid before anything starts
    for option, key in (("--plot-x", args.plot_x), ("--plot-lines", args.plot_lines)):
        if key is not None and key not in [a.key for a in axes]:
            raise ScenarioError(option, f"{key!r} is not a varied key (varied: {', '.join(a.key for a in axes)})")
    try:
        sweep.require_extra()       # a missing engine or Parquet writer is said before anything starts
    except ImportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    out = Path(args.out) if args.out else Path("results") / f"{Path(args.scenario).stem}_sweep"
    with SignalGuard() as guard, OutputFolder(out) as folder:
        say_notes(folder)
        if not args.quiet:
            where = sweep.scheduler_address(args.scheduler) or "a local cluster"
            print(f"{base.name}: {len(cases)} {args.mode} cases on {where}", file=sys.stderr)
        try:
            guard.arm()
            result = sweep.run_sweep(base, axes, out, mode=args.mode, scheduler=args.scheduler,
                                     n_workers=args.workers, batch=args.batch, retry_failed=args.retry_failed,
                                     progress=not args.quiet, cases=cases,
                                     meta={"command": ["cable-sim", *args.argv], "started": now_iso()})
        except (Interrupted, KeyboardInterrupt) as exc:
            _, reason, code = outcome(exc)
            print(f"{reason}: the finished cases are kept in {out}/{sweep.CASES} and in the table; "
                  f"the same command resumes the sweep", file=sys.stderr)
            return code
        finally:
            guard.disarm()
        files = list(result.files)
        if not args.no_plots:
            files += [p.name for p in plots_or_note(write_sweep_plots, out, result, args.mode, args.plot_x,
                                                    args.plot_lines, args.max_tension)]
    if not args.quiet:
        print(f"{result.ran} cases run ({result.failed} failed), {result.skipped} already done, in "
              f"{result.wall_time_s:.3g} s ({result.batch} per task)")
        failed = [r for r in result.rows if r["status"] == "failed"]
        for r in failed[:5]:
            print(f"  case {r['case']} failed: {r['error']}")
        if len(failed) > 5:
            print(f"  ... {len(failed) - 5} more failed cases (status column of {sweep.TABLE_CSV})")
        print(f"  wrote {out}/: {', '.join(files)}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# entry point
# ----------------------------------------------------------------------------------------------

def add_plugin_commands(sub, fmt) -> None:
    """The subcommands of the project's other packages (build-fmu: fmu.build.add_command), found through
    their entry points (COMMAND_ENTRY_POINTS, pyproject.toml) so that the core imports none of them. A
    plugin that fails to load or to add its subcommand is left out with one warning naming it; the
    other subcommands work."""
    for command in entry_points(group=COMMAND_ENTRY_POINTS):
        try:
            command.load()(sub, fmt)
        except Exception as exc:        # whatever a broken plugin raises, the core's commands must work
            print(f"warning: the cable-sim plugin {command.name!r} ({command.value}) failed to load and is "
                  f"left out: {type(exc).__name__}: {exc}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of ``cable-sim``."""
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
        prog="cable-sim", description="Underwater cable dynamics (cubic-spline FE model, Fang et al. 2013).",
        epilog=EXIT_CODES_HELP, formatter_class=fmt)
    parser.add_argument("--version", action="version", version=f"cable-sim {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    def scenario_args(p, out_help):
        p.add_argument("scenario", help="scenario TOML file (see docs/scenarios.md)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scenario value, e.g. --set cable.length=120 (repeatable)")
        p.add_argument("--out", metavar="DIR", help=out_help)

    limit = validation.range_text(cable_core.scenario.input_limits()["duration"])
    p = sub.add_parser("run", help="simulate a scenario and write time series, snapshots, summary, plots",
                       epilog=EXIT_CODES_HELP, formatter_class=fmt)
    scenario_args(p, "output folder (default results/<scenario stem>); an earlier run's results there are "
                     "moved to DIR/previous/")
    p.add_argument("--duration", type=float, metavar="S",
                   help=f"simulated seconds in {limit} (default: solver.duration of the scenario)")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress and no summary on the terminal")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("static", help="solve the static equilibrium of a scenario",
                       epilog=EXIT_CODES_HELP, formatter_class=fmt)
    scenario_args(p, "output folder for static.json and summary.json (default results/<scenario stem>); "
                     "an earlier run's results there are moved to DIR/previous/")
    p.add_argument("--no-plots", action="store_true", help="do not write the shape plot")
    p.set_defaults(func=cmd_static)

    p = sub.add_parser("validate", help="check a scenario file and print its resolved values")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    p.set_defaults(func=cmd_validate)

    add_plugin_commands(sub, fmt)

    p = sub.add_parser("sweep", help="run a grid of scenario variants on dask.distributed (docs/sweep.md)",
                       epilog=EXIT_CODES_HELP, formatter_class=fmt)
    scenario_args(p, "output folder (default results/<scenario stem>_sweep); a sweep re-run into it skips "
                     "the cases already done")
    p.add_argument("--vary", action="append", metavar="KEY=SPEC", help=sweep.VARY_HELP + " (repeatable)")
    p.add_argument("--mode", choices=sweep.MODES, default="static",
                   help="static: solve_static at initial.ship_velocity; dynamic: a full run (default static)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing dask scheduler (default: the dask config's scheduler-address, else a "
                        "local cluster of one worker per core)")
    p.add_argument("--workers", type=int, metavar="N", help="workers of the local cluster (default: one per core)")
    p.add_argument("--batch", type=int, metavar="N", help="cases per dask task (default: automatic)")
    p.add_argument("--retry-failed", action="store_true", help="run the cases that failed before again")
    p.add_argument("--max-tension", type=float, metavar="N", help="tension limit marked on the envelope plots")
    p.add_argument("--plot-x", metavar="KEY", help="varied key on the plots' x axis (default tow.speed)")
    p.add_argument("--plot-lines", metavar="KEY", help="varied key drawn as one line each (default cable.length)")
    p.add_argument("--no-plots", action="store_true", help="do not write the envelope plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary on the terminal")
    p.set_defaults(func=cmd_sweep)

    return parser


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns (and exits with) the exit code (EXIT_CODES_HELP)."""
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        code = args.func(args)
    except (ScenarioError, InputError, OutputFolderError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_INPUT
    except OutputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_OUTPUT
    except OSError as exc:
        name = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"error: cannot write {name}{exc.strerror or exc}", file=sys.stderr)
        code = EXIT_OUTPUT
    except CableSimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_SOLVER
    except Interrupted as exc:
        print(f"{exc} before the run started; nothing written", file=sys.stderr)
        code = exc.exit_code
    except KeyboardInterrupt:
        code = 128 + signal.SIGINT
    return code


if __name__ == "__main__":
    sys.exit(main())
