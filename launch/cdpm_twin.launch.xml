<?xml version="1.0"?>
<!-- The cdpm_twin suite as `bringup` starts it: recorder (optional), safety monitor and
     kinematics node, each in its own process, or (composed) both in one twin_container.
     Usage and bringup's equivalent: msg_docs/launch.md. test/test_launch_file.py checks
     this file against bringup (SUITE_NODES, COMPOSED_SUITE, parameter files, setup.py's
     executables): change both together. Unlike bringup, launch does not supervise (no
     recorder restarts, no stop of the suite when a gate process dies). The safety monitor
     is a managed node with autostart true (active once started); to drive its lifecycle
     yourself, add <param name="autostart" value="false"/> to its node. -->
<launch>
  <arg name="namespace" default="" description="namespace of every node and topic, e.g. /twin_a (empty: the root)"/>
  <arg name="params_dir" default="$(find-pkg-share cdpm_twin)/params" description="folder with safety_monitor.yaml, kinematics_node.yaml, recorder.yaml"/>
  <arg name="manipulator_file" default="$(find-pkg-share cdpm_twin)/params/thesis_manipulator.yaml" description="manipulator geometry of the monitor and the kinematics node"/>
  <arg name="composed" default="false" description="true: kinematics node and monitor in one twin_container process"/>
  <arg name="record" default="true" description="true: start the recorder (bag under ./bags_out)"/>
  <arg name="initial_pose" default="" description="commissioning pose [x,y,z,phi_x,phi_y,phi_z,s23] of the monitor (no spaces); empty: none"/>
  <let name="commissioned" value="$(eval '\'$(var initial_pose)\' != \'\'')"/>

  <node pkg="cdpm_twin" exec="recorder" name="recorder" namespace="$(var namespace)" output="screen" if="$(var record)">
    <param from="$(var params_dir)/recorder.yaml"/>
  </node>

  <group unless="$(var composed)">
    <node pkg="cdpm_twin" exec="safety_monitor" name="safety_monitor" namespace="$(var namespace)" output="screen" unless="$(var commissioned)">
      <param from="$(var params_dir)/safety_monitor.yaml"/>
      <param name="manipulator_file" value="$(var manipulator_file)"/>
    </node>
    <node pkg="cdpm_twin" exec="safety_monitor" name="safety_monitor" namespace="$(var namespace)" output="screen" if="$(var commissioned)">
      <param from="$(var params_dir)/safety_monitor.yaml"/>
      <param name="manipulator_file" value="$(var manipulator_file)"/>
      <param name="initial_pose" value="$(var initial_pose)"/>
    </node>
    <node pkg="cdpm_twin" exec="kinematics_node" name="kinematics_node" namespace="$(var namespace)" output="screen">
      <param from="$(var params_dir)/kinematics_node.yaml"/>
      <param name="manipulator_file" value="$(var manipulator_file)"/>
    </node>
  </group>

  <!-- no name: a launch `name` remaps __node, which would rename both nodes of the process;
       initial_pose goes to the monitor only (a parameter here reaches both nodes, and the
       kinematics node refuses a key it does not know); empty, it sets nothing -->
  <group if="$(var composed)">
    <node pkg="cdpm_twin" exec="twin_container" namespace="$(var namespace)" output="screen" args="--node-param safety_monitor:initial_pose:=$(var initial_pose)">
      <param from="$(var params_dir)/safety_monitor.yaml"/>
      <param from="$(var params_dir)/kinematics_node.yaml"/>
      <param name="manipulator_file" value="$(var manipulator_file)"/>
    </node>
  </group>
</launch>
