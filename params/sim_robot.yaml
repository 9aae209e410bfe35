# Parameters of the simulated robot (msg_docs/sim_robot.md). Read-only unless marked
# "run time". An unknown key (a typo) or a non-finite / out-of-range value stops start-up.
# keyed /**/<node>: the node of that name in any namespace (bringup --ros-args -r __ns:=...)
/**/sim_robot:
  ros__parameters:
    manipulator_file: ""            # empty: the thesis manipulator (params/thesis_manipulator.yaml)
    # initial_pose: [5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 3.0]  # start pose X (m, rad); default: the centre pose
    rate_hz: 100.0                  # simulation step and measured_joint_states rate [Hz], in [1, 1000]
    cable_speed_limit_mps: 2.5      # each winch [m/s], in [1e-6, 100] (the manipulator's rate_limits)
    cable_accel_limit_mps2: 20.0    # each winch [m/s^2], in [1e-6, 1000]
    stroke_speed_limit_mps: 2.5     # prismatic joint [m/s], in [1e-6, 100]
    stroke_accel_limit_mps2: 20.0   # prismatic joint [m/s^2], in [1e-6, 1000]
    length_noise_m: 0.0             # run time; std. dev. of Gaussian noise on measured positions [m], in [0, 1]
    noise_seed: 0                   # seed of that noise
    slack_cable: 0                  # run time; fault: this cable (1..8) reads slack_offset_m too long; 0: none
    slack_offset_m: 0.05            # run time; [m], in [0, 10]
