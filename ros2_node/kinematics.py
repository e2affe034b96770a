"""Rigid-body kinematics of the ship and the tow point (numpy only, no ROS).

Quaternions are (w, x, y, z), unit, rotating ship-frame vectors into the world frame
(x forward, y left, z up in the ship; ENU world, z up). Positions in m, velocities in m/s.
"""

from __future__ import annotations

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of two (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Rotation by yaw (rad) about the world z axis."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a unit (w, x, y, z) quaternion."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector rotvec (rad)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, *(0.5 * rotvec)]) / np.sqrt(1.0 + 0.25 * angle * angle)
    return np.array([np.cos(angle / 2), *(np.sin(angle / 2) / angle * rotvec)])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a unit (w, x, y, z) quaternion; inverse of quat_exp."""
    q = q if q[0] >= 0 else -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return q[1:] * (2.0 * np.arctan2(s, q[0]) / s)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse rotation) of a unit (w, x, y, z) quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def yaw_of(q: np.ndarray) -> float:
    """Heading (rad) of a (w, x, y, z) quaternion: angle of the rotated x axis in the x-y plane."""
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def quats_along(tangents: np.ndarray) -> np.ndarray:
    """(n, 4) unit (w, x, y, z) quaternions turning the x axis onto each row of ``tangents`` (n, 3).

    The shortest rotation is used; a tangent pointing along -x gives a half turn about z.
    """
    t = tangents / np.linalg.norm(tangents, axis=1, keepdims=True)
    q = np.column_stack([1.0 + t[:, 0], np.zeros(len(t)), -t[:, 2], t[:, 1]])
    norms = np.linalg.norm(q, axis=1)
    flipped = norms < 1e-9
    q[flipped] = (0.0, 0.0, 0.0, 1.0)
    norms[flipped] = 1.0
    return q / norms[:, None]


class ShipState:
    """Ship pose (position p, orientation q), body-frame twist, pose correction, and its tow point.

    ``linear`` (m/s) and ``angular`` (rad/s) are in the ship frame, as in geometry_msgs/Twist and
    the twist of nav_msgs/Odometry. A measured pose given to ``set_target`` is not jumped to: the
    remaining error is removed exponentially with time constant ``correction_time`` (s) on top of
    the twist, so the tow point never sees a step in position.
    """

    def __init__(self, x: float, y: float, yaw: float, tow_offset, correction_time: float = 0.5):
        self.p = np.array([x, y, 0.0])
        self.q = quat_from_yaw(yaw)
        self.linear = np.zeros(3)
        self.angular = np.zeros(3)
        self.offset = np.asarray(tow_offset, dtype=float)
        self.correction_time = float(correction_time)
        self.p_error = np.zeros(3)      # m, world frame
        self.rot_error = np.zeros(3)    # rad, world-frame rotation vector

    def tow_point(self, p: np.ndarray | None = None, q: np.ndarray | None = None) -> np.ndarray:
        """World position (m) of the tow point for pose (p, q) (default: the current pose)."""
        p = self.p if p is None else p
        q = self.q if q is None else q
        return p + quat_to_matrix(q) @ self.offset

    def tow_velocity(self) -> np.ndarray:
        """World velocity (m/s) of the tow point: R (v + w x offset), lever arm included."""
        return quat_to_matrix(self.q) @ (self.linear + np.cross(self.angular, self.offset))

    def set_target(self, p: np.ndarray, q: np.ndarray) -> float:
        """Measured pose to converge to; returns the position error (m)."""
        self.p_error = np.asarray(p, dtype=float) - self.p
        self.rot_error = quat_log(quat_mul(q, quat_conj(self.q)))
        return float(np.linalg.norm(self.p_error))

    def _fraction(self, dt: float) -> float:
        return 1.0 - np.exp(-dt / self.correction_time)

    def predict(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Pose (p, q) after dt seconds at the current twist (midpoint rule for the translation),
        plus this step's share of the pose correction."""
        a = self._fraction(dt)
        q_mid = quat_mul(self.q, quat_exp(self.angular * (0.5 * dt)))
        q_new = quat_mul(quat_exp(a * self.rot_error), quat_mul(self.q, quat_exp(self.angular * dt)))
        p_new = self.p + quat_to_matrix(q_mid) @ self.linear * dt + a * self.p_error
        return p_new, q_new / np.linalg.norm(q_new)

    def advance(self, p_new: np.ndarray, q_new: np.ndarray, dt: float) -> None:
        """Accept a pose from predict(dt): move to it and shrink the remaining correction."""
        keep = 1.0 - self._fraction(dt)
        self.p, self.q = p_new, q_new
        self.p_error = self.p_error * keep
        self.rot_error = self.rot_error * keep


def ship_wrench(force_world, ship_quat, tow_offset) -> tuple[np.ndarray, np.ndarray]:
    """Force of the cable on the ship expressed in the ship frame (N), and its torque about the
    ship-frame origin (N m) for a tow point at ``tow_offset`` (m, ship frame)."""
    force = quat_to_matrix(np.asarray(ship_quat, dtype=float)).T @ np.asarray(force_world, dtype=float)
    (ax, ay, az), (fx, fy, fz) = np.asarray(tow_offset, dtype=float).tolist(), force.tolist()
    # offset x force written out: np.cross costs ~50 us on 3-vectors, a fifth of the messages' tick
    return force, np.array([ay * fz - az * fy, az * fx - ax * fz, ax * fy - ay * fx])
