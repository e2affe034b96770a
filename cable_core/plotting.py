"""Plots of simulation results (the paper's Figs. 5-7), from plain arrays, written as PNG files.

Only this module (and the CLI, lazily) imports matplotlib; the solver modules never do.
Depth is drawn positive down (y axis = depth = -z, increasing downwards).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402


def pick_indices(n: int, max_count: int) -> list[int]:
    """At most ``max_count`` indices spread evenly over ``range(n)``, always including the first and last."""
    if n <= max_count:
        return list(range(n))
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, max_count)})


def save(fig, path) -> Path:
    """Write ``fig`` as PNG atomically (temporary file, then rename; results.write_atomic) and close it."""
    from cable_core.results import write_atomic
    path = Path(path)
    try:
        write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=120))
    finally:
        plt.close(fig)
    return path


def plain_ticks(ax) -> None:
    """Tick labels as plain numbers: no offset ("+1.6e3") and no scientific multiplier on the axes."""
    for axis in (ax.xaxis, ax.yaxis):
        formatter = axis.get_major_formatter()
        if isinstance(formatter, matplotlib.ticker.ScalarFormatter):
            formatter.set_useOffset(False)
            formatter.set_scientific(False)


def plot_shapes(snapshot_times: Sequence[float], snapshots: Sequence[np.ndarray], path,
                max_curves: int = 8, relative_to_top: bool = True, title: str | None = None,
                seabed_depth: float | Callable[[np.ndarray, float], np.ndarray] | None = None,
                seabed_label: str = "seabed") -> Path:
    """Cable shapes in the x-depth plane at several times (paper Fig. 5), on equal axes.

    ``snapshots[i]`` is an (n_i, 3) array of node positions (m, world frame, node 0 = top) at
    ``snapshot_times[i]`` (s); node counts may differ between snapshots (payout). With
    ``relative_to_top`` the horizontal axis is x minus the top node's x at that time, so that shapes
    behind a moving ship overlay; use world x (False) when an end is anchored, so the anchor stays in
    one place. ``seabed_depth`` draws the seabed: a depth (m, positive down) or, for a sloped one, its
    depth (m) as a function of world x, y (m; scenario.Seabed.depth_at), under the last drawn shape when
    x is relative to the top; the surface (depth 0) is drawn
    when the cable comes within a quarter of its depth span of it. At most ``max_curves`` snapshots are
    drawn, evenly spread. Returns the written path.
    """
    fig, ax = plt.subplots(figsize=(8, 5.5))
    chosen = pick_indices(len(snapshots), max_curves)
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(chosen), 1)))
    depths = []
    for colour, i in zip(colours, chosen):
        pos = np.asarray(snapshots[i], dtype=float)
        x = pos[:, 0] - (pos[0, 0] if relative_to_top else 0.0)
        ax.plot(x, -pos[:, 2], "-", color=colour, lw=1.5, label=f"t = {snapshot_times[i]:.4g} s")
        ax.plot(x[-1], -pos[-1, 2], "o", color=colour, ms=5)
        depths.append(-pos[:, 2])
    if depths:
        d = np.concatenate(depths)
        span = max(float(d.max() - d.min()), 1e-9)
        if d.min() <= 0.25 * span:
            ax.axhline(0.0, color="tab:blue", lw=0.8, ls="--", label="surface")
    if seabed_depth is not None and chosen:
        if not callable(seabed_depth):
            ax.axhline(float(seabed_depth), color="saddlebrown", lw=1.5, label=seabed_label)
        else:
            last = np.asarray(snapshots[chosen[-1]], dtype=float)
            shift = last[0, 0] if relative_to_top else 0.0
            lo, hi = ax.get_xlim()
            xs = np.linspace(lo, hi, 50)
            ax.plot(xs, seabed_depth(xs + shift, float(last[:, 1].mean())), color="saddlebrown",
                    lw=1.5, label=seabed_label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    plain_ticks(ax)
    ax.set_xlabel("x − x_top [m]" if relative_to_top else "x [m]")
    ax.set_ylabel("depth (−z) [m]")
    ax.set_title(title or ("Cable shape (top end at x = 0; dot = bottom end)" if relative_to_top
                           else "Cable shape (dot = bottom end)"))
    ax.grid(True, alpha=0.3)
    if chosen:
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return save(fig, path)


def plot_timeseries(time: Sequence[float], values: Sequence[float], ylabel: str, path,
                    title: str | None = None, invert_y: bool = False, min_span: float = 1e-3,
                    reference: Sequence[float] | None = None, reference_label: str = "") -> Path:
    """One output against time (paper Figs. 6 and 7); ``ylabel`` should carry the unit, e.g.
    ``"top tension [N]"``. ``invert_y`` draws larger values lower (for depths). Tick labels are plain
    numbers (no offset notation), and the value axis spans at least ``min_span`` times the largest
    magnitude, so that a ripple of 1e-8 of the value is drawn as the flat line it is. ``reference`` is
    a second curve over the same times (e.g. the seabed depth under the body). Returns the path."""
    t = np.asarray(time, dtype=float)
    v = np.asarray(values, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(t, v, "-", lw=1.3)
    if reference is not None:
        ref = np.asarray(reference, dtype=float)
        ax.plot(t, ref, "-", color="saddlebrown", lw=1.3, label=reference_label)
        ax.legend(fontsize=8, loc="best")
        v = np.concatenate([v, ref])
    finite = v[np.isfinite(v)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        need = min_span * max(abs(lo), abs(hi))
        if hi - lo < need:
            mid = 0.5 * (lo + hi)
            ax.set_ylim(mid - 0.5 * need, mid + 0.5 * need)
    if invert_y:
        ax.invert_yaxis()
    plain_ticks(ax)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return save(fig, path)


def plot_envelope(x: Sequence[float], line: Sequence[float], depth: Sequence[float], tension: Sequence[float],
                  path, slack: Sequence[bool] | None = None, overload_limit: float | None = None,
                  x_label: str = "tow speed [m/s]", line_label: str = "cable length [m]",
                  depth_label: str = "body depth [m]", tension_label: str = "top tension [N]",
                  title: str | None = None) -> Path:
    """Operating envelope of a sweep: body depth (top panel, positive down) and top tension (bottom
    panel) against ``x`` (e.g. tow speed), one line per value of ``line`` (e.g. cable length, the
    scope). Cases with ``slack`` true are ringed in red (a slack cable there); ``overload_limit`` (N)
    draws the limit and shades the tension panel above it, and rings the cases above it. Failed cases
    (NaN) leave gaps. All arrays have one entry per case. Returns the written path."""
    x, line = np.asarray(x, dtype=float), np.asarray(line, dtype=float)
    depth, tension = np.asarray(depth, dtype=float), np.asarray(tension, dtype=float)
    slack = np.zeros(x.shape, bool) if slack is None else np.asarray(slack, dtype=bool)
    fig, (ax_d, ax_t) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    values = np.unique(line[np.isfinite(line)])
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(values), 1)))
    for colour, value in zip(colours, values):
        pick = np.flatnonzero(line == value)
        pick = pick[np.argsort(x[pick], kind="stable")]
        name, _, unit = line_label.partition(" [")
        label = f"{name} = {value:g} {unit.rstrip(']').strip('-')}".strip()
        ax_d.plot(x[pick], depth[pick], "o-", color=colour, ms=3, lw=1.3, label=label)
        ax_t.plot(x[pick], tension[pick], "o-", color=colour, ms=3, lw=1.3)
    marks = [(slack, "red", "slack")]
    if overload_limit is not None:
        with np.errstate(invalid="ignore"):
            marks.append((tension > overload_limit, "black", f"over {overload_limit:g} N"))
        ax_t.axhline(overload_limit, color="black", ls="--", lw=1.0)
        top = max(float(np.nanmax(tension, initial=overload_limit)) * 1.05, overload_limit * 1.05)
        ax_t.axhspan(overload_limit, top, color="red", alpha=0.08, lw=0)
    for mask, colour, label in marks:
        if mask.any():
            for ax, y in ((ax_d, depth), (ax_t, tension)):
                ax.plot(x[mask], y[mask], "o", ms=9, mfc="none", mec=colour, mew=1.5,
                        label=label if ax is ax_t else None)
    ax_d.invert_yaxis()
    ax_d.set_ylabel(depth_label)
    ax_t.set_ylabel(tension_label)
    ax_t.set_xlabel(x_label)
    for ax in (ax_d, ax_t):
        plain_ticks(ax)
        ax.grid(True, alpha=0.3)
    ax_d.legend(fontsize=8, loc="best")
    if ax_t.get_legend_handles_labels()[0]:
        ax_t.legend(fontsize=8, loc="best")
    if title:
        ax_d.set_title(title)
    fig.tight_layout()
    return save(fig, path)
