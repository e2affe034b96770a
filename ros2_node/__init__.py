"""ROS 2 Jazzy node running the cable model in real time (console script ``cable-ros``).

``node`` (``main``: signals, exit codes; imports the rest lazily), ``sim_node`` (the rclpy node
``CableNode``), ``commands`` (the input time line and the ship's motion from it), ``status`` (the
/diagnostics verdict), ``config`` (parameters), ``kinematics`` (ship and tow point), ``messages``
(outgoing messages), ``harness`` (node process and client for tests and benchmarks). Only
``sim_node``, ``messages`` and ``harness`` need rclpy.
"""
