# hardware_bridge on the real robot: CiA 402 drives and encoder modules on SocketCAN can0,
# 1 Mbit/s. ros2 run snake_path_follower hardware_bridge --ros-args --params-file <this file>
# Object layout and scaling: snake_path_follower/hardware/object_layout.py.
hardware_bridge:
  ros__parameters:
    interface: socketcan  # python-can interface: socketcan on the robot (config/mock.yaml: udp_multicast)
    channel: can0  # python-can channel
    udp_port: 43113  # udp_multicast only: UDP port of the simulated bus
    bitrate: 1000000  # CAN bit rate (bit/s); used where the interface sets it
    control_period: 0.01  # SYNC and setpoint period (s); 0x60C2 of every drive is set to it
    heartbeat_period: 0.05  # producer heartbeat time written to 0x1017 of every node (s)
    heartbeat_timeout: 0.08  # a node whose heartbeat is older than this is stale (s)
    encoder_sync_divider: 5  # encoder modules send their TPDO every Nth SYNC
    encoder_timeout: 0.08  # an encoder whose TPDO is older than this is stale (s)
    drive_timeout: 0.08  # a drive whose TPDO is older than this is stale (s)
    command_timeout: 0.5  # no joint/feed command for this long: hold position (s)
    step_period: 0.2  # command period assumed until command stamps tell it (s)
    auto_enable: false  # enable the drives at start-up without a service call
    sdo_timeout: 0.3  # SDO response timeout during configuration (s)
    drive_eds: ''  # EDS file of the drives, checked at start ("": the simulated drive's)
    encoder_eds: ''  # EDS file of the encoder modules, checked at start ("": simulated)
    link_lengths: [0.185, 0.185, 0.185, 0.185, 0.185, 0.185]  # joint-to-joint length of every link (m); sets n
    joint_limit: 0.523598776  # cone limit of every joint bending angle (rad)
    hole_radius: 0.012  # radius of the cable holes (m)
    disk_offset: 0.008  # distance of the disk faces from each joint centre (m)
    section_phase: [0.0, 0.34906585, 0.698131701, 1.047197551, 1.396263402, 1.745329252]  # angle of cable 0 of every section about the link x axis (rad)
    cable_node_ids: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18]  # node ids of the cable drives (3 per section)
    feed_node_id: 19  # node id of the feed drive
    encoder_node_ids: [33, 34, 35, 36, 37, 38]  # node ids of the joint encoder modules
    rpdo_cob_base: 512  # RPDO1 COB-ID = this + node id (512 = 0x200)
    tpdo_cob_base: 384  # TPDO1 COB-ID = this + node id (384 = 0x180)
    pulley_radius: 0.01  # cable pulley radius (m)
    gear_ratio: 10.0  # motor turns per pulley turn
    counts_per_rev: 4096  # drive position counts per motor turn
    cable_directions: [1]  # counting direction of every cable drive (+1/-1; one for all)
    cable_zero_offsets: [0.0]  # counts of every cable drive at the straight pose (one=all)
    pretension: 0.0005  # cable taken up beyond the straight length (m)
    cable_travel: [-0.04, 0.04]  # allowed cable length change [min, max] (m)
    max_cable_speed: 0.03  # cable speed limit (m/s)
    feed_counts_per_metre: 1000000.0  # feed drive counts per metre
    feed_direction: 1  # counting direction of the feed drive
    feed_zero_offset: 0.0  # feed drive counts at feed position 0
    feed_travel: [-0.01, 1.2]  # allowed feed position [min, max] (m)
    max_feed_speed: 0.15  # feed speed limit (m/s)
    encoder_counts_per_rad: 2607.594587618  # encoder counts per radian
    encoder_directions: [1]  # direction of every encoder channel, pitch/yaw per joint
    encoder_zero_offsets: [0.0]  # encoder counts at angle 0, pitch/yaw per joint (one=all)
    closed_loop: false  # correct the joint targets from the joint encoders (integral loop)
    closed_loop_gain: 2.0  # closed loop: integral gain (1/s; time constant = 1/gain)
    closed_loop_max_correction: 0.1  # closed loop: bound of each pitch/yaw correction (rad)
    closed_loop_delay: 0.03  # closed loop: setpoint-to-encoder delay (drive lag + 1 SYNC, s)
    joint_states_period: 0.05  # s, period of joint_states
    diagnostics_period: 0.5  # s, diagnostics also go out at once on every change
