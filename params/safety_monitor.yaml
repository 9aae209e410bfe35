# Parameters of the safety monitor (msg_docs/safety_monitor.md). Every parameter is read-only:
# a run-time request to change one is refused; restart the monitor with a new file instead.
# An unknown key (a typo) or a non-finite / out-of-range value stops start-up.
# keyed /**/<node>: the node of that name in any namespace (bringup --ros-args -r __ns:=...)
/**/safety_monitor:
  ros__parameters:
    manipulator_file: ""            # empty: the thesis manipulator (params/thesis_manipulator.yaml)
    frame_id: world                 # commands in another frame are rejected
    clearance_min_m: 0.0            # collision iff a pair's clearance eps <= this [m], in [0, 1]
    sigma_min_threshold: 0.001      # Jacobian singular iff sigma_min(J) <= this (thesis: 1e-3), in [0, 100]
    force_closure_margin_min: 0.001 # force-closure singular iff margin <= this (thesis: 1e-3), in [0, 1]
    command_timeout_s: 0.5          # the command stream is reported stale after this [s], in [0.01, 60]
    diagnostics_period_s: 0.5       # /diagnostics at least this often [s], in [0.05, 1]
    marker_period_s: 0.1            # markers at most this often [s]; 0 disables them
    marker_worst_pairs: 3           # closest-distance segments drawn for this many worst pairs, in [0, 84]
    marker_lifetime_s: 0.5          # markers expire after this [s] (>= marker_period_s): no stale markers in RViz
    state_file: ""                  # last approved pose kept here across restarts; empty: the per-user default (msg_docs/safety_monitor.md)
    # initial_pose: [5.0, 5.0, 4.2, 0.0, 0.0, 0.0, 3.0]  # commissioning: the pose the machine is in, when there is no measured state and no valid state file (default: none)
    measured_state_timeout_s: 0.25  # a measured joint state older than this is not where the robot is [s]
    start_pose_tolerance: 0.01      # the measured pose is the motion's start when this far from the last approved (m, rad)
    measured_check_period_s: 0.02   # forward kinematics of the measured state at most this often [s]
    trajectory_time_from_start_s: 0.01  # time_from_start of the point on approved_trajectory [s]
