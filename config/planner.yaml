# Planner defaults: the paper's hardware and its S-bend experiment (SI units: m, rad, s).
# Start with: ros2 run snake_path_follower planner --ros-args --params-file planner.yaml
planner:
  ros__parameters:
    # Sections from the base; their number is the number of sections (2 joints each).
    link_lengths: [0.185, 0.185, 0.185, 0.185, 0.185, 0.185]
    # Cone half-angle limit of every joint's bending angle: 30 deg.
    joint_limit: 0.5235987755982988
    # Setting angle = joint_limit - iteration_tolerance: 0.01 deg.
    iteration_tolerance: 0.00017453292519943296
    # Bound on the repositioning passes of one step (reported when reached).
    max_iterations: 100
    # triangle (paper section 3.2) or proportional (section 3.3).
    interpolation: triangle
    # false: the unlimited method (commands are still clamped into joint_limit).
    use_joint_limits: true
    # Equal-chord spacing of the target points.
    sampling_interval: 0.005
    # Feed advance per step (the paper: = sampling_interval).
    feed_step: 0.005
    # One command every step_period (the paper's hardware: 0.2 s).
    step_period: 0.2
    # Travel of the feed base; 0.0 = the total body length (1.11 m here).
    feed_stroke: 0.0
    # Frame of the paths and markers: feed axis +x, entry point at the origin.
    frame_id: snake_base
    # Largest distance from the tip to a new path for it to be joined.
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
