"""`cdpm-twin bench --quick` runs end to end and reports every row: numeric figures, or an
explicit reason why a row is not available. No timing assertions (shared CI machines)."""
import json
import numbers
import os
import subprocess
import sys

import pytest

from cdpm_twin.bench import suite as bench
from domains import domain

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _numeric(value):
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _run_bench(tmp_path, *args):
    out = tmp_path / 'bench.json'
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (REPO_ROOT, env.get('PYTHONPATH')) if p)
    env['CDPM_TWIN_BENCH_DOMAINS'] = f'{domain(50)}-{domain(59)}'   # of this process's block
    # The timeout only guards against a hang: --quick takes about a minute here (plus the
    # numba compile on a cold cache: minutes for the SIMD kernel).
    done = subprocess.run([sys.executable, '-m', 'cdpm_twin.bench.suite', '--quick', '--json',
                           str(out), *args], cwd=str(tmp_path), env=env, capture_output=True,
                          text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    return done, json.loads(out.read_text())


@pytest.mark.simd
def test_quick_bench_simd_rows(tmp_path):
    """Rows 2 and 6 with the optional SIMD batch kernel: its figures and stage costs."""
    _done, result = _run_bench(tmp_path, '--rows', '2,6')
    row2 = result['rows']['2']
    assert 'not_available' not in row2, row2
    assert _numeric(row2['figures']['fast_batch_poses_per_s'])
    assert all(v > 0 for v in row2['details']['stage_costs']['ns_per_pose'].values())
    assert result['rows']['6']['details']['kernel'] == 'simd'


def test_quick_bench_reports_every_row(tmp_path):
    done, result = _run_bench(tmp_path, '--no-simd')
    assert result['rows']['2']['partly_not_available'], result['rows']['2']
    machine = result['machine']
    for key in ('cpu_model', 'logical_cpus', 'python', 'numpy', 'numba',
                'openblas_coretype_set'):
        assert key in machine
    assert result['quick'] is True
    assert set(result['rows']) == set(bench.ROWS)
    for key, row in result['rows'].items():
        assert row['title'] and row['goal'], key
        if 'not_available' in row:
            assert isinstance(row['not_available'], str) and row['not_available'], key
            continue
        figures = row['figures']
        assert figures, f'row {key}: no figures'
        assert all(_numeric(v) for v in figures.values()), (key, figures)
        assert all(_numeric(v) for v in row.get('baseline', {}).values()), key
    if 'not_available' not in result['rows']['4']:
        # both deployments of the twin, each against a bare chain with the same hops
        row4 = result['rows']['4']
        assert {'twin_p99_ms', 'twin_composed_p99_ms'} <= set(row4['figures']), row4
        assert {'bare_chain_p99_ms', 'bare_composed_p99_ms'} <= set(row4['baseline']), row4
        # the cost of one publish, hot and 1 ms apart, alone and with a matched subscriber
        cost = row4['details']['publish_cost']
        for case, subscribers in (('no_subscriber', 0), ('remote_subscriber', 1)):
            assert cost[case]['subscribers'] >= subscribers, cost
            assert all(cost[case][f'{k}_median_us'] > 0 for k in ('back_to_back', 'paced'))
    # the price of a square root and a division, and the float32-seeded Newton way round
    # them, which must be as accurate as the double instruction (2 ulp) to be an option
    arithmetic = result['rows']['2']['details']['square_root_and_division_costs']
    assert all(v > 0 for v in arithmetic['ns_per_element'].values()), arithmetic
    assert all(arithmetic['vectorised'].values()), arithmetic
    assert all(e <= 4.5e-16 for e in arithmetic['max_relative_error'].values()), arithmetic
    for key in ('1', '2'):     # the model rows never depend on colleagues' modules
        assert 'not_available' not in result['rows'][key]
    assert '| 1 |' in done.stdout and '| 6 |' in done.stdout


def test_bad_arguments():
    assert bench.main(['--rows', '9']) == 2
    assert bench.main(['--repeat', '0']) == 2
