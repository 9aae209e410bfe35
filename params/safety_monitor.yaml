# Parameters of the safety monitor (msg_docs/parameters.md). The thresholds are read-only
# once the node runs; a request to change them is refused.
safety_monitor:
  ros__parameters:
    manipulator_file: ""            # empty: the thesis manipulator (params/thesis_manipulator.yaml)
    frame_id: world                 # commands in another frame are rejected
    clearance_min_m: 0.0            # collision iff a pair's clearance eps <= this [m]
    sigma_min_threshold: 0.001      # Jacobian singular iff sigma_min(J) <= this (thesis: 1e-3)
    force_closure_margin_min: 0.001 # force-closure singular iff margin <= this (thesis: 1e-3)
    command_timeout_s: 0.5          # the command stream is reported stale after this [s]
    diagnostics_period_s: 0.5       # /diagnostics at least this often [s]
    marker_period_s: 0.1            # markers at most this often [s]
