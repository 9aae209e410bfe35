# Parameters of the kinematics node (msg_docs/kinematics_node.md).
# keyed /**/<node>: the node of that name in any namespace (bringup --ros-args -r __ns:=...)
/**/kinematics_node:
  ros__parameters:
    manipulator_file: ""         # read-only; empty: the thesis manipulator (params/thesis_manipulator.yaml)
    frame_id: world              # read-only; commands in another frame are dropped
    default_stroke_m: 3.0        # s23 of a 6-DOF command before any 7-DOF command [m], in [stroke_min, stroke_max]
    diagnostics_period_s: 0.5    # read-only; period of its /diagnostics status [s]
    stroke_resolution: automatic # read-only; 6-DOF commands: automatic (safest s23) | hold (last s23)
    max_stroke_step_m: 0.05      # read-only; largest automatic s23 change between commands [m]
    safety_params_file: ""       # read-only; thresholds for the automatic stroke (empty: params/safety_monitor.yaml)
