"""Recording a run and putting it on disk so that nothing computed is lost and nothing stale looks new.

- `Recorder` and `record_run`: the one sampling rule of outputs (a row every output_interval, the last
  at the end) and snapshots (every snapshot_interval, and the last state), used by `Simulation.run`
  and the CLI alike.
- `RunWriter`: a Recorder sink that streams the rows to timeseries.csv (each row flushed as it is
  produced) and the snapshots in chunks (snapshots.parts/part_NNNN.npz, each written atomically),
  and writes snapshots.npz at the end. After a `kill -9` the CSV is valid up to its last row and the
  chunks hold the snapshots up to the last chunk (`load_snapshots` reads either form).
- `OutputFolder`: checks that the folder can be written before anything is simulated, refuses a
  second concurrent run into it (an advisory lock on `.cable-sim.lock`), and moves an earlier run's
  result files aside into `previous/`.
- `write_atomic` / `write_json`: every other file is written to a temporary name and renamed, so a
  full disk or a kill leaves the earlier complete file, never a truncated one; errors name the file.
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import shutil
import time as wallclock
from pathlib import Path

import numpy as np

from .errors import CableSimError

try:
    import fcntl
except ImportError:         # not POSIX: fall back to an exclusive-create lock file
    fcntl = None

SUMMARY, TIMESERIES, SNAPSHOTS, PARTS = "summary.json", "timeseries.csv", "snapshots.npz", "snapshots.parts"
LOCK, PREVIOUS = ".cable-sim.lock", "previous"
# everything a run or a static solve writes: moved aside together so no file of an older run stays
RESULT_FILES = (SUMMARY, TIMESERIES, SNAPSHOTS, PARTS, "static.json", "cable_shapes.png", "body_depth.png",
                "tension_top.png", "static_shape.png")


class OutputError(CableSimError, OSError):
    """A result file or the output folder cannot be written; ``path`` names it."""

    def __init__(self, path, exc: BaseException | str):
        self.path = Path(path)
        self.reason = exc if isinstance(exc, str) else (getattr(exc, "strerror", None) or str(exc)
                                                        or type(exc).__name__)
        super().__init__(f"cannot write {self.path}: {self.reason}")


class OutputFolderError(CableSimError):
    """The output folder cannot be used (found before anything is simulated); ``path`` names it."""

    def __init__(self, folder, message: str):
        self.path = Path(folder)
        super().__init__(f"--out {self.path}: {message}")


class FolderBusyError(OutputFolderError):
    """Another run holds the lock of the output folder."""

    def __init__(self, folder, holder: str):
        super().__init__(folder, f"another cable-sim run ({holder}) is writing there; wait for it to end "
                                 "or choose another folder")


# ------------------------------------------------------------------------------------------- recording

class Recorder:
    """Outputs at every output step and node positions at snapshot times, kept as the run goes so
    that a failure loses nothing already computed; each row / snapshot is also handed to ``sink``
    (``sink.row(dict)``, ``sink.snapshot(t, positions)``) as it is taken."""

    def __init__(self, snapshot_interval: float, sink=None):
        self.rows: list[dict] = []
        self.snapshot_times: list[float] = []
        self.snapshots: list[np.ndarray] = []
        self.snapshot_interval = float(snapshot_interval)
        self.next_snapshot = -math.inf
        self.sink = sink

    def record(self, sim, force_snapshot: bool = False) -> None:
        """Append the current outputs; take a snapshot if one is due (or forced)."""
        row = dict(sim.outputs())
        t = sim.time
        pos = None
        if force_snapshot or t >= self.next_snapshot - 1e-9 * max(1.0, abs(t)):
            if not self.snapshot_times or t > self.snapshot_times[-1]:
                pos = np.array(sim.node_positions(), dtype=float)
            self.next_snapshot = t + self.snapshot_interval
        self.rows.append(row)                   # in memory first: a failing sink loses neither
        if pos is not None:
            self.snapshot_times.append(t)
            self.snapshots.append(pos)
        if self.sink is not None:
            self.sink.row(row)
            if pos is not None:
                self.sink.snapshot(t, pos)

    def columns(self) -> list[str]:
        """Output names in the order the core gives them (Simulation.outputs(): time first)."""
        return list(self.rows[0]) if self.rows else []

    def array(self, name: str) -> np.ndarray:
        """One output over the recorded steps (nan where a row lacks it)."""
        return np.array([row.get(name, np.nan) for row in self.rows], dtype=float)

    def outputs(self) -> dict[str, np.ndarray]:
        """Every output over the recorded steps: name -> (k,) array."""
        return {k: self.array(k) for k in self.columns()}


def record_run(sim, duration: float, output_interval: float, recorder: Recorder, on_row=None,
               whole=contextlib.nullcontext) -> None:
    """Step ``sim`` for ``duration`` s, recording at t0 and every ``output_interval`` s after it (the
    last row at t0 + duration, snapshot forced there). ``on_row(k, n)`` is called after row k of n.
    Each row is recorded within ``whole()``, a context manager that keeps an interruption out of it
    (the CLI's SignalGuard.held: a row is then in memory and in its sink, or in neither).
    Exceptions from the core propagate; everything recorded before them stays in ``recorder``."""
    t0 = sim.time
    t_end = t0 + duration
    n_out = max(1, int(math.ceil(duration / output_interval - 1e-9)))
    with whole():
        recorder.record(sim, force_snapshot=True)
    if on_row is not None:
        on_row(0, n_out)
    for k in range(1, n_out + 1):
        target = t_end if k == n_out else t0 + k * output_interval
        sim.step(target - sim.time)
        with whole():
            recorder.record(sim, force_snapshot=(k == n_out))
        if on_row is not None:
            on_row(k, n_out)


# ------------------------------------------------------------------------------------------- files

def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def json_safe(obj):
    """``obj`` with non-finite floats as None and tuples as lists (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def write_atomic(path, write) -> Path:
    """Write ``path`` through a temporary file in the same folder, fsync'ed and renamed over it:
    readers see the old complete file or the new complete file. ``write`` is bytes, str, or a
    callable taking the open binary file. OutputError (naming ``path``) on any OS error."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            if callable(write):
                write(fh)
            else:
                fh.write(write.encode() if isinstance(write, str) else write)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise OutputError(path, exc) from None
        raise
    return path


def write_json(path, data: dict) -> Path:
    """``data`` as indented strict JSON (numpy values converted, non-finite floats null), atomically."""
    text = json.dumps(json_safe(data), indent=2, default=_json_default, allow_nan=False) + "\n"
    return write_atomic(path, text)


def write_npz(path, arrays: dict) -> Path:
    """A compressed .npz, atomically."""
    return write_atomic(path, lambda fh: np.savez_compressed(fh, **arrays))


def snapshot_arrays(times, positions, first_index: int = 0) -> dict:
    """``times`` and ``positions_NNNN`` (numbered from ``first_index``) as written to the .npz files."""
    arrays = {"times": np.array(times, dtype=float)}
    for i, pos in enumerate(positions, start=first_index):
        arrays[f"positions_{i:04d}"] = np.asarray(pos, dtype=float)
    return arrays


def load_snapshots(folder) -> tuple[np.ndarray, list[np.ndarray]]:
    """Snapshot times and positions of a results folder: snapshots.npz, or the chunks in
    snapshots.parts/ that a killed run left (without the merged file)."""
    folder = Path(folder)
    files = [folder / SNAPSHOTS] if (folder / SNAPSHOTS).exists() else sorted((folder / PARTS).glob("part_*.npz"))
    times, positions = [], []
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            times.extend(z["times"].tolist())
            names = sorted(k for k in z.files if k.startswith("positions_"))
            positions.extend(z[k] for k in names)
    return np.array(times, dtype=float), positions


class RunWriter:
    """Recorder sink streaming a run into ``folder``: CSV rows flushed one by one, snapshots in chunks
    of ``chunk`` (or whatever is pending after ``chunk_seconds`` of wall time)."""

    def __init__(self, folder, column_header, chunk: int = 16, chunk_seconds: float = 5.0):
        self.folder = Path(folder)
        self.column_header = column_header
        self.chunk, self.chunk_seconds = chunk, chunk_seconds
        self.csv_path = self.folder / TIMESERIES
        self.parts = self.folder / PARTS
        self._fh = None
        self._writer = None
        self._columns: list[str] = []
        self._pending: list[tuple[float, np.ndarray]] = []
        self._written = 0          # snapshots already in chunks
        self._n_parts = 0
        self._last_chunk = wallclock.monotonic()
        self.rows_written = 0

    def _csv(self, op):
        try:
            return op()
        except OSError as exc:
            raise OutputError(self.csv_path, exc) from None

    def row(self, row: dict) -> None:
        """Append one CSV row and flush it to the file."""
        if self._fh is None:
            self._columns = list(row)           # the core's order, time first

            def open_csv():
                self._fh = open(self.csv_path, "w", newline="", encoding="utf-8")
                self._writer = csv.writer(self._fh)
                self._writer.writerow([self.column_header(n) for n in self._columns])
                self._fh.flush()
            self._csv(open_csv)
        line = [repr(float(row.get(n, np.nan))) for n in self._columns]

        def write_line():
            self._writer.writerow(line)
            self._fh.flush()
        self._csv(write_line)
        self.rows_written += 1
        if self._pending and wallclock.monotonic() - self._last_chunk >= self.chunk_seconds:
            self.flush_snapshots()

    def snapshot(self, t: float, positions: np.ndarray) -> None:
        """Queue one snapshot; write a chunk when enough are pending."""
        self._pending.append((float(t), np.asarray(positions, dtype=float)))
        if len(self._pending) >= self.chunk or wallclock.monotonic() - self._last_chunk >= self.chunk_seconds:
            self.flush_snapshots()

    def flush_snapshots(self) -> None:
        """Write the pending snapshots as the next chunk file."""
        if not self._pending:
            return
        try:
            self.parts.mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputError(self.parts, exc) from None
        times, positions = zip(*self._pending)
        write_npz(self.parts / f"part_{self._n_parts:04d}.npz", snapshot_arrays(times, positions, self._written))
        self._n_parts += 1
        self._written += len(self._pending)
        self._pending = []
        self._last_chunk = wallclock.monotonic()

    def finish(self, recorder: Recorder) -> tuple[list[str], list[OutputError]]:
        """Close the CSV and write snapshots.npz (all snapshots) in place of the chunks. Each step is
        tried even when another failed (the chunks stay unless snapshots.npz was written); returns
        the names written and the write errors."""
        names, errors = [], []
        if self._fh is not None:
            try:
                self._csv(self._fh.close)
                names.append(TIMESERIES)
            except OutputError as exc:
                errors.append(exc)
        try:
            write_npz(self.folder / SNAPSHOTS, snapshot_arrays(recorder.snapshot_times, recorder.snapshots))
            names.append(SNAPSHOTS)
            self._pending = []
            shutil.rmtree(self.parts, ignore_errors=True)
        except OutputError as exc:
            errors.append(exc)
        return names, errors

    def close(self) -> None:
        """Close the CSV file if still open (no error: used on the way out of a failure)."""
        if self._fh is not None and not self._fh.closed:
            try:
                self._fh.close()
            except OSError:
                pass


# ------------------------------------------------------------------------------------------- the folder

class OutputFolder:
    """The results folder of one run, held for the run's duration (a context manager).

    On entry: creates the folder, takes the lock (FolderBusyError if another run holds it), proves
    that a file can be written (OutputError naming the folder otherwise) and moves the result files of
    an earlier run into ``previous/`` (replacing an older ``previous/``). ``notes`` says what was moved.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.lock_path = self.path / LOCK
        self.notes: list[str] = []
        self._lock_fd = None

    def __enter__(self) -> "OutputFolder":
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise self._error(self.path, exc) from None
        self._lock()
        try:
            probe = self.path / ".cable-sim.probe"
            write_atomic(probe, b"probe")
            probe.unlink()
            self._move_aside()
        except OutputError as exc:
            self._unlock()
            raise self._error(exc.path, exc.reason) from None
        except BaseException:
            self._unlock()
            raise
        return self

    def _error(self, path, exc) -> OutputFolderError:
        reason = exc if isinstance(exc, str) else (getattr(exc, "strerror", None) or str(exc))
        return OutputFolderError(self.path, f"cannot write {path}: {reason}")

    def __exit__(self, *exc) -> None:
        self._unlock()

    def _lock(self) -> None:
        while True:
            try:
                if fcntl is None:
                    fd = os.open(self.lock_path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o644)
                else:
                    fd = os.open(self.lock_path, os.O_CREAT | os.O_RDWR, 0o644)
            except FileExistsError:
                raise FolderBusyError(self.path, self._holder()) from None
            except OSError as exc:
                raise self._error(self.lock_path, exc) from None
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    os.close(fd)
                    raise FolderBusyError(self.path, self._holder()) from None
                try:    # the lock file may have been removed by its holder in between: lock the new one
                    same = os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
            try:
                os.ftruncate(fd, 0)
                os.write(fd, f"pid {os.getpid()} on {os.uname().nodename if hasattr(os, 'uname') else '?'}\n"
                         .encode())
            except OSError as exc:
                os.close(fd)
                raise self._error(self.lock_path, exc) from None
            self._lock_fd = fd
            return

    def _holder(self) -> str:
        try:
            return self.lock_path.read_text().strip() or "unknown process"
        except OSError:
            return "unknown process"

    def _unlock(self) -> None:
        if self._lock_fd is None:
            return
        try:
            self.lock_path.unlink()
        except OSError:
            pass
        os.close(self._lock_fd)       # releases the flock
        self._lock_fd = None

    def _move_aside(self) -> None:
        found = [n for n in RESULT_FILES if (self.path / n).exists()]
        if not found:
            return
        status = "unknown"
        try:
            status = json.loads((self.path / SUMMARY).read_text()).get("status", "unknown")
        except (OSError, ValueError, AttributeError):
            pass
        previous = self.path / PREVIOUS
        replaced = previous.exists()
        try:
            if replaced:
                shutil.rmtree(previous) if previous.is_dir() else previous.unlink()
            previous.mkdir()
            for name in found:
                os.replace(self.path / name, previous / name)
        except OSError as exc:
            raise self._error(previous, exc) from None
        what = {"running": "status 'running': that run did not finish (killed?)",
                "unknown": "no readable summary.json"}.get(status, f"status {status!r}")
        self.notes.append(f"moved the {len(found)} result files of an earlier run ({what}) to {previous}/"
                          + (" (replacing the older one there)" if replaced else ""))

