"""Chunked and distributed sweeps (cdpm_twin.studies): the same integers as the serial
sweep, on a real LocalCluster of worker processes, also when a worker is killed mid-run;
the total orientation workspace against brute force over the numpy sweep's flags."""
import logging
import os
import signal

import numpy as np
import psutil
import pytest

distributed = pytest.importorskip('distributed')

from cdpm_twin.analyses import workspace as ws                      # noqa: E402
from cdpm_twin.model.manipulator import thesis_manipulator       # noqa: E402
from cdpm_twin.model.safety import SafetyThresholds              # noqa: E402
from cdpm_twin.studies.dask_runner import run_sweeps             # noqa: E402
from cdpm_twin.studies.orientation_sets import (orientation_cone,  # noqa: E402
                                                orientation_grid, parse_orientation_set)
from cdpm_twin.studies.sweep_chunks import (SweepSpec, plan_chunks,  # noqa: E402
                                            run_serial)

FIELDS = ('all_orientation_bits', 'orientations_passing', 'pose_counts', 'stroke_bits',
          'best_stroke')


@pytest.fixture(scope='module')
def manip():
    return thesis_manipulator()


@pytest.fixture(scope='module')
def spec(manip):
    """45k poses: the 0.5 m thesis grid x 2 orientations x 3 strokes."""
    grid = ws.box_grid(ws.default_bounds(manip), 0.5)
    return SweepSpec(manip, SafetyThresholds(), grid, [(0, 0, 0), (0.1, 0, 0.05)],
                     ws.stroke_grid(manip, 3), label='test')


@pytest.fixture(scope='module')
def serial(spec):
    maps, = run_serial([spec], chunk_poses=4096)
    return maps


def assert_same(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and np.array_equal(x, y), name


@pytest.fixture(scope='module')
def client():
    """One real cluster for the module: a scheduler and 2 worker processes x 1 thread, each
    with a nanny (which restarts a killed worker)."""
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=':0', silence_logs=logging.ERROR
                                  ) as cluster, distributed.Client(cluster) as client:
        yield client


def test_chunks_cover_every_pose_once(spec):
    for size in (1, 7, 100, 4096, 10 ** 9):
        plan = plan_chunks(spec, size)
        assert sum(c.pose_count(len(spec.strokes)) for c in plan) == spec.pose_count
    with pytest.raises(ValueError, match='chunk_poses'):
        plan_chunks(spec, 0)


def test_serial_chunks_equal_the_numpy_sweep(manip):
    """The compiled chunked path is the reference sweep (workspace.sweep_workspace) pose for
    pose, every criterion, and so are its volumes."""
    grid = ws.box_grid(((1, 9), (1, 9), (2, 8)), 1.0)
    orientations = [(0, 0, 0), (0.15, -0.1, 0.0)]
    strokes = ws.stroke_grid(manip, 3)
    reference = ws.sweep_workspace(manip, grid, orientations, strokes)
    maps, = run_serial([SweepSpec(manip, SafetyThresholds(), grid, orientations, strokes)],
                       chunk_poses=50)
    sweep = maps.workspace_sweep()
    for c in ws.WORKSPACE_CRITERIA:
        assert np.array_equal(sweep.flags[c], reference.flags[c]), c
        assert np.array_equal(maps.pose_counts[ws.WORKSPACE_CRITERIA.index(c)],
                              reference.flags[c].sum(axis=(1, 2, 3))), c
    assert 0 < reference.flags['safe'].sum() < reference.flags['safe'].size
    ours, theirs = sweep.volumes(), reference.volumes()
    for c in ws.WORKSPACE_CRITERIA:
        for key in ('fixed_m3', 'adjustable_m3', 'best_fixed_m3'):
            assert np.array_equal(ours[c][key], theirs[c][key]), (c, key)


def test_local_cluster_equals_serial(spec, serial, client):
    pids = client.run(os.getpid)
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()
    maps, = run_sweeps([spec], client, chunk_poses=4096)
    # the work was spread: every worker ran chunks
    counts = client.run(lambda dask_worker: len(dask_worker.state.log))
    assert len(counts) == 2 and all(n > 0 for n in counts.values())
    assert_same(maps, serial)
    assert serial.pose_counts[-1].sum() > 0


def test_a_worker_killed_mid_run_changes_no_count(spec, serial, client):
    """(After test_local_cluster_equals_serial: it kills one of the module's workers.)"""
    before = client.run(os.getpid)
    assert len(before) == 2
    killed = {}

    def kill_one(done, total):
        if not killed:
            pid = sorted(before.values())[0]
            os.kill(pid, signal.SIGKILL)
            killed.update(pid=pid, done=done, total=total)

    maps, = run_sweeps([spec], client, chunk_poses=4096, progress=kill_one)
    assert killed and killed['done'] < killed['total']           # mid-run
    assert not psutil.pid_exists(killed['pid']) or \
        psutil.Process(killed['pid']).status() == psutil.STATUS_ZOMBIE   # it did die
    assert_same(maps, serial)


def test_total_orientation_workspace_matches_brute_force(manip):
    """Reduced over orientation blocks (9 orientations in blocks of 3), against numpy over
    the per-pose flags of the reference sweep."""
    grid = ws.box_grid(((2, 8), (2, 8), (3, 7)), 1.0)
    orientations = orientation_grid(0.2, 0.2, 0.0, 3)
    strokes = ws.stroke_grid(manip, 3)
    spec = SweepSpec(manip, SafetyThresholds(), grid, orientations, strokes,
                     per_orientation_maps=False)
    assert {c.o1 - c.o0 for c in plan_chunks(spec, 10)} == {3}
    maps, = run_serial([spec], chunk_poses=10)
    flags = ws.sweep_workspace(manip, grid, orientations, strokes).flags
    for c in ws.WORKSPACE_CRITERIA:
        f = flags[c]                                             # (no, nx, ny, nz, ns)
        for k in range(len(strokes)):
            assert np.array_equal(maps.total_fixed(c, k), f[..., k].all(axis=0)), (c, k)
        assert np.array_equal(maps.total_one_stroke(c), f.all(axis=0).any(axis=-1)), c
        assert np.array_equal(maps.total_adjustable(c), f.any(axis=-1).all(axis=0)), c
    safe = flags['safe']
    one, adjustable = safe.all(axis=0).any(axis=-1), safe.any(axis=-1).all(axis=0)
    # not trivial: at +-0.2 rad no one stroke serves all 9 orientations anywhere, but some
    # positions do when the stroke may differ per orientation
    assert one.sum() < adjustable.sum() < adjustable.size
    volumes = maps.total_orientation_volumes()['safe']
    assert volumes['one_stroke_nodes'] == one.sum()
    assert volumes['adjustable_m3'] == pytest.approx(
        float(np.sum(grid.weights()[adjustable])) * grid.cell_volume_m3)


def test_orientation_sets():
    grid = parse_orientation_set('grid:pi/32,0.1,0,3')
    assert grid.shape == (9, 3) and np.allclose(grid[:, 2], 0)
    assert np.isclose(grid[:, 0].max(), np.pi / 32)
    cone = orientation_cone(0.2, 3, 8, 0.1, 3)
    assert cone.shape == ((1 + 2 * 8) * 3, 3)
    # the tilt of R e_z from e_z is the requested one
    px, py = cone[:, 0], cone[:, 1]
    tilt = np.arccos(np.cos(px) * np.cos(py))
    assert np.isclose(tilt.max(), 0.2) and np.isclose(tilt.min(), 0.0)
    assert np.allclose(parse_orientation_set('cone:0.2,3,8,0.1,3'), cone)
    for bad in ('grid:1,2,3', 'sphere:1,2,3,4', 'grid:0.1,0.1,0.1,2.5', 'grid:x,0,0,3'):
        with pytest.raises(ValueError, match='orientation set'):
            parse_orientation_set(bad)


# ---------------------------------------------------------------------------------------------
# Design studies

from cdpm_twin.model.manipulator import package_share_path   # noqa: E402
from cdpm_twin.studies import design_study as ds             # noqa: E402


def study_document(**changes):
    study = {'name': 'tiny', 'manipulator': 'thesis_manipulator.yaml',
             'parameters': {'lower_ring_height_m': [3.0, 4.0],
                            'stroke_range_m': [[2.0, 4.0], [1.0, 4.5]]},
             'sweep': {'resolution_m': 2.0, 'stroke_step_m': 1.0,
                       'total_orientation': 'grid:0.1,0.1,0,3'}}
    for key, value in changes.items():
        target = study
        *parents, leaf = key.split('.', 1)
        for part in parents:
            target = target[part]
        target[leaf] = value
    return {'design_study': study}


def test_the_shipped_study_parses():
    study = ds.load_study(package_share_path('params', 'design_study_thesis.yaml'))
    designs = study.designs()
    assert len(designs) == 5 * 4
    assert {d['lower_ring_height_m'] for d in designs} >= {4.0}
    assert (2.0, 4.0) in {d['stroke_range_m'] for d in designs}   # the thesis's choice


def test_a_design_is_the_base_manipulator_with_its_parameters():
    study = ds.parse_study(study_document())
    m = ds.design_manipulator(study, {'lower_ring_height_m': 3.0, 'stroke_range_m': (1.0, 4.5),
                                      'body3_anchor_scale': 2.0}, 'x')
    base = thesis_manipulator()
    assert sorted(set(m.frame_points_m[:, 2])) == [3.0, 8.0]
    assert (m.stroke_min_m, m.stroke_max_m) == (1.0, 4.5)
    upper = m.upper_mask.astype(bool)
    assert np.allclose(m.anchors_local_m[upper, :2], 2 * base.anchors_local_m[upper, :2])
    assert np.allclose(m.anchors_local_m[~upper], base.anchors_local_m[~upper])
    assert np.allclose(ds.design_strokes(m, study.sweep), [1.0, 2.0, 3.0, 4.0, 4.5])


@pytest.mark.parametrize('key, value, named', [
    ('parameters.lower_ring_hieght_m', [3.0], 'parameters.lower_ring_hieght_m'),
    ('parameters.manipulator.prismatic.axis', [1.0], 'parameters.manipulator.prismatic.axis'),
    ('sweep.resolutoin_m', 0.5, 'sweep.resolutoin_m'),
    ('combin', 'grid', 'combin'),
    ('parameters.stroke_range_m', [[4.0, 2.0]], 'parameters.stroke_range_m[0]'),
    ('sweep.total_orientation', 'grid:0.1', 'sweep.total_orientation'),
])
def test_a_bad_key_is_rejected_by_name(key, value, named):
    pattern = named.replace('[', '.').replace(']', '.')
    with pytest.raises(ds.DesignStudyError, match=f"'{pattern}'"):
        ds.parse_study(study_document(**{key: value}))


def test_a_tiny_study_runs_and_writes_its_table(tmp_path):
    import json as json_module
    from cdpm_twin.tools import design_cli
    path = tmp_path / 'study.yaml'
    import yaml
    path.write_text(yaml.safe_dump(study_document()))
    args = design_cli.build_parser().parse_args([str(path), '--out', str(tmp_path / 'out'),
                                                 '--workers', '0', '--no-progress'])
    result = design_cli.run(args)
    rows = json_module.loads((tmp_path / 'out' / 'designs.json').read_text())['designs']
    assert len(rows) == 4 and (tmp_path / 'out' / 'designs.png').stat().st_size > 0
    for row in rows:
        assert row['safe_adjustable_m3'] >= row['safe_best_fixed_m3'] > 0
        assert row['total_safe_adjustable_m3'] >= row['total_safe_one_stroke_m3'] >= \
            row['total_safe_best_fixed_m3']
    assert len(result['rows']) == 4
