"""The safety gate's logic without ROS: the two-phase check of a command (`command_gate`),
the persistence of the last approved pose (`state_file`) and the status snapshot
(`status`). The safety monitor node (cdpm_twin/nodes/safety_monitor.py) translates messages
into calls of these and their results into messages."""
