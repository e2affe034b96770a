"""Console script ``cable-ros``: the ``cable_sim`` node (ros2_node.sim_node) until SIGINT or SIGTERM.

Run: ``cable-ros --ros-args --params-file FILE -r __ns:=/tow`` (see docs/ros2.md). This module imports
only the standard library at the top so that it can take over SIGINT and SIGTERM before the slow
imports (rclpy, numba) and the node's start-up (it prints ``cable-ros: starting`` once they are in place): a signal at any
moment after that gives exit code 0 and one line ``cable-ros: stopped by SIGxxx``. Bad parameters or a bad scenario: exit code 2, one line.
"""

from __future__ import annotations

import signal
import sys


class _Stopped(BaseException):
    """Raised by the signal handler while the node is starting up."""


class _Signals:
    """SIGINT/SIGTERM: during start-up raise _Stopped; while spinning only record the signal (the spin
    loop wakes at least every 0.25 s, on the node's steady graph-check timer, and ends); a second
    signal while stopping is ignored."""

    def __init__(self):
        self.received = None
        self.spinning = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        first = self.received is None
        self.received = signal.Signals(signum).name
        if first and not self.spinning:
            raise _Stopped()


def __getattr__(name):
    """``ros2_node.node.CableNode`` / ``build_scenario`` still work (imported on first use)."""
    if name in ("CableNode", "build_scenario", "NODE_NAME"):
        from . import sim_node
        return getattr(sim_node, name)
    raise AttributeError(name)


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM (exit 0); 2 on bad parameters or a bad scenario."""
    signals = _Signals()
    print("cable-ros: starting", file=sys.stderr, flush=True)
    node = None
    rclpy = None
    try:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        import cable_core

        from .config import ConfigError
        from .sim_node import CableNode
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = CableNode()
        except (ConfigError, cable_core.CableSimError) as err:
            print(f"cable-ros: {err}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        signals.spinning = True
        while signals.received is None:   # no time-out: spin_once would make a timer for it every call
            executor.spin_once()
    except _Stopped:
        pass
    finally:
        signals.spinning = True          # no more raising, whatever happens while cleaning up
        if node is not None:
            node.destroy_node()
        if rclpy is not None:
            rclpy.try_shutdown()
    if signals.received is not None:
        print(f"cable-ros: stopped by {signals.received}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
