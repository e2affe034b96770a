"""Design sweeps: the Cartesian grid of ``--set``-style overrides of one scenario, run on dask.distributed.

Each case is one scenario (the base with the grid point's overrides), validated before anything is
submitted, and solved statically (``solve_static`` at ``initial.ship_velocity``) or dynamically (a full
``Simulation.run``) on a dask worker. A case that fails (divergence, reel-in limit) is recorded with
its error and the sweep goes on. Every finished case is logged at once in ``OUT/cases.jsonl``, keyed on a content hash of its resolved scenario and the mode, so that a sweep re-run into the same
folder skips what is done. The result is one tidy table, one row per case (``SweepResult``), written
as ``sweep.csv`` and ``sweep.parquet``.

Only this module imports dask (and tqdm, pyarrow; ``require_extra`` checks that they import before a sweep
starts, so that a missing one is found before any case runs); the solver modules never do. docs/sweep.md
has the user's guide, including how to run on a cluster of other machines.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import importlib
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import CableSimError, ScenarioError
from .monitor import EXTREME_OUTPUTS
from .results import OutputError, json_safe, write_atomic, write_json
from .scenario import Scenario, key_unit, load_scenario, parse_value
from .outputs import OUTPUT_UNITS
from .simulation import Simulation
from .static import solve_static

MODES = ("static", "dynamic")
CASES, TABLE_CSV, TABLE_PARQUET, SWEEP_JSON = "cases.jsonl", "sweep.csv", "sweep.parquet", "sweep.json"
# A sweep-only key: a steady tow at this speed along +x (m/s). It sets initial.ship_velocity (the static
# equilibrium's tow velocity, also the start of a dynamic case) and a constant top.velocity_schedule.
TOW_SPEED = "tow.speed"
VARY_HELP = ("KEY=START:STOP:STEP (STOP included) or KEY=V1,V2,... (TOML values; lists in brackets); KEY is "
             f"any scenario key (as for --set) or {TOW_SPEED} (m/s, a steady tow along +x)")
MAX_CASES = 1_000_000
EXTRA = "pip install '.[sweep]'"     # how to install what a sweep imports (in the project's folder)


class EngineError(CableSimError, RuntimeError):
    """The dask cluster failed the sweep itself (not one case): the sweep stops, resumable."""


def require_extra() -> None:
    """Import what a sweep needs (distributed, pyarrow's Parquet writer, tqdm); ImportError naming the
    missing one and the extra to install (EXTRA) if one does not import."""
    for name in ("distributed", "pyarrow.parquet", "tqdm"):
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ImportError(f"a sweep needs {name.split('.')[0]}, which does not import ({exc}); install "
                              f"the sweep extra: {EXTRA}") from None


# ---------------------------------------------------------------------------------------------- the grid

@dataclass(frozen=True)
class Axis:
    """One varied key and its values, as TOML texts (what ``--set KEY=TEXT`` takes)."""

    key: str
    texts: tuple[str, ...]

    @property
    def values(self) -> list:
        """The values as Python objects (numbers, strings, lists)."""
        return [parse_value(t) for t in self.texts]


def _split_top_level(text: str) -> list[str]:
    """Split at commas outside brackets: ``[0,0,0],[1,0,0]`` -> two items."""
    items, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    items.append(text[start:])
    return [s.strip() for s in items]


def _number_text(x: float, integer: bool) -> str:
    return str(int(round(x))) if integer else repr(float(f"{x:.12g}"))


def parse_vary(spec: str) -> Axis:
    """``KEY=START:STOP:STEP`` (STOP included when it lies on the grid, to 1e-9 of a step) or
    ``KEY=V1,V2,...``; raises ScenarioError naming the key (or ``--vary``) on a malformed spec."""
    if not isinstance(spec, str) or "=" not in spec:
        raise ScenarioError("--vary", f"must be KEY=START:STOP:STEP or KEY=V1,V2,..., got {spec!r}")
    key, text = (s.strip() for s in spec.split("=", 1))
    if not key:
        raise ScenarioError("--vary", f"no key before '=' in {spec!r}")
    if ":" in text and not text.lstrip().startswith(("[", '"', "'")):
        parts = text.split(":")
        nums = [parse_value(p) for p in parts]
        if len(parts) != 3 or not all(isinstance(n, (int, float)) and not isinstance(n, bool) for n in nums):
            raise ScenarioError(key, f"range must be START:STOP:STEP with three numbers, got {text!r}")
        start, stop, step = nums
        if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)) or step <= 0 or stop < start:
            raise ScenarioError(key, f"range {text!r} needs finite numbers, STEP > 0 and STOP >= START")
        count = int(math.floor((stop - start) / step + 1e-9)) + 1
        if count > MAX_CASES:
            raise ScenarioError(key, f"range {text!r} has {count} values, more than {MAX_CASES}")
        integer = all(isinstance(n, int) for n in nums)
        texts = tuple(_number_text(start + i * step, integer) for i in range(count))
    else:
        texts = tuple(_split_top_level(text))
        if not all(texts):
            raise ScenarioError(key, f"empty value in {text!r}")
    if len(set(texts)) != len(texts):
        raise ScenarioError(key, f"values repeat in {text!r}")
    return Axis(key, texts)


def _overrides(sc: Scenario, key: str, u, text: str) -> dict:
    """The scenario overrides of one grid value ``u`` (parsed from ``text``; ``tow.speed`` expands into
    two keys)."""
    if key != TOW_SPEED:
        return {key: u}
    if isinstance(u, bool) or not isinstance(u, (int, float)):
        raise ScenarioError(TOW_SPEED, f"must be a number (m/s), got {text!r}")
    return {"initial.ship_velocity": [u, 0.0, 0.0], "top.velocity_schedule": [[sc.solver.t_start, u, 0.0, 0.0]]}


def case_hash(sc: Scenario, mode: str) -> str:
    """Content hash of what a case computes: the mode and the resolved scenario (not its name or
    description, which change no result)."""
    data = sc.to_dict()
    data.pop("name", None)
    data.pop("description", None)
    text = json.dumps({"mode": mode, "scenario": data}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


@dataclass
class Case:
    """One grid point: its index, the varied values (key -> value), the resolved scenario, its hash."""

    index: int
    values: dict
    scenario: Scenario
    hash: str


def plan(base: Scenario, axes: list[Axis], mode: str) -> list[Case]:
    """The validated cases of the grid, in row-major order (the last axis varies fastest).

    Raises ScenarioError naming the key (and the failing grid point) before anything runs.
    """
    if mode not in MODES:
        raise ScenarioError("--mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    if not axes:
        raise ScenarioError("--vary", "give at least one --vary KEY=...")
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise ScenarioError("--vary", f"a key is varied twice: {', '.join(keys)}")
    n = math.prod(len(a.texts) for a in axes)
    if n > MAX_CASES:
        raise ScenarioError("--vary", f"the grid has {n} cases, more than {MAX_CASES}")
    grid = [(a.key, a.values, a.texts) for a in axes]         # each value parsed once
    cases = []
    for index in range(n):
        overrides, values, rest = {}, {}, index
        for key, parsed, texts in reversed(grid):
            rest, j = divmod(rest, len(texts))
            values[key] = parsed[j]
            overrides.update(_overrides(base, key, parsed[j], texts[j]))
        values = {k: values[k] for k in keys}
        try:
            sc = load_scenario(base, overrides)
        except ScenarioError as exc:
            point = ", ".join(f"{k}={v}" for k, v in values.items())
            raise ScenarioError(exc.key, f"{str(exc).removeprefix(exc.key + ': ')} (case {index}: {point})") from None
        cases.append(Case(index, values, sc, case_hash(sc, mode)))
    return cases


# ------------------------------------------------------------------------------------ one case (worker)

def run_case(scenario: dict, mode: str) -> dict:
    """Solve one case on a worker: ``{"status": "completed" | "failed", "error", "wall_time_s",
    "outputs"}``. Static: the equilibrium's outputs and ``iterations``. Dynamic: ``final_<name>`` of
    every output, ``<name>_min`` / ``_max`` / ``_time_of_min`` / ``_time_of_max`` of the extremes over
    every solver step (Simulation.extremes), ``solver_steps`` and ``slack_events``. A failed case
    keeps what it reached (a dynamic one its extremes up to the failure)."""
    start = time.perf_counter()
    outputs, status, error = {}, "completed", None
    sim = None
    try:
        sc = load_scenario(scenario)
        if mode == "static":
            st = solve_static(sc)
            outputs = dict(st.outputs, iterations=st.iterations)
            outputs.pop("time", None)           # t_start, the same for every case
        else:
            sim = Simulation(sc)
            sim.run()
    except Exception as exc:        # a failing case is a result of the sweep, whatever the cause
        status = "failed"
        error = str(exc) if isinstance(exc, CableSimError) else f"{type(exc).__name__}: {exc}"
    if sim is not None:
        outputs = {f"final_{k}": v for k, v in sim.outputs().items()}
        for name, e in sim.extremes.items():
            outputs.update({f"{name}_{k}": v for k, v in e.items()})
        outputs.update(solver_steps=sim.steps, slack_events=len(sim.slack_events))
    return {"status": status, "error": error, "wall_time_s": time.perf_counter() - start,
            "outputs": {k: float(v) for k, v in outputs.items()}}


def run_batch(items: list[tuple[str, dict]], mode: str) -> list[tuple[str, dict]]:
    """``run_case`` for several (hash, scenario dict) pairs in one task (amortises the engine's per-task cost)."""
    return [(h, run_case(s, mode)) for h, s in items]


# ------------------------------------------------------------------------------------------ the engine

def local_cluster_kwargs(n_workers: int | None = None, processes: bool = True) -> dict:
    """LocalCluster arguments: one single-threaded worker per core (the solver holds the GIL), on
    127.0.0.1 only (worker processes; the scheduler's HTTP server too, on a free port) or in this
    process (``processes=False``: dask's in-process transport)."""
    if n_workers is None:
        n_workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    kwargs = {"n_workers": int(n_workers), "threads_per_worker": 1, "processes": processes,
              "dashboard_address": "127.0.0.1:0"}
    return dict(kwargs, host="127.0.0.1") if processes else kwargs


def scheduler_address(scheduler: str | None = None) -> str | None:
    """The scheduler a sweep connects to: ``scheduler``, else the dask config's ``scheduler-address``
    (e.g. the environment variable DASK_SCHEDULER_ADDRESS), else None (a local cluster)."""
    import dask
    return scheduler or dask.config.get("scheduler-address", None)


@contextlib.contextmanager
def connect(scheduler: str | None = None, n_workers: int | None = None):
    """A dask Client to ``scheduler_address(scheduler)``, else to a LocalCluster of ``n_workers``
    (default one per core) on this machine, closed on exit."""
    from distributed import Client, LocalCluster
    address = scheduler_address(scheduler)
    if address:
        try:
            client = Client(address)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ScenarioError("--scheduler", f"cannot connect to {address}: {exc}") from None
        with client:
            yield client
        return
    with LocalCluster(**local_cluster_kwargs(n_workers)) as cluster, Client(cluster) as client:
        yield client


def worker_count(client) -> int:
    """Threads across the cluster's workers now (at least 1)."""
    return max(sum(w.get("nthreads", 1) for w in client.scheduler_info(n_workers=-1)["workers"].values()), 1)


def auto_batch(n_cases: int, workers: int, mode: str) -> int:
    """Cases per task: one for dynamic cases (seconds each). Static cases take ~10-50 ms and the engine
    2-4 ms a task (bench/sweep_static.py): 10 a task keeps its cost to a few %, fewer when that would
    leave a worker fewer than 4 tasks (the load must still spread)."""
    if mode == "dynamic":
        return 1
    return max(1, min(10, n_cases // (4 * max(workers, 1))))


def batches(items: list, size: int) -> list[list]:
    """``items`` dealt into ceil(len / size) tasks round-robin, so that neighbouring cases of the grid
    (alike in cost: the first axes vary slowest) go to different tasks and the tasks cost alike."""
    n = max(1, math.ceil(len(items) / size))
    return [items[k::n] for k in range(n)]


# ----------------------------------------------------------------------------------------------- a sweep

@dataclass
class SweepResult:
    """The tidy table: ``columns`` in order, ``rows`` (one dict per case, grid order), ``units``
    (column -> unit), and counts of what this call did."""

    columns: list[str]
    rows: list[dict]
    units: dict
    keys: list[str] = field(default_factory=list)
    scenario_name: str = ""
    ran: int = 0
    skipped: int = 0
    failed: int = 0
    wall_time_s: float = 0.0
    batch: int = 1
    files: list[str] = field(default_factory=list)

    def column(self, name: str) -> list:
        return [r.get(name) for r in self.rows]


class CaseLog:
    """``OUT/cases.jsonl``: one JSON line per finished case (its hash, mode, varied values, status,
    error, wall time and outputs), appended and flushed as cases finish. A line cut by a kill is
    ignored when read; a hash that appears twice counts as its last line (a retried case)."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / CASES
        self._fh = None

    def load(self) -> dict:
        """hash -> record of the finished cases logged so far."""
        records = {}
        try:
            with open(self.path, encoding="utf-8") as fh:
                for line in fh:
                    try:
                        rec = json.loads(line)
                    except ValueError:
                        continue
                    if isinstance(rec, dict) and rec.get("status") in ("completed", "failed") and "hash" in rec:
                        records[rec["hash"]] = rec
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise OutputError(self.path, exc) from None
        return records

    def append(self, records: list[dict]) -> None:
        try:
            if self._fh is None:
                self._fh = open(self.path, "a+b")
                if self._fh.tell() > 0:             # after a line cut by a kill, start a new line
                    self._fh.seek(-1, os.SEEK_END)
                    if self._fh.read(1) != b"\n":
                        self._fh.write(b"\n")
            self._fh.write("".join(json.dumps(json_safe(r), separators=(",", ":")) + "\n"
                                   for r in records).encode())
            self._fh.flush()
        except OSError as exc:
            raise OutputError(self.path, exc) from None

    def close(self) -> None:
        if self._fh is not None:
            try:
                os.fsync(self._fh.fileno())
            finally:
                self._fh.close()
                self._fh = None


def _output_order(mode: str) -> list[str]:
    names = [n for n in OUTPUT_UNITS if n != "time"]
    if mode == "static":
        return names + ["iterations"]
    cols = [f"final_{n}" for n in names]
    for n in EXTREME_OUTPUTS:
        cols += [f"{n}_min", f"{n}_time_of_min", f"{n}_max", f"{n}_time_of_max"]
    return cols + ["solver_steps", "slack_events"]


def _unit(column: str) -> str:
    for prefix in ("final_",):
        if column.startswith(prefix):
            return OUTPUT_UNITS.get(column[len(prefix):], "")
    for suffix in ("_time_of_min", "_time_of_max"):
        if column.endswith(suffix):
            return "s"
    for suffix in ("_min", "_max"):
        if column.endswith(suffix) and column[:-len(suffix)] in OUTPUT_UNITS:
            return OUTPUT_UNITS[column[:-len(suffix)]]
    return OUTPUT_UNITS.get(column, {"wall_time_s": "s", TOW_SPEED: "m/s"}.get(column, "-"))


def table(cases: list[Case], records: dict, mode: str) -> tuple[list[str], list[dict], dict]:
    """(columns, rows, units) of the tidy table: case, the varied keys, status, error, wall_time_s,
    the outputs (NaN where a case has none), hash."""
    keys = list(cases[0].values) if cases else []
    seen = set().union(*(r["outputs"] for r in records.values())) if records else set()
    outputs = [c for c in _output_order(mode) if c in seen] + sorted(seen - set(_output_order(mode)))
    columns = ["case", *keys, "status", "error", "wall_time_s", *outputs, "hash"]
    rows = []
    for c in cases:
        rec = records.get(c.hash) or {"status": "not run", "error": None, "wall_time_s": math.nan, "outputs": {}}
        row = {"case": c.index, **c.values, "status": rec["status"], "error": rec["error"],
               "wall_time_s": _number(rec["wall_time_s"])}
        row.update({k: _number(rec["outputs"].get(k)) for k in outputs})
        row["hash"] = c.hash
        rows.append(row)
    units = {c: (key_unit(c) if c in keys and c != TOW_SPEED else _unit(c)) for c in columns}
    units.update(case="-", status="-", error="-", hash="-")
    return columns, rows, units


def _number(v) -> float:
    """A stored number; NaN for a missing one (JSON null)."""
    return math.nan if v is None else float(v)


def _cell(v):
    return json.dumps(v, separators=(",", ":")) if isinstance(v, (list, tuple, dict)) else v


def write_table(out: Path, columns: list[str], rows: list[dict], units: dict) -> list[str]:
    """sweep.csv (headers ``name [unit]``, like timeseries.csv) and sweep.parquet (plain column names,
    units in each field's metadata), both written atomically. List values are stored as JSON text."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([f"{c} [{units.get(c, '-') or '-'}]" for c in columns])
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    write_atomic(out / TABLE_CSV, buf.getvalue().encode())
    import pyarrow as pa
    import pyarrow.parquet as pq
    arrays, fields = [], []
    for c in columns:
        values = [_cell(r.get(c)) for r in rows]
        arr = pa.array(values) if values else pa.array([], pa.string())
        if pa.types.is_null(arr.type):
            arr = arr.cast(pa.string())
        arrays.append(arr)
        fields.append(pa.field(c, arr.type, metadata={"unit": units.get(c, "-") or "-"}))
    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields)), sink)
    write_atomic(out / TABLE_PARQUET, sink.getvalue().to_pybytes())
    return [TABLE_CSV, TABLE_PARQUET]


def _progress_bar(total: int, enabled: bool):
    """A tqdm bar on stderr when it is a terminal; otherwise nothing is drawn."""
    if not (enabled and sys.stderr.isatty()):
        return contextlib.nullcontext(None)
    from tqdm import tqdm
    return tqdm(total=total, unit="case", file=sys.stderr, dynamic_ncols=True)


def _run_cases(cl, todo: dict, mode: str, size: int, log: CaseLog, records: dict, progress: bool) -> None:
    """Submit the cases of ``todo`` (hash -> Case) to client ``cl``, ``size`` a task, logging each as it
    finishes into ``log`` and ``records``."""
    from distributed import as_completed
    items = [(h, c.scenario.to_dict()) for h, c in todo.items()]
    tasks = {cl.submit(run_batch, part, mode, pure=False): part for part in batches(items, size)}
    with _progress_bar(len(items), progress) as bar:
        for fut in as_completed(list(tasks)):
            if fut.status == "cancelled":   # the cluster went away: not the cases' fault, stop (resumable)
                raise EngineError(f"the dask cluster cancelled a task ({len(tasks[fut])} cases); the cases "
                                  "done so far are logged, run the sweep again to resume")
            if fut.status == "error":       # outside run_case: e.g. its worker died twice, or cannot import it
                exc = fut.exception()
                done = [(h, {"status": "failed", "error": f"task lost: {type(exc).__name__}: {exc}",
                             "wall_time_s": math.nan, "outputs": {}}) for h, _ in tasks[fut]]
            else:
                done = fut.result()
            fut.release()
            log.append([dict(rec, hash=h, mode=mode, values=todo[h].values) for h, rec in done])
            records.update(done)
            if bar is not None:
                bar.update(len(done))


def run_sweep(base: Scenario, axes: list[Axis], out, mode: str = "static", client=None,
              scheduler: str | None = None, n_workers: int | None = None, batch: int | None = None,
              retry_failed: bool = False, progress: bool = False, meta: dict | None = None,
              cases: list[Case] | None = None) -> SweepResult:
    """Run the grid of ``axes`` over ``base`` into folder ``out`` and return the table (also written as
    sweep.csv / sweep.parquet, with sweep.json saying what was run and how it ended).

    client: a dask ``Client`` to use (else ``connect(scheduler, n_workers)``, only when there is
    something to run). batch: cases per task (None: ``auto_batch``). Cases logged in ``out/cases.jsonl``
    are not run again (failed ones too, unless ``retry_failed``). Raises ScenarioError (naming the
    key) for a bad grid, or for a scheduler that cannot be reached, and ImportError (require_extra) for a
    missing dask.distributed, pyarrow or tqdm, before anything is written.
    ``cases``: the grid's ``plan`` when the caller has it already.
    """
    require_extra()
    out = Path(out)
    cases = plan(base, axes, mode) if cases is None else cases
    log = CaseLog(out)
    logged, records, todo = log.load(), {}, {}
    for c in cases:
        rec = logged.get(c.hash)
        if rec is not None and not (retry_failed and rec["status"] == "failed"):
            records[c.hash] = rec
        else:
            todo.setdefault(c.hash, c)
    skipped = sum(1 for c in cases if c.hash in records)
    engine = (contextlib.nullcontext(client) if client is not None or not todo else connect(scheduler, n_workers))
    with engine as cl:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(out, exc) from None
        start = time.perf_counter()
        summary = {"status": "running", "reason": None, "mode": mode, "scenario": base.source_path,
                   "n_cases": len(cases), "vary": {a.key: list(a.texts) for a in axes}, **(meta or {})}
        write_json(out / SWEEP_JSON, summary)
        size = int(batch) if batch else (auto_batch(len(todo), worker_count(cl), mode) if todo else 1)
        try:
            if todo:
                _run_cases(cl, todo, mode, size, log, records, progress)
            status = "completed"
        except BaseException as exc:
            status = "failed" if isinstance(exc, (CableSimError, OSError)) else "interrupted"
            summary["reason"] = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            log.close()
            ran = sum(h in records for h in todo)
            failed = sum(h in records and records[h]["status"] == "failed" for h in todo)
            columns, rows, units = table(cases, records, mode)
            files = [SWEEP_JSON, *write_table(out, columns, rows, units), CASES]
            wall = time.perf_counter() - start
            summary.update(status=status, ran=ran, skipped=skipped, failed_now=failed, batch=size,
                           n_failed=sum(r["status"] == "failed" for r in rows), wall_time_s=wall, files=files)
            write_json(out / SWEEP_JSON, summary)
    return SweepResult(columns, rows, units, [a.key for a in axes], base.name, ran=ran, skipped=skipped,
                       failed=failed, wall_time_s=wall, batch=size, files=files)
