"""ROS 2 Jazzy node running the cable model in real time (console script ``cable-ros``).

``node`` (rclpy node and ``main``), ``config`` (parameters), ``kinematics`` (ship and tow point),
``messages`` (outgoing messages). Only ``node`` and ``messages`` need rclpy.
"""
