"""Thesis section 4.2 reproduced by the simulate command (a subprocess, as a user runs it)."""
import json
import math
import subprocess
import sys

import pytest


def simulate(trajectory, tmp_path):
    out = subprocess.run(
        [sys.executable, '-m', 'cdpm_twin.cli', 'simulate', '--trajectory', trajectory,
         '--json', '--out', str(tmp_path / trajectory), '--no-plots'],
        capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout)


@pytest.fixture(scope='module')
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('sim')
    return {name: simulate(name, tmp) for name in 'abcd'}


def test_a_no_collision_no_singularity_on_all_201_poses(results):
    a = results['a']
    assert a['steps'] == 201
    assert a['first_collision_step'] is None and a['collision_steps'] == []
    assert a['force_closure_singular_steps'] == [] and a['jacobian_singular_steps'] == []


def test_b_force_closure_singular_exactly_from_126_to_201(results):
    b = results['b']
    assert b['steps'] == 201
    assert b['force_closure_singular_steps'] == [[126, 201]]
    assert b['collision_steps'] == [] and b['jacobian_singular_steps'] == []


def test_c_first_collision_at_step_71_between_1_5_and_4_8(results):
    c = results['c']
    assert c['steps'] == 101
    assert c['first_collision_step'] == 71
    assert c['first_collision_pose'][3] == pytest.approx(0.27489, abs=5e-6)
    assert sorted(c['first_collision_pairs']) == ['cable_1/cable_5', 'cable_4/cable_8']
    assert c['force_closure_singular_steps'] == [] or c['force_closure_singular_steps'][0][0] > 71


def test_d_first_collision_at_step_28_between_1_5_and_4_8(results):
    d = results['d']
    assert d['first_collision_step'] == 28
    assert d['first_collision_pose'][3] == pytest.approx(0.10603, abs=5e-6)
    assert d['first_collision_pose'][3] == pytest.approx(27 / 100 * math.pi / 8, abs=1e-12)
    assert sorted(d['first_collision_pairs']) == ['cable_1/cable_5', 'cable_4/cable_8']


def test_first_contact_along_the_path_lies_between_the_thesis_steps(results):
    # the thesis samples the rotation every pi/800 rad; the contact itself comes earlier
    d, c = results['d']['first_contact'], results['c']['first_contact']
    assert (d['step'], d['next_step']) == (27, 28) and (c['step'], c['next_step']) == (70, 71)
    assert 26 / 100 * math.pi / 8 < d['pose'][3] < 27 / 100 * math.pi / 8
    assert 69 / 100 * math.pi / 8 < c['pose'][3] < 70 / 100 * math.pi / 8
    assert sorted(d['pairs']) == ['cable_1/cable_5', 'cable_4/cable_8']
    assert results['a']['first_contact']['step'] is None
