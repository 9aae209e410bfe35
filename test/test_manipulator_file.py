"""The manipulator parameter schema: both shipped robots load; every kind of bad file stops
loading with an error that names the key."""

import numpy as np
import pytest
import yaml

from cdpm_twin.model.manipulator import (ManipulatorFileError, load_manipulator,
                                         manipulator_from_dict, package_share_path)

THESIS = package_share_path('params', 'thesis_manipulator.yaml')
RIGID = package_share_path('params', 'rigid_8cable_robot.yaml')


def thesis_dict():
    with open(THESIS) as stream:
        return yaml.safe_load(stream)['/**']['ros__parameters']['manipulator']


def test_thesis_manipulator_is_listing_4_2():
    m = load_manipulator(THESIS)
    assert m.cable_count == 8 and m.actuator_count == 9
    assert np.array_equal(m.frame_points_m[0], [10, 0, 8])
    assert np.array_equal(m.frame_points_m[7], [0, 0, 4])
    assert np.allclose(m.anchors_local_m[4], np.array([5, -3, 0]) / 4)
    assert m.anchor_body.tolist() == [2, 2, 2, 2, 3, 3, 3, 3]
    assert (m.radius_cable_m, m.radius_platform_m, m.radius_column_m) == (0.1, 0.2, 0.5)
    assert m.column_length_m == 4.5 and m.has_adjustable_platform


def test_rigid_robot_loads_and_differs():
    m = load_manipulator(RIGID)
    assert not m.has_adjustable_platform
    assert m.anchor_body.tolist() == [3, 3, 3, 3, 2, 2, 2, 2]


def test_arrays_are_read_only():
    m = load_manipulator(THESIS)
    with pytest.raises(ValueError):
        m.frame_points_m[0, 0] = 1.0


def _mutate(path, value=None, delete=False):
    d = thesis_dict()
    node = d
    parts = path.split('.')
    for part in parts[:-1]:
        node = node[part]
    if delete:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return d


@pytest.mark.parametrize('path, value, delete, key, words', [
    ('tension_max', None, True, 'tension_max', 'missing'),
    ('prismatic.axis', None, True, 'prismatic.axis', 'missing'),
    ('frame_points.cable_3', [1.0, 2.0], False, 'frame_points.cable_3', '3 numbers'),
    ('body2.centre_of_mass', [0.0, float('nan'), 0.0], False, 'body2.centre_of_mass', 'finite'),
    ('gravity', [0.0, 0.0, float('inf')], False, 'gravity', 'finite'),
    ('capsule_radii.column', -0.5, False, 'capsule_radii.column', '>= 0'),
    ('prismatic.stroke_max', 1.0, False, 'prismatic.stroke_min', 'empty stroke range'),
    ('platform_anchors.cable_2', [0.75, -1.25, 0.0], False, 'platform_anchors', 'coincide'),
    ('frame_points.cable_6', [10.0, 0.0, 4.0], False, 'frame_points', 'coincide'),
    ('colour', 'red', False, 'colour', 'unknown key'),
    ('prismatic.lenght', 4.0, False, 'prismatic.lenght', 'unknown key'),
    ('anchor_body', [2, 2, 2, 2, 3, 3, 3], False, 'anchor_body', '8 entries'),
    ('anchor_body', [2, 2, 2, 2, 3, 3, 3, 4], False, 'anchor_body', '2 or 3'),
    ('prismatic.axis', [0.0, 0.0, 2.0], False, 'prismatic.axis', 'unit vector'),
    ('tension_min', 5000.0, False, 'tension_min', 'empty range'),
    ('body3.mass', 'heavy', False, 'body3.mass', 'number'),
    ('name', '', False, 'name', 'non-empty'),
])
def test_bad_manipulator_names_the_key(path, value, delete, key, words):
    with pytest.raises(ManipulatorFileError) as info:
        manipulator_from_dict(_mutate(path, value, delete))
    assert info.value.key == key
    assert f"'{key}'" in str(info.value) and words in str(info.value)


def test_bad_file_layouts(tmp_path):
    bad_yaml = tmp_path / 'bad.yaml'
    bad_yaml.write_text('a: [1, 2\n')
    with pytest.raises(ManipulatorFileError, match='not valid YAML'):
        load_manipulator(bad_yaml)
    no_section = tmp_path / 'empty.yaml'
    no_section.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'other': 1}}}))
    with pytest.raises(ManipulatorFileError, match="'manipulator': missing"):
        load_manipulator(no_section)
    with pytest.raises(ManipulatorFileError, match='cannot read'):
        load_manipulator(tmp_path / 'does_not_exist.yaml')
    good = tmp_path / 'good.yaml'
    good.write_text(yaml.safe_dump({'twin': {'ros__parameters': {'manipulator': thesis_dict()}}}))
    assert load_manipulator(good).cable_count == 8
    assert 'good.yaml' in str(pytest.raises(
        ManipulatorFileError, manipulator_from_dict, {'x': 1}, str(good)).value)
