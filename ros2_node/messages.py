"""The node's outgoing ROS messages, built from simulation arrays (SI, world frame ENU).

``StateMessages`` keeps one instance of each state message and updates it in place every tick
(rclpy serializes a message when it is published, so reuse is safe); that is about four times
cheaper than building new Pose/Point objects.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Vector3Stamped, WrenchStamped
from std_msgs.msg import ColorRGBA, Float64, Header
from visualization_msgs.msg import Marker, MarkerArray

from .kinematics import quats_along, ship_wrench


def stamp_of(seconds: float) -> Time:
    """builtin_interfaces/Time of a non-negative time in seconds (rounded to the nanosecond)."""
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _set_pose(pose: Pose, position, quat) -> None:
    p, o = pose.position, pose.orientation
    p.x, p.y, p.z = position
    o.w, o.x, o.y, o.z = quat


class StateMessages:
    """The messages of one published state.

    ``poses`` (PoseArray: tow point first, body last, x axis along the local tangent),
    ``tension`` (WrenchStamped in the ship frame), ``body`` and ``ship`` (PoseStamped),
    ``depth`` (Float64, m), ``depth_stamped`` (Vector3Stamped: depth in vector.z, m, positive down),
    ``body_tension`` (WrenchStamped in the world frame: the force of the cable on the body, N) and
    ``markers`` (MarkerArray: ns 'cable', id 0 LINE_STRIP, id 1 SPHERE at the body if body_size is given).
    """

    def __init__(self, world_frame: str, ship_frame: str, line_width: float, body_size: float | None):
        self.poses = PoseArray(header=Header(frame_id=world_frame))
        self.tension = WrenchStamped(header=Header(frame_id=ship_frame))
        self.body = PoseStamped(header=Header(frame_id=world_frame))
        self.ship = PoseStamped(header=Header(frame_id=world_frame))
        self.depth = Float64()
        self.depth_stamped = Vector3Stamped(header=Header(frame_id=world_frame))
        self.body_tension = WrenchStamped(header=Header(frame_id=world_frame))
        self._line = Marker(header=Header(frame_id=world_frame), ns="cable", id=0, type=Marker.LINE_STRIP,
                            action=Marker.ADD)
        self._line.pose.orientation.w = 1.0
        self._line.scale.x = float(line_width)
        self._line.color = ColorRGBA(r=1.0, g=0.8, b=0.1, a=1.0)
        self._body_marker = None
        markers = [self._line]
        if body_size is not None:
            self._body_marker = Marker(header=Header(frame_id=world_frame), ns="cable", id=1,
                                       type=Marker.SPHERE, action=Marker.ADD)
            self._body_marker.pose.orientation.w = 1.0
            self._body_marker.scale.x = self._body_marker.scale.y = self._body_marker.scale.z = float(body_size)
            self._body_marker.color = ColorRGBA(r=0.9, g=0.2, b=0.2, a=1.0)
            markers.append(self._body_marker)
        self.markers = MarkerArray(markers=markers)
        self._headers = [m.header for m in (self.poses, self.tension, self.body, self.ship, self.depth_stamped,
                                            self.body_tension, *markers)]
        self._pose_list: list[Pose] = []
        self._points: list[Point] = []

    def all(self) -> dict:
        """{name: message} of every state message (names as in node.py's publisher table)."""
        return {"poses": self.poses, "tension": self.tension, "body_pose": self.body,
                "body_depth": self.depth, "ship_pose": self.ship, "markers": self.markers,
                "body_depth_stamped": self.depth_stamped, "body_tension": self.body_tension}

    def update(self, stamp: float, positions: np.ndarray, tangents: np.ndarray, force_world,
               ship_position, ship_quat, tow_offset, tension_bottom: float = 0.0) -> None:
        """Fill every message for the state at ``stamp`` (s on the node clock).

        positions, tangents: (n, 3) nodes, top first (m; any length); force_world: force of the cable
        on the ship (N, world); ship_position (m), ship_quat (w, x, y, z): ship pose; tow_offset: tow
        point in the ship frame (m); tension_bottom: magnitude of the cable's force on the body (N),
        applied along the last tangent towards the top.
        """
        t = stamp_of(stamp)
        for header in self._headers:
            header.stamp = t
        n = len(positions)
        if len(self._pose_list) != n:
            self._pose_list = [Pose() for _ in range(n)]
            self._points = [Point() for _ in range(n)]
        xyz, quats = positions.tolist(), quats_along(tangents).tolist()
        for pose, point, p, q in zip(self._pose_list, self._points, xyz, quats):
            _set_pose(pose, p, q)
            point.x, point.y, point.z = p
        self.poses.poses = self._pose_list
        self._line.points = self._points
        _set_pose(self.body.pose, xyz[-1], quats[-1])
        if self._body_marker is not None:
            p = self._body_marker.pose.position
            p.x, p.y, p.z = xyz[-1]
        self.depth.data = self.depth_stamped.vector.z = -xyz[-1][2]
        last = np.asarray(tangents[-1], dtype=float)
        pull = -float(tension_bottom) * last / max(float(np.linalg.norm(last)), 1e-300)
        f = self.body_tension.wrench.force
        f.x, f.y, f.z = pull.tolist()
        _set_pose(self.ship.pose, np.asarray(ship_position, float).tolist(), np.asarray(ship_quat, float).tolist())
        force, torque = ship_wrench(force_world, ship_quat, tow_offset)
        w = self.tension.wrench
        w.force.x, w.force.y, w.force.z = force.tolist()
        w.torque.x, w.torque.y, w.torque.z = torque.tolist()


def diagnostic_status(name: str, hardware_id: str, level: bytes, message: str,
                      values: dict) -> DiagnosticStatus:
    """DiagnosticStatus (level DiagnosticStatus.OK/WARN/ERROR) with values as text (floats to 6 digits)."""
    def text(v):
        return f"{v:.6g}" if isinstance(v, float) else str(v)
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message,
                            values=[KeyValue(key=k, value=text(v)) for k, v in values.items()])
