"""`cdpm-twin bag recover DIR` turns a crashed bag (truncated .mcap, no metadata.yaml) into a
complete, readable one — checked with both independent readers."""
import os
import shutil
import subprocess
import sys

from cdpm_twin.model.manipulator import package_share_path
from cdpm_twin.tools.main_job import bag_counts


def test_recover_command_rebuilds_a_truncated_bag(tmp_path):
    bag = tmp_path / 'crashed'
    shutil.copytree(package_share_path('bags', 'thesis_a'), bag)
    full = bag_counts(str(bag))['rosbags']
    (mcap,) = [p for p in os.listdir(bag) if p.endswith('.mcap')]
    size = os.path.getsize(bag / mcap)
    with open(bag / mcap, 'r+b') as stream:
        stream.truncate(int(size * 0.6))          # the tail, summary and footer are gone
    os.remove(bag / 'metadata.yaml')
    out = subprocess.run([sys.executable, '-m', 'cdpm_twin.cli', 'bag', 'recover', str(bag)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    counts = bag_counts(str(bag))
    assert counts['rosbags'] == counts['mcap']
    recovered = sum(counts['rosbags'].values())
    assert 0.3 * sum(full.values()) < recovered < sum(full.values())
    # what is there is a prefix of the recording: no topic gained messages
    assert all(counts['rosbags'][t] <= full[t] for t in counts['rosbags'])
