"""Parameters of the ROS 2 cable node: their table, defaults, and validation (no ROS needed here).

Every parameter is read-only after start-up. Numbers accept integers where a double is expected
(so ``-p publish_rate:=50`` works); anything else of the wrong type or out of range raises
``ConfigError`` naming the parameter and what it allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper_release_1p543.toml"
TIMEOUT_ACTIONS = ("stop", "hold")
CMD_VEL_TYPES = ("auto", "Twist", "TwistStamped")


class ConfigError(ValueError):
    """A node parameter has the wrong type or is out of range; ``name`` is the parameter."""

    def __init__(self, name: str, message: str):
        self.name = name
        super().__init__(f"parameter '{name}': {message}")


@dataclass(frozen=True)
class Spec:
    """One parameter: default, kind ('float', 'str', 'vec3', 'strlist'), range (lo, hi) and doc."""
    name: str
    default: object
    kind: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False


SPECS = (
    Spec("scenario", "", "str",
         "scenario TOML file; '' = scenarios/paper_release_1p543.toml of this project"),
    Spec("scenario_overrides", [], "strlist",
         "scenario overrides 'dotted.key=value', e.g. ['cable.elements=10']"),
    Spec("physics_dt", 0.02, "float",
         "fixed physics sub-step (s), replaces the scenario's solver.dt; 0 = keep solver.dt", 0.0, 1.0),
    Spec("publish_rate", 50.0, "float", "control/publish rate (Hz)", 0.0, 1000.0, lo_open=True),
    Spec("world_frame", "world", "str", "frame_id of world-frame messages (ENU, z up)"),
    Spec("ship_frame", "base_link", "str", "frame_id of the ship body frame (x forward, y left, z up)"),
    Spec("tow_point_offset", [0.0, 0.0, 0.0], "vec3",
         "tow point in the ship frame (m); the cable's top end is attached there", -1000.0, 1000.0),
    Spec("initial_ship_pose", [0.0, 0.0, 0.0], "vec3",
         "initial ship pose [x (m), y (m), yaw (rad)] in the world frame, ship at z = 0", -1e7, 1e7),
    Spec("command_timeout", 0.5, "float",
         "a command (cmd_vel, payout, odom) older than this is stale (s, steady clock)",
         0.0, 3600.0, lo_open=True),
    Spec("odom_correction_time", 0.5, "float",
         "time constant (s) over which the ship pose converges to ship/odom (no jumps)",
         0.0, 60.0, lo_open=True),
    Spec("timeout_action", "stop", "str",
         "on stale commands: 'stop' (decelerate the ship to rest, zero payout) or 'hold' (keep the last command)"),
    Spec("timeout_decel", 0.1, "float",
         "deceleration (m/s^2) of the ship's speed after a command time-out under 'stop'",
         0.0, 20.0, lo_open=True),
    Spec("timeout_yaw_decel", 0.01, "float",
         "deceleration (rad/s^2) of the ship's yaw rate after a command time-out under 'stop'",
         0.0, 10.0, lo_open=True),
    Spec("cmd_vel_type", "auto", "str",
         "message type of ship/cmd_vel: 'Twist', 'TwistStamped', or 'auto' (follow the publishers)"),
    Spec("catchup_step", 0.1, "float",
         "longest physics step (s) used to catch up when more than two periods behind (ramped by x2); "
         "0 = drop the backlog beyond max_lag instead", 0.0, 1.0),
    Spec("max_speed", 10.0, "float",
         "ship speed limit (m/s); faster commands are rejected", 0.0, 50.0, lo_open=True),
    Spec("max_yaw_rate", 1.0, "float",
         "yaw-rate limit (rad/s); faster commands are rejected", 0.0, 10.0, lo_open=True),
    Spec("max_payout_rate", 5.0, "float",
         "|payout rate| limit (m/s); larger commands are rejected", 0.0, 20.0, lo_open=True),
    Spec("max_lag", 1.0, "float",
         "simulation backlog (s) beyond which the backlog is dropped and reported", 0.0, 60.0,
         lo_open=True),
    Spec("marker_line_width", 0.1, "float", "RViz line-strip width of the cable (m)",
         0.0, 100.0, lo_open=True),
    Spec("body_marker_size", 1.0, "float", "RViz sphere diameter of the towed body (m)",
         0.0, 100.0, lo_open=True),
)


@dataclass(frozen=True)
class Config:
    """Validated node parameters (SI units; see SPECS for the meaning of each)."""
    scenario: str
    scenario_overrides: tuple
    physics_dt: float
    publish_rate: float
    world_frame: str
    ship_frame: str
    tow_point_offset: tuple
    initial_ship_pose: tuple
    command_timeout: float
    odom_correction_time: float
    timeout_action: str
    timeout_decel: float
    timeout_yaw_decel: float
    cmd_vel_type: str
    catchup_step: float
    max_speed: float
    max_yaw_rate: float
    max_payout_rate: float
    max_lag: float
    marker_line_width: float
    body_marker_size: float


def _number(spec: Spec, value, label: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(spec.name, f"{label} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(spec.name, f"{label} must be finite, got {value}")
    lo_bad = value <= spec.lo if spec.lo_open else value < spec.lo
    if lo_bad or value > spec.hi:
        bracket = "(" if spec.lo_open else "["
        raise ConfigError(spec.name, f"{label} must be in {bracket}{spec.lo:g}, {spec.hi:g}], got {value:g}")
    return value


def _check(spec: Spec, value):
    if value is None:
        value = spec.default
    if spec.kind == "float":
        return _number(spec, value, "value")
    if spec.kind == "vec3":
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise ConfigError(spec.name, f"must be a list of 3 numbers, got {value!r}")
        return tuple(_number(spec, v, f"element {i}") for i, v in enumerate(value))
    if spec.kind == "strlist":
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(spec.name, f"must be a list of strings, got {value!r}")
        return tuple(value)
    if not isinstance(value, str):
        raise ConfigError(spec.name, f"must be a string, got {value!r}")
    return value


def validate(values: dict) -> Config:
    """Build a Config from {name: value}; missing or None values take the default."""
    unknown = set(values) - {s.name for s in SPECS}
    if unknown:
        raise ConfigError(sorted(unknown)[0], f"unknown; allowed: {', '.join(s.name for s in SPECS)}")
    checked = {s.name: _check(s, values.get(s.name)) for s in SPECS}
    if checked["timeout_action"] not in TIMEOUT_ACTIONS:
        raise ConfigError("timeout_action",
                          f"must be one of {', '.join(TIMEOUT_ACTIONS)}, got {checked['timeout_action']!r}")
    if checked["cmd_vel_type"] not in CMD_VEL_TYPES:
        raise ConfigError("cmd_vel_type",
                          f"must be one of {', '.join(CMD_VEL_TYPES)}, got {checked['cmd_vel_type']!r}")
    for name in ("world_frame", "ship_frame"):
        if not checked[name].strip():
            raise ConfigError(name, "must be a non-empty frame name")
    path = Path(checked["scenario"]) if checked["scenario"] else DEFAULT_SCENARIO
    if not path.is_file():
        raise ConfigError("scenario", f"no such file: {path}")
    checked["scenario"] = str(path)
    return Config(**checked)
