"""Example vessel beside the cable node: a scripted manoeuvre sent as ship commands and winch payout.

    python -m ros2_node.vessel_example [--odom | --stamped] [--duration 60] --ros-args -r __ns:=/tow

Schedule (s): surge ramps 0 -> 1.543 m/s over 0-5 and holds; a 0.03 rad/s port turn over 30-50;
payout 1 m/s over 10-30 (20 m more cable). By default it publishes ``ship/cmd_vel`` (Twist, ship
frame) and the node integrates the ship's pose; with --stamped the same as TwistStamped (stamped with
this node's clock: the node applies each command from its stamp); with --odom it integrates the pose
itself and publishes ``ship/odom`` (Odometry, stamped, pose in ``world``, twist in the ship frame), as a
vessel simulator would. Either way it prints the cable's pull on the ship and the body depth once a second.
Commands go out at 20 Hz, faster than the node's command_timeout (0.5 s by default).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import rclpy
from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64

from .kinematics import ShipState

SPEED, TURN_RATE, PAYOUT = 1.543, 0.03, 1.0   # m/s, rad/s, m/s
RATE = 20.0                                   # Hz


def manoeuvre(t: float) -> tuple[float, float, float]:
    """(surge m/s, yaw rate rad/s, payout m/s) at time t (s) of the example schedule."""
    surge = SPEED * min(t / 5.0, 1.0)
    yaw_rate = TURN_RATE if 30.0 <= t < 50.0 else 0.0
    payout = PAYOUT if 10.0 <= t < 30.0 else 0.0
    return surge, yaw_rate, payout


class Vessel(Node):
    """Publishes the manoeuvre; with use_odom it also integrates and publishes the ship pose."""

    def __init__(self, use_odom: bool, duration: float, stamped: bool = False):
        super().__init__("vessel_example")
        self.use_odom, self.duration, self.stamped = use_odom, duration, stamped
        self.ship = ShipState(0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
        self.t = 0.0
        self.cmd = self.create_publisher(TwistStamped if stamped else Twist, "ship/cmd_vel", 10)
        self.odom = self.create_publisher(Odometry, "ship/odom", 10)
        self.payout = self.create_publisher(Float64, "winch/payout_rate", 10)
        self.tension = self.depth = None
        self.create_subscription(WrenchStamped, "cable/tension", self._on_tension, 10)
        self.create_subscription(Float64, "body/depth", self._on_depth, 10)
        self.create_timer(1.0 / RATE, self._on_timer)

    def _on_tension(self, msg):
        self.tension = msg.wrench.force

    def _on_depth(self, msg):
        self.depth = msg.data

    def _on_timer(self):
        surge, yaw_rate, payout = manoeuvre(self.t)
        self.ship.linear = np.array([surge, 0.0, 0.0])
        self.ship.angular = np.array([0.0, 0.0, yaw_rate])
        if self.use_odom:
            self.ship.advance(*self.ship.predict(1.0 / RATE), 1.0 / RATE)
            msg = Odometry()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id, msg.child_frame_id = "world", "base_link"
            pose = msg.pose.pose
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in self.ship.p)
            pose.orientation.w, pose.orientation.x, pose.orientation.y, pose.orientation.z = (
                float(v) for v in self.ship.q)
            msg.twist.twist.linear.x, msg.twist.twist.angular.z = surge, yaw_rate
            self.odom.publish(msg)
        elif self.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = "base_link"
            msg.twist.linear.x, msg.twist.angular.z = surge, yaw_rate
            self.cmd.publish(msg)
        else:
            twist = Twist()
            twist.linear.x, twist.angular.z = surge, yaw_rate
            self.cmd.publish(twist)
        self.payout.publish(Float64(data=payout))
        if int(self.t * RATE) % int(RATE) == 0 and self.tension is not None and self.depth is not None:
            f = self.tension
            self.get_logger().info(
                f"t = {self.t:5.1f} s  surge {surge:5.3f} m/s  yaw rate {yaw_rate:4.2f} rad/s  "
                f"payout {payout:3.1f} m/s | pull on ship ({f.x:8.1f}, {f.y:8.1f}, {f.z:8.1f}) N, "
                f"|F| = {math.sqrt(f.x ** 2 + f.y ** 2 + f.z ** 2):7.1f} N  body depth {self.depth:6.2f} m")
        self.t += 1.0 / RATE
        if self.t >= self.duration:
            raise SystemExit(0)


def main(argv=None) -> int:
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--odom", action="store_true", help="publish ship/odom instead of ship/cmd_vel")
    parser.add_argument("--stamped", action="store_true", help="publish ship/cmd_vel as TwistStamped")
    parser.add_argument("--duration", type=float, default=60.0, help="length of the manoeuvre (s)")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = Vessel(args.odom, args.duration, args.stamped)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException, SystemExit):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
