# The snake, its planner and its hardware bridge: one file for every node.
#   ros2 run snake_path_follower hardware_bridge --ros-args --params-file robot.yaml
#   ros2 run snake_path_follower planner --ros-args --params-file robot.yaml
# The `/**:` section is read by every node: `robot` is the robot description (one truth for
# the planner, the bridge and the simulated robot; SI units m, rad, s). The bridge publishes
# the description it runs with on `robot_description`; a planner with another one refuses to
# move; the simulated robot (mock_robot) is built from it too. Edit it for your robot here, in
# one place; mock.yaml is an overlay for the simulation.
# Rules and meaning of every entry: snake_path_follower/robot_description.py.
# The `/**:` section comes last on purpose: rclpy applies the sections in the order they first
# appear, and `-p name:=value` on the command line joins `/**`, so only with `/**` last does
# a `-p` override win over the node sections (a later --params-file wins as well).

# The planner: the paper's method and its S-bend experiment.
planner:
  ros__parameters:
    # Setting angle = joint limit - iteration_tolerance: 0.01 deg.
    iteration_tolerance: 0.00017453292519943296
    # Bound on the repositioning passes of one step (reported when reached).
    max_iterations: 100
    # triangle (paper section 3.2) or proportional (section 3.3).
    interpolation: triangle
    # false: the unlimited method (commands are still clamped into the joint limits).
    use_joint_limits: true
    # Equal-chord spacing of the target points (m).
    sampling_interval: 0.005
    # Feed advance per step (m; the paper: = sampling_interval).
    feed_step: 0.005
    # One command every step_period (s; the paper's hardware: 0.2 s).
    step_period: 0.2
    # Frame of the paths and markers: feed axis +x, entry point at the origin.
    frame_id: snake_base
    # Largest distance from the tip to a new path for it to be joined (m).
    path_tolerance: 0.01
    # Safety (every command is checked before it is sent; a step that fails is not commanded,
    # the planner stops in state `blocked` with ERROR on diagnostics). Continuity: no joint
    # angle faster than max_joint_speed, no body point faster than max_body_point_speed
    # (per command: x step_period). The paper's paths need 0.18 rad/s and 0.037 m/s at 0.2 s.
    max_joint_speed: 1.0
    max_body_point_speed: 0.2
    # Corridor about the path: tip and every body point within these distances (the paper's
    # paths: tip 0.01 mm, body 34 mm).
    max_tip_deviation: 0.005
    max_body_deviation: 0.05
    # A path with more poses is rejected with the reason before it is read.
    max_path_poses: 100000
    # A path the preview finds cannot be followed to its end: follow it up to the last safe
    # step and stop there (blocked), or reject it up front.
    infeasible_path: follow
    # Command nothing until the bridge's robot_description matches and joint_states agree
    # with the planner's pose (false: open loop, for tests and offline use only).
    require_robot: true
    # Measured pose agrees with the planner's when every joint angle is within
    # joint_tolerance (rad, 2 deg) and the feed within feed_tolerance (m).
    joint_tolerance: 0.035
    feed_tolerance: 0.002
    # No joint_states for this long: pause, ERROR "robot not responding" (s).
    joint_states_timeout: 0.5
    # Journal file ('' = $ROS_HOME/snake_path_follower/<node name>_journal.json).
    journal_path: ''

# The hardware bridge on the real robot: CiA 402 drives and encoder modules on SocketCAN can0,
# 1 Mbit/s. Object layout and scaling: snake_path_follower/hardware/object_layout.py.
hardware_bridge:
  ros__parameters:
    heartbeat_period: 0.05  # producer heartbeat time written to 0x1017 of every node (s)
    heartbeat_timeout: 0.08  # a node whose heartbeat is older than this is stale (s)
    encoder_timeout: 0.08  # an encoder whose TPDO is older than this is stale (s)
    drive_timeout: 0.08  # a drive whose TPDO is older than this is stale (s)
    command_timeout: 0.5  # no joint/feed command for this long: hold position (s)
    step_period: 0.2  # command period assumed until command stamps tell it (s)
    auto_enable: false  # activate (at start with autostart) enables the drives, no ~/enable
    sdo_timeout: 0.3  # SDO response timeout during configuration (s)
    drive_eds: ''  # EDS file of the drives, checked at start ("": the simulated drive's)
    encoder_eds: ''  # EDS file of the encoder modules, checked at start ("": simulated)
    closed_loop: false  # correct the joint targets from the joint encoders (integral loop)
    closed_loop_gain: 2.0  # closed loop: integral gain (1/s; time constant = 1/gain)
    closed_loop_max_correction: 0.1  # closed loop: bound of each pitch/yaw correction (rad)
    closed_loop_delay: 0.03  # closed loop: setpoint-to-encoder delay (drive lag + 1 SYNC, s)
    autostart: true  # configure and activate at start; false: wait for `ros2 lifecycle set`
    zero_tolerance: 0.035  # ~/zero only when every joint's bending reads below this (rad)
    joint_states_period: 0.05  # s, period of joint_states
    diagnostics_period: 0.5  # s, diagnostics also go out at once on every change

# The simulated robot (`mock_robot`, only with the overlay mock.yaml): its physics.
mock_robot:
  ros__parameters:
    mock_lag: 0.02  # mock: time constant of a drive following its setpoint (s)
    mock_speed_factor: 2.0  # mock: drive speed limit as a multiple of the command limits
    mock_cable_elasticity: 0.0  # mock: fraction of every length change lost to stretch

# Read by every node: the CAN bus (the bridge and the simulated robot must share it; the
# overlay mock.yaml replaces the first three) and the robot description.
/**:
  ros__parameters:
    interface: socketcan  # python-can interface: socketcan on the robot (mock.yaml: udp_multicast)
    channel: can0  # python-can channel
    udp_port: 43113  # udp_multicast only: UDP port of the simulated bus
    bitrate: 1000000  # CAN bit rate (bit/s); used where the interface sets it
    control_period: 0.01  # SYNC and setpoint period (s); 0x60C2 of every drive is set to it
    encoder_sync_divider: 5  # encoder modules send their TPDO every Nth SYNC
    robot:
      # Joint-to-joint length of every section from the base (m); their number is n.
      link_lengths: [0.185, 0.185, 0.185, 0.185, 0.185, 0.185]
      # Cone half-angle limit of every joint's bending angle (rad), from the base; one value
      # = all joints. Each in [0.001, pi/2).
      joint_limits: [0.5235987755982988]
      # Feed travel the planner uses (m); 0 = the total body length (1.11 m here).
      feed_stroke: 0.0
      # Cable geometry: hole radius and disk offset from each joint centre (m), angle of
      # cable 0 of every section about the link x axis (rad).
      hole_radius: 0.012
      disk_offset: 0.008
      section_phase: [0.0, 0.3490658503988659, 0.6981317007977318,
                      1.0471975511965976, 1.3962634015954636, 1.7453292519943295]
      # CANopen node ids: cable drives (3 per section, cable 0..2), feed drive, encoders.
      cable_node_ids: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18]
      feed_node_id: 19
      encoder_node_ids: [33, 34, 35, 36, 37, 38]
      rpdo_cob_base: 512  # RPDO1 COB-ID = this + node id (512 = 0x200)
      tpdo_cob_base: 384  # TPDO1 COB-ID = this + node id (384 = 0x180)
      # Cable servo scaling: pulley radius (m), motor turns per pulley turn, counts per motor
      # turn, direction (+1/-1) and counts at the straight pose per drive (one = all), cable
      # taken up beyond the straight length (m).
      pulley_radius: 0.01
      gear_ratio: 10.0
      counts_per_rev: 4096
      cable_directions: [1]
      cable_zero_offsets: [0.0]
      pretension: 0.0005
      # Allowed cable length change [min, max] (m) and cable speed limit (m/s).
      cable_travel: [-0.04, 0.04]
      max_cable_speed: 0.03
      # Feed drive: counts per metre, direction, counts at feed 0; travel [min, max] (m),
      # which must hold [0, feed stroke]; speed limit (m/s).
      feed_counts_per_metre: 1000000.0
      feed_direction: 1
      feed_zero_offset: 0.0
      feed_travel: [-0.01, 1.2]
      max_feed_speed: 0.15
      # Joint encoders: counts per radian (14 bit), direction and counts at angle 0 of every
      # channel, pitch/yaw per joint (one = all).
      encoder_counts_per_rad: 2607.5945876176133
      encoder_directions: [1]
      encoder_zero_offsets: [0.0]
