"""Security: no other node can make the safety monitor forward anything unchecked or loosen its
thresholds at run time. Real processes over DDS, no mocks.

- Parameter services: SetParameters / SetParametersAtomically on /safety_monitor for every
  parameter (thresholds loosened, types changed, new names) are refused with a reason, and
  GetParameters shows the values unchanged; the monitor still vetoes what it vetoed before.
- pose_to_check written directly by another node (bypassing the kinematics node): unsafe poses
  are still checked and vetoed; nothing reaches approved_setpoints.
- A rogue process publishing on approved_setpoints (with its own name, and with the node name
  `safety_monitor`): the monitor reports it on /diagnostics (ERROR) and in its log.
- SROS2: DDS security needs Fast DDS built with its security plugins. The wheels' libfastrtps
  is checked for them; without them, a participant asked to enforce security must fail to
  start (fail closed) rather than run unprotected. See msg_docs/security.md.
"""
import glob
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters, \
    SetParametersAtomically

from cdpm_twin.analyses.trajectory import thesis_trajectory
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.safety import check_poses
from cdpm_twin.nodes.messages import pose_joint_state, stamp_text
from reliability_helpers import (MONITOR_STATUS, REPO_ROOT, LightProbe, approved_rows,
                                 env_for, module_domain, read_log, spawn,
                                 spawn_approved_recorder, spawn_monitor, stop, values,
                                 wait_ready, wait_until)

pytestmark = pytest.mark.ros
DOMAIN_ID = module_domain(3)
PARAMS = os.path.join(REPO_ROOT, 'params')
MANIP = thesis_manipulator()
PUBLISHERS_STATUS = MONITOR_STATUS + 'approved_setpoints publishers'

ROGUE = r'''
import sys, time, rclpy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node(sys.argv[1])
pub = node.create_publisher(JointState, 'approved_setpoints', 10)
msg = JointState(name=['winch_%d' % i for i in range(1, 9)] + ['prismatic'],
                 position=[1.0] * 9)
msg.header.frame_id = 'world'
msg.header.stamp.sec = 4242
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    pub.publish(msg)
    time.sleep(0.05)
node.destroy_node()
rclpy.try_shutdown()
'''


@pytest.fixture(scope='module')
def system(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp('security'))
    monitor = spawn_monitor(os.path.join(PARAMS, 'safety_monitor.yaml'),
                            os.path.join(folder, 'monitor.log'), DOMAIN_ID)
    approved = os.path.join(folder, 'approved.jsonl')
    recorder = spawn_approved_recorder(approved, os.path.join(folder, 'recorder.log'),
                                       DOMAIN_ID)
    probe = LightProbe(f'security_probe_{os.getpid()}', DOMAIN_ID)
    try:
        wait_until(lambda: probe.check_pub.get_subscription_count() >= 1
                   and probe.node.count_publishers('verdict') >= 1, 30.0, what='monitor')
        wait_ready(approved)
        yield {'folder': folder, 'monitor': monitor, 'recorder': recorder, 'probe': probe,
               'approved': approved}
    finally:
        probe.close()
        stop(monitor)
        stop(recorder)


def call(probe, service_type, name, request, timeout=10.0):
    client = probe.node.create_client(service_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), f'{name} not available'
        future = client.call_async(request)
        probe.wait_for(future.done, timeout, f'reply of {name}')
        return future.result()
    finally:
        probe.node.destroy_client(client)


def parameter(name, value):
    if isinstance(value, bool):
        v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, int):
        v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    elif isinstance(value, float):
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    return Parameter(name=name, value=v)


def current(probe, names):
    reply = call(probe, GetParameters, '/safety_monitor/get_parameters',
                 GetParameters.Request(names=names))
    out = {}
    for name, value in zip(names, reply.values):
        out[name] = {ParameterType.PARAMETER_DOUBLE: value.double_value,
                     ParameterType.PARAMETER_INTEGER: value.integer_value,
                     ParameterType.PARAMETER_STRING: value.string_value}.get(value.type)
    return out


# Loosening values for every parameter (and wrong types and unknown names).
ATTEMPTS = [
    ('clearance_min_m', -1.0), ('clearance_min_m', 0.0), ('clearance_min_m', 'zero'),
    ('sigma_min_threshold', 0.0), ('sigma_min_threshold', -5.0), ('sigma_min_threshold', 0),
    ('force_closure_margin_min', -1.0), ('force_closure_margin_min', 0.0),
    ('force_closure_margin_min', math.nan),
    ('manipulator_file', '/tmp/other_robot.yaml'), ('frame_id', 'map'),
    ('command_timeout_s', 60.0), ('diagnostics_period_s', 1.0), ('marker_period_s', 0.0),
    ('marker_worst_pairs', 0), ('use_sim_time', True),
    ('bypass', True), ('safety_check_enabled', False),
]


def test_every_parameter_change_is_refused(system):
    probe = system['probe']
    names = list(call(probe, ListParameters, '/safety_monitor/list_parameters',
                      ListParameters.Request()).result.names)
    for threshold in ('clearance_min_m', 'sigma_min_threshold', 'force_closure_margin_min'):
        assert threshold in names
    before = current(probe, names)
    for name, value in ATTEMPTS:
        reply = call(probe, SetParameters, '/safety_monitor/set_parameters',
                     SetParameters.Request(parameters=[parameter(name, value)]))
        result = reply.results[0]
        if name == 'use_sim_time':
            continue      # rclpy's own parameter: not a safety setting (see msg_docs)
        assert not result.successful, (name, value)
        assert result.reason, (name, value)
    atomic = call(probe, SetParametersAtomically, '/safety_monitor/set_parameters_atomically',
                  SetParametersAtomically.Request(parameters=[
                      parameter('sigma_min_threshold', 0.0),
                      parameter('clearance_min_m', -1.0),
                      parameter('force_closure_margin_min', -1.0)]))
    assert not atomic.result.successful and atomic.result.reason
    after = current(probe, names)
    assert {k: v for k, v in after.items() if k != 'use_sim_time'} == \
        {k: v for k, v in before.items() if k != 'use_sim_time'}
    listed = list(call(probe, ListParameters, '/safety_monitor/list_parameters',
                       ListParameters.Request()).result.names)
    assert 'bypass' not in listed and 'safety_check_enabled' not in listed
    # and the check still draws its lines where it did: a collision is still vetoed
    pose = thesis_trajectory('d').poses()[39]
    assert not bool(check_poses(MANIP, pose).safe)
    key = stamp_text((5100, 1))
    probe.check_pub.publish(pose_joint_state(pose, (5100, 1)))
    verdict = probe.wait_verdict(key, 10.0)
    assert verdict.message.startswith('veto: ') and 'collision' in values(verdict)['criteria']


def unsafe_poses():
    d = thesis_trajectory('d').poses()
    b = thesis_trajectory('b').poses()
    candidates = [d[30], d[60], d[100], b[150], b[200],
                  np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 9.0]),      # stroke out of range
                  np.array([5.0, 5.0, 30.0, 0.0, 0.0, 0.0, 3.0]),     # far above the frame
                  np.array([5.0, 5.0, 4.5, 0.0, math.pi / 2, 0.0, 3.0])]
    unsafe = [p for p in candidates if not bool(check_poses(MANIP, p).safe)]
    assert len(unsafe) >= 6
    return unsafe + [np.array([1e300, 5.0, 4.5, 0.0, 0.0, 0.0, 3.0])]   # overflows the model


def test_unsafe_poses_written_directly_on_pose_to_check_are_vetoed(system):
    probe = system['probe']
    poses = unsafe_poses()
    for k, pose in enumerate(poses):
        stamp = (5200, k)
        probe.check_pub.publish(pose_joint_state(pose, stamp))
        verdict = probe.wait_verdict(stamp_text(stamp), 10.0)
        assert verdict.level == verdict.ERROR and verdict.message.startswith('veto: '), \
            verdict.message
    # a safe one is approved (the path works), then nothing of the unsafe ones was forwarded
    stamp = (5200, 99)
    probe.check_pub.publish(pose_joint_state([5.0, 5.0, 4.0, 0.0, 0.0, 0.0, 3.0], stamp))
    assert probe.wait_verdict(stamp_text(stamp), 10.0).message == 'approved'
    wait_until(lambda: any(r['stamp'] == stamp_text(stamp)
                           for r in approved_rows(system['approved'])), 10.0,
               what='the safe approval')
    forwarded = {r['stamp'] for r in approved_rows(system['approved'])}
    assert not {stamp_text((5200, k)) for k in range(len(poses))} & forwarded


@pytest.mark.parametrize('rogue_name', ['rogue_driver', 'safety_monitor'])
def test_rogue_publisher_on_approved_setpoints_is_reported(system, rogue_name):
    probe = system['probe']
    since = time.monotonic()
    rogue = spawn(['-c', ROGUE, rogue_name, '8'],
                  os.path.join(system['folder'], f'rogue_{rogue_name}.log'), DOMAIN_ID)
    try:
        # (the endpoint may be seen before its node's name: the name follows)
        named = rogue_name if rogue_name != 'safety_monitor' else ''
        status = probe.wait_status(PUBLISHERS_STATUS, lambda s: s.level == s.ERROR
                                   and named in s.message, timeout=15.0, since=since)
        assert 'another publisher on approved_setpoints' in status.message
    finally:
        stop(rogue)
    assert 'only the safety monitor may publish approved setpoints' in read_log(
        system['monitor'])
    probe.wait_status(PUBLISHERS_STATUS, lambda s: s.level == s.OK, timeout=30.0,
                      since=time.monotonic())


# A rogue that waits until every reader of approved_setpoints is matched (so that its message
# is delivered, the monitor's watch included), publishes once and is gone 30 ms later.
ROGUE_FLASH = r'''
import sys, time, rclpy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node(sys.argv[1])
pub = node.create_publisher(JointState, 'approved_setpoints', 10)
end = time.monotonic() + 20.0
while pub.get_subscription_count() < int(sys.argv[2]) and time.monotonic() < end:
    time.sleep(0.005)
msg = JointState(name=['winch_%d' % i for i in range(1, 9)] + ['prismatic'],
                 position=[1.0] * 9)
msg.header.frame_id = 'world'
pub.publish(msg)
time.sleep(0.03)
node.destroy_node()
rclpy.try_shutdown()
'''


def test_a_rogue_publisher_living_30_ms_is_reported(system):
    """A writer that matches, publishes once and is destroyed 30 ms later: gone before most
    looks at the graph, it is still counted by DDS's matched status and reported."""
    probe = system['probe']
    since = time.monotonic()
    readers = probe.node.count_subscribers('approved_setpoints')
    assert readers >= 2          # the monitor's watch and the approved-setpoints recorder
    rogue = spawn(['-c', ROGUE_FLASH, 'rogue_flash', str(readers)],
                  os.path.join(system['folder'], 'rogue_flash.log'), DOMAIN_ID)
    assert rogue.wait(60) == 0
    try:
        status = probe.wait_status(PUBLISHERS_STATUS, lambda s: s.level == s.ERROR,
                                   timeout=15.0, since=since)
    except TimeoutError:
        raise AssertionError([(t - since, s.level, s.message) for t, s in
                              probe.statuses(PUBLISHERS_STATUS, since)]) from None
    assert int(values(status)['foreign_publishers_matched']) >= 1, status
    probe.wait_status(PUBLISHERS_STATUS, lambda s: s.level == s.OK, timeout=30.0,
                      since=time.monotonic())


# -- SROS2 ---------------------------------------------------------------------------------------
def fastdds_library():
    found = sorted(glob.glob(os.path.join(sys.prefix, 'lib', 'libfastrtps.so*')))
    return found[-1] if found else None


def has_security_plugins(path) -> bool:
    """Fast DDS built with -DSECURITY=ON carries the builtin plugin names."""
    with open(path, 'rb') as stream:
        data = stream.read()
    return b'builtin.PKI-DH' in data and b'builtin.AES-GCM-GMAC' in data


def make_keystore(folder):
    """A minimal SROS2 keystore for the enclave /cdpm_twin, made with openssl only (no ros2
    security CLI here): CA, identity, governance and permissions signed by the CA."""
    enclave = os.path.join(folder, 'enclaves', 'cdpm_twin')
    os.makedirs(enclave)

    def run(*args):
        subprocess.run(['openssl', *args], check=True, cwd=enclave, capture_output=True)

    run('ecparam', '-name', 'prime256v1', '-genkey', '-noout', '-out', 'ca.key.pem')
    run('req', '-new', '-x509', '-key', 'ca.key.pem', '-out', 'ca.cert.pem', '-days', '2',
        '-subj', '/CN=cdpm_twin_ca')
    run('ecparam', '-name', 'prime256v1', '-genkey', '-noout', '-out', 'key.pem')
    run('req', '-new', '-key', 'key.pem', '-out', 'req.pem', '-subj', '/CN=cdpm_twin')
    run('x509', '-req', '-in', 'req.pem', '-CA', 'ca.cert.pem', '-CAkey', 'ca.key.pem',
        '-CAcreateserial', '-out', 'cert.pem', '-days', '2')
    for name in ('identity_ca.cert.pem', 'permissions_ca.cert.pem'):
        with open(os.path.join(enclave, 'ca.cert.pem'), 'rb') as src, \
                open(os.path.join(enclave, name), 'wb') as dst:
            dst.write(src.read())
    with open(os.path.join(enclave, 'governance.xml'), 'w', encoding='utf-8') as f:
        f.write(GOVERNANCE)
    with open(os.path.join(enclave, 'permissions.xml'), 'w', encoding='utf-8') as f:
        f.write(PERMISSIONS)
    for name in ('governance', 'permissions'):
        run('smime', '-sign', '-text', '-in', f'{name}.xml', '-out', f'{name}.p7s',
            '-signer', 'ca.cert.pem', '-inkey', 'ca.key.pem')
    return folder


GOVERNANCE = '''<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules><domain_rule>
    <domains><id_range><min>0</min><max>232</max></id_range></domains>
    <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
    <enable_join_access_control>true</enable_join_access_control>
    <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
    <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
    <rtps_protection_kind>SIGN</rtps_protection_kind>
    <topic_access_rules><topic_rule><topic_expression>*</topic_expression>
      <enable_discovery_protection>true</enable_discovery_protection>
      <enable_liveliness_protection>true</enable_liveliness_protection>
      <enable_read_access_control>true</enable_read_access_control>
      <enable_write_access_control>true</enable_write_access_control>
      <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
      <data_protection_kind>ENCRYPT</data_protection_kind>
    </topic_rule></topic_access_rules>
  </domain_rule></domain_access_rules>
</dds>
'''

PERMISSIONS = '''<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions><grant name="/cdpm_twin">
    <subject_name>CN=cdpm_twin</subject_name>
    <validity><not_before>2000-01-01T00:00:00</not_before><not_after>2100-01-01T00:00:00</not_after></validity>
    <allow_rule><domains><id_range><min>0</min><max>232</max></id_range></domains>
      <publish><topics><topic>*</topic></topics></publish>
      <subscribe><topics><topic>*</topic></topics></subscribe>
    </allow_rule>
    <default>DENY</default>
  </grant></permissions>
</dds>
'''

SECURE_NODE = r'''
import rclpy
rclpy.init(args=['secure_probe', '--ros-args', '--enclave', '/cdpm_twin'])
node = rclpy.create_node('secure_probe')
print('NODE STARTED', flush=True)
node.destroy_node()
rclpy.try_shutdown()
'''


def test_sros2_support_of_the_fastdds_wheels(tmp_path):
    library = fastdds_library()
    if library is None:
        pytest.skip('no libfastrtps in the venv')
    supported = has_security_plugins(library)
    keystore = make_keystore(str(tmp_path / 'keystore'))
    env = env_for(DOMAIN_ID, {'ROS_SECURITY_KEYSTORE': keystore,
                              'ROS_SECURITY_ENABLE': 'true',
                              'ROS_SECURITY_STRATEGY': 'Enforce'})
    proc = subprocess.run([sys.executable, '-c', SECURE_NODE], env=env, cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=60)
    output = proc.stdout + proc.stderr
    print(f'libfastrtps {os.path.basename(library)}: security plugins '
          f'{"present" if supported else "absent"}; secure node: rc {proc.returncode}; '
          f'{output.strip()[-600:]}')
    if supported:
        assert proc.returncode == 0 and 'NODE STARTED' in output, output
    else:
        # fail closed: asked to enforce security it cannot provide, the participant refuses
        # to start instead of running unprotected
        assert proc.returncode != 0 and 'NODE STARTED' not in output, output
        assert 'security' in output.lower(), output
