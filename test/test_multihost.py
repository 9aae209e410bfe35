"""Several hosts: kinematics_node and safety_monitor in two network namespaces.

The test makes two namespaces joined by a veth pair with 10.213.x.1/30 and .2/30 inside the
namespaces only (that traffic never leaves the machine), brings up lo in each, and runs every
process inside them (`ip netns exec NS python ...`): the kinematics node and the command
publisher in namespace A, the safety monitor and the approved_setpoints recorder in namespace
B. DDS runs on that link only: a Fast DDS XML profile per namespace (UDPv4 only, no shared
memory, interface whitelist = the namespace's veth address, initial peers = both addresses),
with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT so that the profile's discovery settings
apply. Thesis trajectory d goes through; which steps are approved and which vetoed must equal
a single-host run of the same set-up (LOCALHOST discovery), and the single-host run must give
the thesis result (first collision at step 28).
Skipped, with the reason, when not root or `ip netns` is unavailable.
"""
import os
import shutil
import subprocess
import time

import pytest

from cdpm_twin.analyses.trajectory import thesis_trajectory
from reliability_helpers import (REPO_ROOT, approved_rows, module_domain, read_log,
                                 spawn_approved_recorder, spawn_kinematics, spawn_monitor,
                                 spawn_trajectory, stop, verify_approved, wait_ready,
                                 wait_until, WARMUP_POSE)

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]
DOMAIN_ID = module_domain(4)
PARAMS = os.path.join(REPO_ROOT, 'params')
CODE = 4
STEPS = len(thesis_trajectory('d').poses())

PROFILE = '''<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>veth_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>{own}</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cdpm_twin_veth" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>veth_udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <initialPeersList>
          <locator><udpv4><address>{own}</address></udpv4></locator>
          <locator><udpv4><address>{other}</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
'''


def ip(*args, check=True):
    return subprocess.run(['ip', *args], check=check, capture_output=True, text=True)


def netns_unavailable():
    if os.geteuid() != 0:
        return 'needs root (ip netns add)'
    if shutil.which('ip') is None:
        return 'the ip command (iproute2) is not installed'
    probe = f'cdpmprobe{os.getpid()}'
    result = ip('netns', 'add', probe, check=False)
    if result.returncode != 0:
        return f'ip netns add failed: {result.stderr.strip()}'
    ip('netns', 'del', probe, check=False)
    return None


class Namespaces:
    """Two namespaces A and B with a veth pair; `prefix(name)` runs a command inside one."""

    def __init__(self, folder):
        tag = os.getpid() % 100000
        self.names = {'A': f'cdpm{tag}a', 'B': f'cdpm{tag}b'}
        self.links = {'A': f'cv{tag}a', 'B': f'cv{tag}b'}
        subnet = 4 * (os.getpid() % 60)
        self.address = {'A': f'10.213.{os.getpid() % 250}.{subnet + 1}',
                        'B': f'10.213.{os.getpid() % 250}.{subnet + 2}'}
        self.profiles = {}
        for side, other in (('A', 'B'), ('B', 'A')):
            path = os.path.join(folder, f'fastdds_{side}.xml')
            with open(path, 'w', encoding='utf-8') as stream:
                stream.write(PROFILE.format(own=self.address[side], other=self.address[other]))
            self.profiles[side] = path

    def create(self):
        for side in 'AB':
            ip('netns', 'add', self.names[side])
        ip('link', 'add', self.links['A'], 'type', 'veth', 'peer', 'name', self.links['B'])
        for side in 'AB':
            ns, link = self.names[side], self.links[side]
            ip('link', 'set', link, 'netns', ns)
            ip('-n', ns, 'addr', 'add', f'{self.address[side]}/30', 'dev', link)
            ip('-n', ns, 'link', 'set', 'lo', 'up')
            ip('-n', ns, 'link', 'set', link, 'up')

    def delete(self):
        for side in 'AB':
            ip('netns', 'del', self.names[side], check=False)   # takes its veth end along

    def prefix(self, side):
        return ('ip', 'netns', 'exec', self.names[side])

    def env(self, side):
        return {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                'FASTRTPS_DEFAULT_PROFILES_FILE': self.profiles[side]}


def run_trajectory(folder, domain_id, namespaces=None):
    """Trajectory d through kinematics (side A) and monitor (side B); the approved steps and
    the recorded rows."""
    os.makedirs(folder, exist_ok=True)

    def where(side):
        if namespaces is None:
            return {'prefix': (), 'env_extra': None}
        return {'prefix': namespaces.prefix(side), 'env_extra': namespaces.env(side)}

    approved = os.path.join(folder, 'approved.jsonl')
    go_file = os.path.join(folder, 'go')
    procs = {}
    try:
        procs['monitor'] = spawn_monitor(os.path.join(PARAMS, 'safety_monitor.yaml'),
                                         os.path.join(folder, 'monitor.log'), domain_id,
                                         **where('B'))
        procs['recorder'] = spawn_approved_recorder(approved, os.path.join(folder, 'rec.log'),
                                                    domain_id, **where('B'))
        procs['kinematics'] = spawn_kinematics(os.path.join(PARAMS, 'kinematics_node.yaml'),
                                               os.path.join(folder, 'kinematics.log'),
                                               domain_id, **where('A'))
        procs['publisher'] = spawn_trajectory('d', CODE, go_file,
                                              os.path.join(folder, 'publisher.log'),
                                              domain_id, **where('A'))
        wait_ready(approved, 60.0)
        # a warm-up command made the whole way A -> B: every endpoint is matched
        wait_until(lambda: any(r['stamp'].startswith('0.') for r in approved_rows(approved)),
                   60.0, what='a warm-up approval across the link')
        open(go_file, 'w').close()
        procs['publisher'].wait(60)
        assert procs['publisher'].returncode == 0, read_log(procs['publisher'])
        time.sleep(1.5)
        for name, proc in procs.items():
            if name != 'publisher':
                assert proc.poll() is None, f'{name} died:\n{read_log(proc)}'
    finally:
        for proc in procs.values():
            stop(proc)
    rows = approved_rows(approved)
    # trajectory steps only: warm-up commands are stamped (0, n), and n can equal CODE
    steps = sorted(int(r['stamp'].split('.')[0]) for r in rows
                   if not r['stamp'].startswith('0.') and int(r['stamp'].split('.')[1]) == CODE)
    return steps, rows


def check_rows(rows):
    poses = thesis_trajectory('d').poses()
    commanded = {f'{step}.{CODE:09d}': poses[step - 1] for step in range(1, STEPS + 1)}
    commanded.update({r['stamp']: WARMUP_POSE for r in rows if r['stamp'].startswith('0.')})
    assert verify_approved(rows, commanded) == []


def test_two_hosts_give_the_single_host_result(tmp_path):
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)
    single, single_rows = run_trajectory(str(tmp_path / 'single'), DOMAIN_ID)
    check_rows(single_rows)
    assert single and single[0] == 1
    first_veto = next(k for k in range(1, STEPS + 1) if k not in single)
    assert first_veto == 28, single      # thesis 4.2 d: the first collision at step 28
    namespaces = Namespaces(str(tmp_path))
    try:
        namespaces.create()
        multi, multi_rows = run_trajectory(str(tmp_path / 'multi'), DOMAIN_ID, namespaces)
    finally:
        namespaces.delete()
    assert not {namespaces.names['A'], namespaces.names['B']} & set(
        ip('netns', 'list').stdout.split())
    check_rows(multi_rows)
    print(f'trajectory d: approved steps single host {len(single)}, two hosts {len(multi)}; '
          f'vetoed from step {first_veto}')
    assert multi == single
