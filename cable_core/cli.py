"""The ``cable-sim`` command line: run, static, validate and build-fmu.

Exit codes: 0 success, 2 bad input (scenario or option; the message names the key; or an
output folder that cannot be written),
3 solver failure (divergence, reel-in limit; the results computed up to it are still written),
130 interrupted (partial results written).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import textwrap
import time as wallclock
from pathlib import Path

import numpy as np

import cable_core
from cable_core.errors import CableSimError, ReelInLimitError, ScenarioError, SolverDivergence

EXIT_OK, EXIT_INPUT, EXIT_SOLVER, EXIT_INTERRUPT = 0, 2, 3, 130


class InputError(Exception):
    """A bad command-line option (not a scenario key)."""


# ----------------------------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------------------------

def column_header(name: str) -> str:
    """CSV column title with its unit, e.g. ``"tension_top [N]"`` (dimensionless -> ``[-]``)."""
    unit = cable_core.OUTPUT_UNITS.get(name, "")
    if unit in ("", "–", "—"):
        unit = "-"
    return f"{name} [{unit}]"


def finite_or_none(value):
    """JSON-safe float: non-finite numbers become null."""
    value = float(value)
    return value if math.isfinite(value) else None


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as indented JSON (numpy scalars and arrays converted)."""
    def convert(obj):
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, Path):
            return str(obj)
        raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")
    path.write_text(json.dumps(data, indent=2, default=convert, allow_nan=False) + "\n")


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

class Recorder:
    """Outputs at every output step and node positions at snapshot times, kept as the run goes
    so that a solver failure loses nothing already computed."""

    def __init__(self, snapshot_interval: float):
        self.rows: list[dict] = []
        self.snapshot_times: list[float] = []
        self.snapshots: list[np.ndarray] = []
        self.snapshot_interval = snapshot_interval
        self.next_snapshot = -math.inf

    def record(self, sim, force_snapshot: bool = False) -> None:
        """Append the current outputs; take a snapshot if one is due (or forced)."""
        self.rows.append(dict(sim.outputs()))
        t = sim.time
        if force_snapshot or t >= self.next_snapshot - 1e-9 * max(1.0, abs(t)):
            if not self.snapshot_times or t > self.snapshot_times[-1]:
                self.snapshot_times.append(t)
                self.snapshots.append(np.array(sim.node_positions(), dtype=float))
            self.next_snapshot = t + self.snapshot_interval

    def columns(self) -> list[str]:
        """Output names: those of OUTPUT_UNITS first (time first), then any others the core gives."""
        names = list(self.rows[0]) if self.rows else []
        ordered = [n for n in cable_core.OUTPUT_UNITS if n in names]
        return ordered + [n for n in names if n not in ordered]

    def array(self, name: str) -> np.ndarray:
        """One output over the recorded steps."""
        return np.array([row.get(name, np.nan) for row in self.rows], dtype=float)


def simulate(sim, duration: float, output_interval: float, recorder: Recorder,
             progress: Progress) -> None:
    """Step ``sim`` for ``duration`` s, recording every ``output_interval`` s. Exceptions from the
    core propagate; everything recorded before them stays in ``recorder``."""
    t0 = sim.time
    t_end = t0 + duration
    n_out = max(1, int(math.ceil(duration / output_interval - 1e-9)))
    recorder.record(sim, force_snapshot=True)
    progress.update(sim.time)
    for k in range(1, n_out + 1):
        target = t_end if k == n_out else t0 + k * output_interval
        sim.step(target - sim.time)
        recorder.record(sim, force_snapshot=(k == n_out))
        progress.update(sim.time)


def write_timeseries(path: Path, recorder: Recorder) -> None:
    """timeseries.csv: one row per output step, headers ``name [unit]``."""
    names = recorder.columns()
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow([column_header(n) for n in names])
        for row in recorder.rows:
            writer.writerow([repr(float(row[n])) for n in names])


def write_snapshots(path: Path, recorder: Recorder) -> None:
    """snapshots.npz: ``times`` (m,) s and ``positions_0000`` ... (n_i, 3) m, node 0 = top."""
    arrays = {"times": np.array(recorder.snapshot_times, dtype=float)}
    for i, pos in enumerate(recorder.snapshots):
        arrays[f"positions_{i:04d}"] = pos
    np.savez_compressed(path, **arrays)


def write_run_plots(out: Path, recorder: Recorder, title: str) -> list[Path]:
    """cable_shapes.png, body_depth.png and tension_top.png (paper Figs. 5-7)."""
    plotting = load_plotting()
    if plotting is None or not recorder.rows:
        return []
    t = recorder.array("time")
    return [
        plotting.plot_shapes(recorder.snapshot_times, recorder.snapshots, out / "cable_shapes.png",
                             title=f"{title}: cable shape (dot = bottom end)"),
        plotting.plot_timeseries(t, recorder.array("body_depth"), "body depth [m]",
                                 out / "body_depth.png", title=f"{title}: bottom-end depth",
                                 invert_y=True),
        plotting.plot_timeseries(t, recorder.array("tension_top"), "top tension [N]",
                                 out / "tension_top.png", title=f"{title}: tension at the top end"),
    ]


def run_summary(sc, recorder: Recorder, wall: float, status: str, error: str | None,
                n_steps: int | None, evaluation: str) -> dict:
    """Content of summary.json; `evaluation`: "numba" (the kernel) or "numpy" (CableModel.evaluation)."""
    summary = {"status": status, "error": error, "scenario": sc.to_dict(), "evaluation": evaluation}
    if recorder.rows:
        t = recorder.array("time")
        tension = recorder.array("tension_top")
        sim_time = float(t[-1] - t[0])
        summary.update({
            "final_outputs": {k: finite_or_none(v) for k, v in recorder.rows[-1].items()},
            "tension_top_min": finite_or_none(np.nanmin(tension)),
            "tension_top_max": finite_or_none(np.nanmax(tension)),
            "time_of_tension_top_max": finite_or_none(t[int(np.nanargmax(tension))]),
            "sim_time_s": sim_time,
            "wall_time_s": wall,
            "real_time_factor": sim_time / wall if wall > 0 else None,
            "n_output_steps": len(recorder.rows) - 1,
            "n_solver_steps": n_steps,
            "n_snapshots": len(recorder.snapshots),
            "units": {k: cable_core.OUTPUT_UNITS.get(k, "") for k in recorder.rows[-1]},
        })
    return summary


def cmd_run(args) -> int:
    """``cable-sim run``: simulate, then write timeseries.csv, snapshots.npz, summary.json, plots."""
    sc = cable_core.load_scenario(args.scenario, overrides=args.set or None)
    duration = sc.solver.duration if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration > 0):
        raise InputError(f"--duration must be a positive number of seconds, got {duration}")
    out = Path(args.out) if args.out else default_out_dir(args.scenario)
    out.mkdir(parents=True, exist_ok=True)

    sim = cable_core.Simulation(sc)
    recorder = Recorder(sc.solver.snapshot_interval)
    progress = Progress(sim.time, duration, enabled=not args.quiet)
    status, error, code = "completed", None, EXIT_OK
    start = wallclock.perf_counter()
    try:
        simulate(sim, duration, sc.solver.output_interval, recorder, progress)
    except (SolverDivergence, ReelInLimitError) as exc:
        status, error, code = "failed", str(exc), EXIT_SOLVER
    except KeyboardInterrupt:
        status, error, code = "interrupted", "interrupted by the user", EXIT_INTERRUPT
    finally:
        progress.close()
    wall = wallclock.perf_counter() - start
    if code != EXIT_OK and recorder.rows and sim.time > recorder.rows[-1]["time"]:
        recorder.record(sim, force_snapshot=True)  # the last good state, reached between outputs

    write_timeseries(out / "timeseries.csv", recorder)
    write_snapshots(out / "snapshots.npz", recorder)
    write_json(out / "summary.json",
               run_summary(sc, recorder, wall, status, error, sim.steps, sim.model.evaluation))
    plots = [] if args.no_plots else write_run_plots(out, recorder, sc.name)

    if code != EXIT_OK:
        print(f"error: {error}", file=sys.stderr)
        reached = f" up to t = {recorder.rows[-1]['time']:.6g} s" if recorder.rows else ""
        print(f"partial results{reached} written to {out}/", file=sys.stderr)
        return code
    if not args.quiet:
        last = recorder.rows[-1]
        tension = recorder.array("tension_top")
        print(f"{sc.name}: {duration:g} s simulated in {wall:.3g} s wall "
              f"({duration / wall:.3g}x real time, {sim.model.evaluation})")
        print(f"  final: top tension {last['tension_top']:.6g} N, body depth {last['body_depth']:.6g} m, "
              f"layback {last['layback']:.6g} m, cable length {last['cable_length']:.6g} m, "
              f"{int(last['n_nodes'])} nodes")
        print(f"  top tension range {np.nanmin(tension):.6g} .. {np.nanmax(tension):.6g} N")
        files = ["timeseries.csv", "snapshots.npz", "summary.json"] + [p.name for p in plots]
        print(f"  wrote {out}/: {', '.join(files)}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# static, validate, build-fmu
# ----------------------------------------------------------------------------------------------

def cmd_static(args) -> int:
    """``cable-sim static``: solve the static equilibrium, print it, write static.json and a plot."""
    sc = cable_core.load_scenario(args.scenario, overrides=args.set or None)
    start = wallclock.perf_counter()
    st = cable_core.solve_static(sc)
    wall = wallclock.perf_counter() - start
    outputs = {k: finite_or_none(v) for k, v in st.outputs.items()}
    print(f"{sc.name}: static equilibrium in {st.iterations} iterations ({wall:.3g} s)")
    for name in ("tension_top", "tension_bottom", "body_depth", "layback", "cable_length"):
        if name in outputs:
            print(f"  {column_header(name):24s} {outputs[name]:.6g}")
    out = Path(args.out) if args.out else default_out_dir(args.scenario)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "static.json", {
        "scenario": sc.to_dict(), "iterations": st.iterations, "wall_time_s": wall,
        "outputs": outputs, "units": {k: cable_core.OUTPUT_UNITS.get(k, "") for k in outputs},
        "positions": np.asarray(st.positions, dtype=float)})
    files = ["static.json"]
    if not args.no_plots:
        plotting = load_plotting()
        if plotting is not None:
            plotting.plot_shapes([sc.solver.t_start], [np.asarray(st.positions)],
                                 out / "static_shape.png",
                                 title=f"{sc.name}: static equilibrium (dot = bottom end)")
            files.append("static_shape.png")
    print(f"  wrote {out}/: {', '.join(files)}")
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


def cmd_build_fmu(args) -> int:
    """``cable-sim build-fmu``: build the FMI 2.0 co-simulation FMU via fmu.build.build_fmu."""
    try:
        from fmu import build
    except ImportError as exc:
        print(f"error: the FMU builder is not available ({exc}); install with: "
              f"pip install -e '.[fmu]' from a checkout that has fmu/", file=sys.stderr)
        return EXIT_INPUT
    path = build.build_fmu(args.scenario, Path(args.out))
    print(path)
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# entry point
# ----------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of ``cable-sim``."""
    parser = argparse.ArgumentParser(
        prog="cable-sim", description="Underwater cable dynamics (cubic-spline FE model, Fang et al. 2013).")
    sub = parser.add_subparsers(dest="command", required=True)

    def scenario_args(p, out_help):
        p.add_argument("scenario", help="scenario TOML file (see docs/scenarios.md)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scenario value, e.g. --set cable.length=120 (repeatable)")
        p.add_argument("--out", metavar="DIR", help=out_help)

    p = sub.add_parser("run", help="simulate a scenario and write time series, snapshots, summary, plots")
    scenario_args(p, "output folder (default results/<scenario stem>)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds (default: solver.duration of the scenario)")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress and no summary on the terminal")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("static", help="solve the static equilibrium of a scenario")
    scenario_args(p, "output folder for static.json (default results/<scenario stem>)")
    p.add_argument("--no-plots", action="store_true", help="do not write the shape plot")
    p.set_defaults(func=cmd_static)

    p = sub.add_parser("validate", help="check a scenario file and print its resolved values")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("build-fmu", help="build the FMI 2.0 co-simulation FMU (needs the [fmu] extra)")
    p.add_argument("--scenario", default=None, help="scenario TOML built into the FMU as its default")
    p.add_argument("--out", default="build/fmu", metavar="DIR", help="output folder (default build/fmu)")
    p.set_defaults(func=cmd_build_fmu)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns (and exits with) the exit code."""
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
    except (ScenarioError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_INPUT
    except OSError as exc:
        print(f"error: cannot write the results: {exc}", file=sys.stderr)
        code = EXIT_INPUT
    except CableSimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_SOLVER
    except KeyboardInterrupt:
        code = EXIT_INTERRUPT
    return code


if __name__ == "__main__":
    sys.exit(main())
