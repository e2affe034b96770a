"""Checks of the run-time arguments of `Simulation` (set_inputs, step, run, set_state) and the CLI's
--duration, against the ranges of the scenario schema (`scenario.input_limits()`).

Every check raises `InputError` naming the field and the allowed range before anything is changed,
so that a refused call leaves the object as it was. Saved states (`Simulation.get_state`) carry a
format tag, a version and the fingerprint of the scenario they belong to; `decode_state` checks all
of it, and the shapes, without ever unpickling.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
import numbers

import numpy as np

from .errors import InputError
from .integrators import MATRIX_KEYS, MAX_REUSE_WAIT
from .scenario import input_limits

STATE_FORMAT = "cable-sim-state"
STATE_VERSION = 3          # 2: the winch drive and the input slopes; 3: the step-size controller's next step
# scenario keys that change what is recorded or for how long, not the state's future: a state saved
# during a 700 s run may be restored into a 20 s run of the same scenario; and reuse_newton_matrix,
# which only changes how Newton solves the same equations (within its tolerance): states saved with
# and without it restore into either (a kept matrix travels as optional entries, MATRIX_KEYS, ignored
# where none is kept), and states saved before the key existed keep their fingerprint
_NOT_IN_FINGERPRINT = {"name", "description", "solver.duration", "solver.output_interval",
                       "solver.snapshot_interval", "solver.reuse_newton_matrix"}
_LIMITS = input_limits()


def range_text(limit: dict) -> str:
    """``[-20, 20] m/s`` / ``(0, 1e+07] s`` for one entry of input_limits()."""
    lo_b = "(" if limit["lo_open"] else "["
    hi_b = ")" if limit["hi_open"] else "]"
    return f"{lo_b}{limit['lo']:g}, {limit['hi']:g}{hi_b} {limit['unit']}"


def show(value) -> str:
    """A short one-line text of a value for an error message."""
    if isinstance(value, np.ndarray) and value.ndim > 0:
        text = f"array of shape {value.shape}: " + np.array2string(value.ravel()[:6], separator=", ")
    else:
        text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= 80 else text[:77] + "..."


def _is_number(v) -> bool:
    return isinstance(v, (numbers.Real, np.number)) and not isinstance(v, (bool, np.bool_))


def _in_range(v: float, limit: dict) -> bool:
    lo, hi = limit["lo"], limit["hi"]
    return (lo < v if limit["lo_open"] else lo <= v) and (v < hi if limit["hi_open"] else v <= hi)


def _fast_bounds(limit: dict) -> tuple[float, float]:
    """(lo, hi) of a closed range with finite ends, in which a float needs no other check (NaN and
    +-inf fail the comparisons lo <= v <= hi); (inf, -inf), which holds nothing, for any other range."""
    lo, hi = float(limit["lo"]), float(limit["hi"])
    closed = not (limit["lo_open"] or limit["hi_open"]) and math.isfinite(lo) and math.isfinite(hi)
    return (lo, hi) if closed else (math.inf, -math.inf)


# the set_inputs fields' bounds for the fast acceptance of plain floats (the common case of a coupled run,
# checked at every step): a value these accept is one the full check (number, _vector) accepts, to the bit
_FAST = {name: _fast_bounds(limit) for name, limit in _LIMITS.items()}


def number(field: str, value, limit: dict, what: str = "a number") -> float:
    """``value`` as a float after checking type, finiteness and range; InputError names ``field``."""
    def refuse(got: str):               # (the message is built only on a failure)
        return InputError(field, f"must be {what} in {range_text(limit)}, got {got}")
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if not _is_number(value):
        raise refuse(f"{show(value)} ({type(value).__name__})")
    try:
        v = float(value)
    except (OverflowError, ValueError):
        raise refuse(show(value)) from None
    if not math.isfinite(v) or not _in_range(v, limit):
        raise refuse(show(value))
    return v


def _input_number(field: str, value) -> float:
    """number(field, value, input_limits()[field]): a float or int inside the closed range at once."""
    lo, hi = _FAST[field]
    kind = type(value)
    if (kind is float or kind is int) and lo <= value <= hi:
        return float(value)
    return number(field, value, _LIMITS[field])


def duration(field: str, value) -> float:
    """A run length or step (s): positive, finite, at most the schema's solver.duration maximum."""
    return number(field, value, _LIMITS["duration"], "a number of seconds")


def vector(field: str, value, names: str = "(vx, vy, vz)") -> np.ndarray:
    """A world-frame vector input (3 numbers) of ``field``, each component in its input_limits() range:
    a new float array (3,). Three floats (a tuple or list) or a float array (3,) inside a closed range
    are taken at once; anything else goes through the full check (_vector)."""
    lo, hi = _FAST[field]
    kind = type(value)
    if kind is tuple or kind is list:
        if len(value) == 3:
            x, y, z = value
            if type(x) is float and type(y) is float and type(z) is float and lo <= x <= hi and lo <= y <= hi \
                    and lo <= z <= hi:
                return np.array(value)
    elif kind is np.ndarray and value.shape == (3,) and value.dtype.char in "fd":
        x, y, z = value.tolist()        # (Python floats, exact)
        if lo <= x <= hi and lo <= y <= hi and lo <= z <= hi:
            return np.array((x, y, z))
    return _vector(field, value, names)


def _vector(field: str, value, names: str) -> np.ndarray:
    """vector()'s full check: any sequence or array of 3 numbers (numbers.Real or numpy numbers, not
    bool); InputError naming ``field``, the expected form and the range, built only on a failure."""
    limit = _LIMITS[field]

    def refuse(got: str):               # (the message is built only on a failure)
        return InputError(field, f"must be 3 numbers {names}, each in {range_text(limit)}, got {got}")
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__"):
        raise refuse(f"{show(value)} ({type(value).__name__})")
    items = list(np.asarray(value, dtype=object).ravel()) if isinstance(value, np.ndarray) else list(value)
    if (isinstance(value, np.ndarray) and value.shape != (3,)) or len(items) != 3:
        shape = value.shape if isinstance(value, np.ndarray) else len(items)
        raise refuse(f"{shape} values: {show(value)}")
    out = np.empty(3)
    for i, c in enumerate(items):
        if not _is_number(c):
            raise refuse(f"component {i} = {show(c)} ({type(c).__name__})")
        out[i] = float(c)
        if not math.isfinite(out[i]) or not _in_range(out[i], limit):
            raise refuse(f"component {i} = {show(c)}")
    return out


def ship_velocity(value) -> np.ndarray:
    """The top end's world velocity (vx, vy, vz) in m/s, each component in the schema's range."""
    return vector("ship_velocity", value)


def ship_velocity_derivative(value) -> np.ndarray:
    """The slope (ax, ay, az) in m/s^2 of a linearly changing ship velocity input."""
    return vector("ship_velocity_derivative", value, "(ax, ay, az)")


def payout_rate(value) -> float:
    """The payout rate in m/s (positive = paid out) in the schema's range."""
    return _input_number("payout_rate", value)


def payout_rate_derivative(value) -> float:
    """The slope in m/s^2 of a linearly changing payout rate input."""
    return _input_number("payout_rate_derivative", value)


def ramp_end(field: str, value, input_name: str, seconds: float) -> None:
    """InputError naming ``field`` if the input ``input_name``, ramping at the slope ``field``, would
    be ``value`` (a number or 3 numbers) in ``seconds`` s, outside its input_limits() range."""
    limit = _LIMITS[input_name]
    if not all(_in_range(float(c), limit) for c in np.atleast_1d(value)):
        raise InputError(field, f"takes {input_name} to {show(value)} within the next {seconds:g} s, outside "
                         f"{range_text(limit)}; set the inputs again before then")


# ---------------------------------------------------------------------------------------- saved states

def scenario_fingerprint(sc) -> str:
    """Short hash of everything in the scenario that determines a state's future (not its name,
    description, run length or output intervals)."""
    data = sc.to_dict()
    for key in _NOT_IN_FINGERPRINT:
        table, _, name = key.partition(".")
        if name:
            data.get(table, {}).pop(name, None)
        else:
            data.pop(table, None)
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def encode_state(arrays: dict, sc) -> bytes:
    """The bytes of Simulation.get_state: the checkpoint's arrays plus format, version, fingerprint."""
    buf = io.BytesIO()
    np.savez(buf, **arrays, format=np.array(STATE_FORMAT), version=np.array(STATE_VERSION),
             fingerprint=np.array(scenario_fingerprint(sc)))
    return buf.getvalue()


def _bad(message: str) -> InputError:
    return InputError("state", message)


def decode_state(blob, sim) -> dict:
    """The checkpoint dict in ``blob`` after checking that it is a cable-sim state of this version, of
    ``sim``'s scenario, with consistent shapes and finite values; InputError("state", ...) otherwise.
    Never unpickles; reads nothing into ``sim``."""
    if not isinstance(blob, (bytes, bytearray, memoryview)):
        raise _bad(f"must be the bytes of Simulation.get_state(), got {type(blob).__name__}")
    try:
        with np.load(io.BytesIO(bytes(blob)), allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as exc:   # numpy raises many kinds on foreign bytes (ValueError, EOFError, BadZipFile ...)
        raise _bad(f"not a cable-sim state (not a numpy .npz archive without objects: {type(exc).__name__})") \
            from None

    def text(key):
        a = d.get(key)
        return str(a[()]) if isinstance(a, np.ndarray) and a.shape == () and a.dtype.kind == "U" else None

    if text("format") != STATE_FORMAT:
        raise _bad(f"not a cable-sim state (format tag {text('format')!r}, expected {STATE_FORMAT!r})")
    version = d.get("version")
    if version is None or version.shape != () or version.dtype.kind not in "iu" or int(version) != STATE_VERSION:
        raise _bad(f"state version {show(version)} is not supported (this build reads version {STATE_VERSION})")
    expected = scenario_fingerprint(sim.scenario)
    if text("fingerprint") != expected:
        raise _bad(f"saved from another scenario (fingerprint {text('fingerprint')!r}, this simulation's "
                   f"is {expected!r}); a state can only be restored into a Simulation of the same scenario")

    def array(key, shape):
        a = d.get(key)
        if a is None:
            raise _bad(f"entry {key!r} missing")
        if a.dtype.kind not in "fiu" or a.shape != shape or not np.all(np.isfinite(a)):
            raise _bad(f"entry {key!r} must be finite numbers of shape {shape}, got {a.dtype} {a.shape}")
        return a.astype(float)

    L = d.get("L")
    if L is None or L.ndim != 1 or len(L) < 1:
        raise _bad("entry 'L' (element lengths) missing or not a list of lengths")
    n_nodes = len(L) + 1
    out = {k: v for k, v in d.items() if k not in ("format", "version", "fingerprint")}
    for key in ("q", "v", "acc", "a"):
        q = d.get(key)
        if q is not None and q.ndim == 2 and q.shape[0] != n_nodes:
            raise _bad(f"entry {key!r} has {q.shape[0]} nodes but the state's {len(L)} element lengths need "
                       f"{n_nodes}")
        out[key] = array(key, (n_nodes, 3))
    out["L"] = array("L", (n_nodes - 1,))
    if not np.all(out["L"] > 0):
        raise _bad("entry 'L': element lengths must be positive")
    out["time"] = array("time", ())
    out["steps"] = array("steps", ()).astype(np.int64)
    out["next_step"] = array("next_step", ())
    if not out["next_step"] > 0.0:
        raise _bad("entry 'next_step' (s) must be positive")
    pc = d.get("payout_command")
    if pc is None or pc.shape != () or pc.dtype.kind != "f":
        raise _bad("entry 'payout_command' missing or not a number")
    for key in ("payout_slope", "payout_command_time", "payout_actual", "length_rate"):
        out[key] = array(key, ())
    ends = sim.ends                     # the end motions' state keys and shapes: ends.EndMotions.STATE
    for name in ("top", "bottom"):
        keys = ends.state_keys(name)
        if getattr(ends, name) is None:
            if any(key in d for key, _ in keys):
                raise _bad(f"has a moving {name} end, this simulation's {name} end does not move")
            continue
        for key, attribute in keys:
            shape = ends.STATE[attribute]
            if attribute in ends.UNSET:     # NaN while no input is set: kept as it is
                a = d.get(key)
                if a is None or a.shape != shape or a.dtype.kind != "f":
                    raise _bad(f"entry {key!r} missing or not {shape[0]} numbers")
            else:
                out[key] = array(key, shape)
    for key in MATRIX_KEYS:
        out.pop(key, None)
    out.update(_kept_matrix(d, sim, n_nodes))
    return out


def _kept_matrix(d: dict, sim, n_nodes: int) -> dict:
    """The kept Newton matrix entries of a state for ``sim``: none (Simulation.rollback then starts
    without a kept matrix) unless sim keeps one (solver.reuse_newton_matrix) and the state has them;
    the back-off entries then, checked, and the factors if they are for sim's path and node count,
    checked: finite factors of the band's shape, pivots and extents inside the band (a
    back-substitution must stay inside the arrays); InputError otherwise."""
    if not sim.integrator.saved() or any(key not in d for key in MATRIX_KEYS):
        return {}
    h = d["newton_h"]
    if h.shape != () or h.dtype.kind != "f" or not (math.isfinite(float(h)) and float(h) >= 0.0):
        raise _bad("entry 'newton_h' (s) must be a number >= 0")
    out = {}
    for key, lo in (("newton_wait", 0), ("newton_next_wait", 1)):
        a = d[key]
        if a.shape != () or a.dtype.kind not in "iu" or not lo <= int(a) <= MAX_REUSE_WAIT:
            raise _bad(f"entry {key!r} must be an integer in [{lo}, {MAX_REUSE_WAIT}]")
        out[key] = a                # (the back-off, kept with or without a matrix)
    ab, ipiv, lower, top = (d[k] for k in MATRIX_KEYS[1:5])
    compiled = sim.model.evaluation == "numba"
    if float(h) == 0.0 or n_nodes != sim.model.n_nodes or lower.size != (ipiv.size if compiled else 0):
        return out                  # no matrix, another mesh or the other path's factors: a fresh matrix
    pattern = sim.model.band_pattern(sim.model.prescribed_nodes())
    kl, ku, nb = pattern.kl, pattern.ku, 9 * n_nodes
    width = 2 * kl + ku + 1
    if ab.dtype.kind != "f" or ab.shape != ((nb, width) if compiled else (width, nb)) or not np.all(np.isfinite(ab)):
        raise _bad(f"entry 'newton_ab' must be finite numbers of the Newton matrix's band shape, got {ab.dtype} "
                   f"{ab.shape}")
    j = np.arange(nb)
    for key, a in (("newton_ipiv", ipiv), ("newton_lower", lower), ("newton_top", top)):
        if a.dtype.kind not in "iu" or a.shape != ((nb,) if compiled or key == "newton_ipiv" else (0,)):
            raise _bad(f"entry {key!r} must be integers of shape ({nb},), got {a.dtype} {a.shape}")
    inside = np.all((ipiv >= j) & (ipiv <= np.minimum(j + kl, nb - 1)))     # (0-based, scipy's too)
    if compiled:
        inside = inside and np.all((lower >= 0) & (lower <= kl) & (j + lower < nb) & (top >= 0) & (top <= j)
                                   & (j - top <= kl + ku))
    if not inside:
        raise _bad("entries 'newton_ipiv', 'newton_lower', 'newton_top': pivots or extents outside the band")
    out.update(newton_h=h, newton_ab=ab, newton_ipiv=ipiv, newton_lower=lower, newton_top=top)
    return out
