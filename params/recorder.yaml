# Parameters of the recorder node (cdpm_twin/nodes/recorder.py); see msg_docs/recorder.md.
# The same values as the node's built-in defaults (a test checks that); bringup passes this file.
# keyed /**/<node>: the node of that name in any namespace (bringup --ros-args -r __ns:=...)
/**/recorder:
  ros__parameters:
    # Topics to record; relative names resolve in the node's namespace (root by default).
    # candidate_setpoints is not among them: subscribed, the kinematics node builds it for
    # every command (msg_docs/recorder.md); add it here to record it.
    topics:
      - pose_command
      - pose_command_6dof
      - pose_to_check
      - approved_setpoints
      - verdict
      - clearances
      - /diagnostics
      - markers
      - gate_state
      - measured_joint_states
      - measured_pose
      - measured_verdict
      - tracking_error
    # Bag directory to create; '' = ./bags_out/cdpm_twin_<YYYYmmdd_HHMMSS>. Must not exist.
    output_dir: ''
    split_size_bytes: 0          # [bytes] new .mcap file at this size; 0 = never
    split_duration_s: 0.0        # [s] new .mcap file after this much recorded time; 0 = never
    chunk_size_bytes: 32768      # [bytes] MCAP chunk size
    flush_interval_s: 0.25       # [s] chunk closed, written and fsynced at least this often
    discovery_period_s: 0.2      # [s] graph poll period for topics that appear later
    queue_depth: 1000            # [messages] subscription queue depth
    compression: none            # none | zstd | lz4 (MCAP chunk compression)
    executor: events             # events (EventsExecutor, default: keeps up at 18k msg/s) | single
