"""What RViz needs, checked without a screen: the installed .rviz config (fixed frame = the
markers' frame, a MarkerArray display on the markers topic, a RobotModel on
robot_description), the URDF the monitor publishes latched on robot_description (received
by a subscriber in another process that joins late; it parses and names the markers' frame,
the two bodies and the prismatic joint), and markers that expire (a finite lifetime).
"""
import os
import time
import xml.etree.ElementTree as ET

import pytest
import yaml

from live_helpers import (NODE_START_TIMEOUT_S, REPO_ROOT, WARMUP_POSE, Probe, params_path,
                          spawn_node, stop_process,
                          wait_until)
from cdpm_twin.model.manipulator import load_manipulator, thesis_manipulator
from cdpm_twin.model.robot_description import urdf_description
from cdpm_twin.nodes.markers import safety_markers
from cdpm_twin.nodes.messages import pose_joint_state, stamp_text

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

RVIZ_FILE = os.path.join(REPO_ROOT, 'rviz', 'cdpm_twin.rviz')


def monitor_frame_id() -> str:
    with open(params_path('safety_monitor.yaml'), encoding='utf-8') as handle:
        return yaml.safe_load(handle)['/**/safety_monitor']['ros__parameters']['frame_id']


def test_rviz_config_shows_the_markers_and_the_robot_in_the_markers_frame():
    with open(RVIZ_FILE, encoding='utf-8') as handle:
        config = yaml.safe_load(handle)['Visualization Manager']
    assert config['Global Options']['Fixed Frame'] == monitor_frame_id() == 'world'
    displays = {d['Class']: d for d in config['Displays']}
    markers = displays['rviz_default_plugins/MarkerArray']
    assert markers['Topic']['Value'] == '/markers' and markers['Enabled']
    model = displays['rviz_default_plugins/RobotModel']
    assert model['Description Source'] == 'Topic'
    assert model['Description Topic']['Value'] == '/robot_description'
    assert model['Description Topic']['Durability Policy'] == 'Transient Local'


def test_setup_installs_the_rviz_config():
    with open(os.path.join(REPO_ROOT, 'setup.py'), encoding='utf-8') as handle:
        assert "('share/' + PACKAGE + '/rviz', glob('rviz/*.rviz'))" in handle.read()


def test_urdf_has_the_frame_both_bodies_and_the_prismatic_joint():
    manip = load_manipulator(params_path('rigid_8cable_robot.yaml'))
    robot = ET.fromstring(urdf_description(manip, 'cs1'))
    assert {link.get('name') for link in robot.iter('link')} == {'cs1', 'body2', 'body3'}
    joints = {j.get('name'): j for j in robot.iter('joint')}
    s23 = joints['s23']
    assert s23.get('type') == 'prismatic'
    assert (s23.find('parent').get('link'), s23.find('child').get('link')) == ('body2', 'body3')
    limit = s23.find('limit')
    assert float(limit.get('lower')) == manip.stroke_min_m
    assert float(limit.get('upper')) == manip.stroke_max_m
    assert joints['platform'].find('parent').get('link') == 'cs1'
    with pytest.raises(ValueError, match='frame_id'):
        urdf_description(manip, '')


def test_markers_have_a_finite_lifetime():
    manip = thesis_manipulator()
    from cdpm_twin.model.collision import collision_model
    clearances = [1.0] * collision_model(manip).pair_count
    from builtin_interfaces.msg import Time
    array = safety_markers(manip, WARMUP_POSE, clearances, 'world', Time(), 3, lifetime_s=0.5)
    assert array.markers
    for marker in array.markers:
        assert (marker.lifetime.sec, marker.lifetime.nanosec) == (0, 500_000_000)


def test_a_late_subscriber_gets_the_latched_description_and_expiring_markers(tmp_path):
    from std_msgs.msg import String
    from cdpm_twin.nodes.safety_monitor import DESCRIPTION_QOS
    monitor = spawn_node('safety_monitor', params_path('safety_monitor.yaml'),
                         str(tmp_path / 'monitor.log'))
    probe = None
    try:
        time.sleep(8.0)     # the monitor published its description before this process joins
        assert monitor.poll() is None
        probe = Probe('rviz_probe')
        descriptions = []
        probe.node.create_subscription(String, 'robot_description', probe._store(descriptions),
                                       DESCRIPTION_QOS)
        text = probe.wait_for(lambda: descriptions, 20.0, 'robot_description')[0][1].data
        robot = ET.fromstring(text)
        frame = monitor_frame_id()
        assert robot.get('name') == thesis_manipulator().name
        assert frame in {link.get('name') for link in robot.iter('link')}
        assert any(j.find('parent').get('link') == frame for j in robot.iter('joint'))
        # markers of a checked command: every one with the configured lifetime (0.5 s)
        probe.wait_for(lambda: probe.check_pub.get_subscription_count() >= 1
                       and probe.node.count_publishers('markers') >= 1, NODE_START_TIMEOUT_S,
                       'discovery')
        time.sleep(0.5)           # the monitor's marker publisher matched to the probe
        sent = []

        def markers_arrived():      # sent again until markers come (the first may be lost)
            sent.append((7, len(sent) + 1))
            probe.check_pub.publish(pose_joint_state(WARMUP_POSE, sent[-1]))
            return list(probe.markers)
        arrays = wait_until(markers_arrived, 20.0, 0.3, 'markers')
        assert probe.verdict_for(stamp_text((7, 1))) is not None
        for _, array in arrays:
            for marker in array.markers:
                assert marker.header.frame_id == frame
                assert (marker.lifetime.sec, marker.lifetime.nanosec) == (0, 500_000_000)
    finally:
        if probe is not None:
            probe.close()
        assert stop_process(monitor) == 0
