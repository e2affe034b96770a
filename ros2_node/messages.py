"""Construction of the node's outgoing ROS messages from simulation arrays (SI, world frame ENU)."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, WrenchStamped
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .kinematics import quats_along


def stamp_of(seconds: float) -> Time:
    """builtin_interfaces/Time of a non-negative time in seconds (rounded to the nanosecond)."""
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _pose(position, quat) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    pose.orientation.w, pose.orientation.x, pose.orientation.y, pose.orientation.z = (float(v) for v in quat)
    return pose


def pose_array(header: Header, positions: np.ndarray, tangents: np.ndarray) -> PoseArray:
    """Node poses, top (tow point) first; orientation turns the x axis onto the local tangent."""
    quats = quats_along(tangents)
    return PoseArray(header=header, poses=[_pose(p, q) for p, q in zip(positions, quats)])


def pose_stamped(header: Header, position, quat) -> PoseStamped:
    """PoseStamped of one position (m) and (w, x, y, z) quaternion."""
    return PoseStamped(header=header, pose=_pose(position, quat))


def body_pose(header: Header, positions: np.ndarray, tangents: np.ndarray) -> PoseStamped:
    """Pose of the bottom end (towed body), x axis along the cable's last tangent."""
    return pose_stamped(header, positions[-1], quats_along(tangents[-1:])[0])


def tension_wrench(header: Header, force_world, rotation: np.ndarray, offset) -> WrenchStamped:
    """Force of the cable on the ship (N) in the ship frame, torque (N m) about the ship-frame origin.

    ``rotation`` is the ship-to-world matrix, ``offset`` the tow point in the ship frame (m).
    """
    f_ship = rotation.T @ np.asarray(force_world, dtype=float)
    torque = np.cross(np.asarray(offset, dtype=float), f_ship)
    msg = WrenchStamped(header=header)
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (float(v) for v in f_ship)
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (float(v) for v in torque)
    return msg


def markers(header: Header, positions: np.ndarray, line_width: float,
            body_size: float | None) -> MarkerArray:
    """RViz line strip of the cable (ns 'cable', id 0) and, if body_size is set, a body sphere (id 1)."""
    line = Marker(header=header, ns="cable", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
    line.pose.orientation.w = 1.0
    line.scale.x = float(line_width)
    line.color = ColorRGBA(r=1.0, g=0.8, b=0.1, a=1.0)
    line.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in positions]
    out = [line]
    if body_size is not None:
        body = Marker(header=header, ns="cable", id=1, type=Marker.SPHERE, action=Marker.ADD)
        body.pose = _pose(positions[-1], (1.0, 0.0, 0.0, 0.0))
        body.scale.x = body.scale.y = body.scale.z = float(body_size)
        body.color = ColorRGBA(r=0.9, g=0.2, b=0.2, a=1.0)
        out.append(body)
    return MarkerArray(markers=out)


def diagnostic_status(name: str, hardware_id: str, level: bytes, message: str,
                      values: dict) -> DiagnosticStatus:
    """DiagnosticStatus (level DiagnosticStatus.OK/WARN/ERROR) with values as text (floats to 6 digits)."""
    def text(v):
        return f"{v:.6g}" if isinstance(v, float) else str(v)
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message,
                            values=[KeyValue(key=k, value=text(v)) for k, v in values.items()])

