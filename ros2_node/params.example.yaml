# Example parameters of the cable_sim node (cable-ros --ros-args --params-file ros2_node/params.example.yaml).
# Keyed "/**" so the file applies whatever namespace the node runs in (-r __ns:=/tow).
# Doubles may be written as integers (50 or 50.0 both work). All parameters are read-only at run time.
/**:
  ros__parameters:
    scenario: ""                      # "" = scenarios/paper_release_1p543.toml of this project
    scenario_overrides: ["cable.length=120.0", "cable.elements=24"]   # the paper's 120 m tow
    physics_dt: 0.02                  # s, fixed physics sub-step (0 = the scenario's solver.dt)
    publish_rate: 50.0                # Hz, control ticks and published states
    world_frame: "world"              # ENU, z up, surface z = 0
    ship_frame: "base_link"           # x forward, y left, z up
    tow_point_offset: [-30.0, 0.0, 0.0]   # m in the ship frame: a stern tow point 30 m aft
    initial_ship_pose: [0.0, 0.0, 0.0]    # [x (m), y (m), yaw (rad)], match the vessel simulator's start
    command_timeout: 0.5              # s (steady clock) before cmd_vel / odom / payout counts as stale
    odom_correction_time: 0.5         # s, the ship pose converges to ship/odom with this time constant
    timeout_action: "stop"            # "stop" (decelerate to rest, zero payout) or "hold" (keep the last command)
    timeout_decel: 0.1                # m/s^2, ship speed decay after a time-out under "stop"
    timeout_yaw_decel: 0.01           # rad/s^2, yaw-rate decay after a time-out under "stop"
    cmd_vel_type: "auto"              # "Twist", "TwistStamped" or "auto" (follow the publishers on ship/cmd_vel)
    catchup_step: 0.1                 # s, physics step used to catch up when behind (0 = drop the backlog)
    max_speed: 10.0                   # m/s, faster commands are rejected
    max_yaw_rate: 1.0                 # rad/s, faster turns are rejected
    max_payout_rate: 5.0              # m/s, larger |payout| commands are rejected
    max_lag: 1.0                      # s of backlog after which the node drops it and warns
    marker_line_width: 0.1            # m, RViz line strip
    body_marker_size: 1.0             # m, RViz sphere at the towed body
    use_sim_time: false               # true: follow /clock (e.g. from a vessel simulator)
