# A parameter file shared by every node of a suite (msg_docs/launch.md, shared parameter files):
#   ros2 run cdpm_twin bringup --ros-args --params-file params/suite.yaml
#   ros2 launch cdpm_twin cdpm_twin.launch.xml  (each node: <param from=".../suite.yaml"/>)
# The /** section reaches every node in every namespace. A node takes the keys it knows and
# ignores the others with one info line (a key meant for another node, not a typo of its
# own). A typo in a node's own section (/**/safety_monitor in safety_monitor.yaml) still
# stops start-up naming the key. Passed after the nodes' own files, a key set here wins.
/**:
  ros__parameters:
    frame_id: world              # safety_monitor, kinematics_node: the world frame CS1
    command_timeout_s: 0.5       # safety_monitor only: the stream is stale after this [s]
    stroke_resolution: automatic # kinematics_node only: 6-DOF commands get the safest stroke
    flush_interval_s: 0.25       # recorder only: bounds what kill -9 loses [s]
