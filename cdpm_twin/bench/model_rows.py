"""Benchmark rows 1, 2, 3, 6 and 7: the compiled checks in one process, each beside its
baseline in the same run (rows and goals: `bench.suite`).

1. the full safety check of one pose against the straightforward numpy + LP way;
2. the batched check on one core (per-pose kernel, optional SIMD kernel, stage costs);
3. the motion check of one 1 kHz step against the end-pose check;
6. the workspace sweep (numpy against the compiled batch check);
7. forward kinematics of one measurement, warm-started, against the numpy path and scipy.
Each row takes `ctx` (manipulator, thresholds, settings `s`, checker) and returns a dict of
figures, baseline and details.
"""
from __future__ import annotations

import importlib
import time

import numpy as np

from .timing import interleaved, median, numba_threads, per_call_us, random_poses

# a safe pose of the thesis manipulator (m, rad): the start of rows 3 and 7, and row 1's pose
SAFE_POSE = np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 3.0])


def straightforward_check(manipulator, pose, thresholds):
    """Row 1's baseline: check_poses' pipeline on one pose, the per-pose numpy way, with the
    force closure decided by scipy's HiGHS LP (statics.force_closure_lp)."""
    from ..model.collision import clearances
    from ..model.kinematics import (inverse_kinematics, jacobian_conditioning,
                                    jacobian_twist, structure_matrix)
    from ..model.loads import gravity_wrenches, prismatic_joint_force
    from ..model.statics import distribute_tensions, force_closure_lp
    kin = inverse_kinematics(manipulator, pose)
    clear = clearances(manipulator, kin)
    cond = jacobian_conditioning(jacobian_twist(manipulator, kin))
    a = structure_matrix(manipulator, kin)
    closed = force_closure_lp(a)
    w2, w3 = gravity_wrenches(manipulator, kin)
    tensions = distribute_tensions(a, w2 + w3, manipulator.tension_min_n,
                                   manipulator.tension_max_n)
    zeta = prismatic_joint_force(manipulator, kin, tensions.tensions, w3[..., :3])
    stroke = pose[6]
    lengths = kin.cable_lengths_m
    limit = not (manipulator.stroke_min_m <= stroke <= manipulator.stroke_max_m) or not bool(
        np.all((lengths >= manipulator.cable_length_min_m)
               & (lengths <= manipulator.cable_length_max_m)))
    safe = (not limit and bool(np.all(clear.clearance_m > thresholds.clearance_min_m))
            and bool(cond.sigma_min > thresholds.sigma_min_threshold) and bool(closed)
            and bool(tensions.feasible))
    return safe, zeta


def row1(ctx) -> dict:
    from ..kernels.fast_check import check_one
    from ..model.safety import check_poses
    manip, thr, checker, s = ctx['manipulator'], ctx['thresholds'], ctx['checker'], ctx['s']
    poses = list(random_poses(64, seed=11)) + [SAFE_POSE]
    row = np.empty(checker.width)
    geo, segs, pairs, rsum = checker._geo, checker._segs, checker._pairs, checker._rsum
    samples = {'fast': [], 'kernel': [], 'verdict_only': [], 'numpy_check_poses': [],
               'baseline_lp': []}

    cpu_us = {name: [] for name in samples}

    def block(name, function, calls):
        def measure():
            cpu = time.thread_time()
            times = per_call_us(function, poses, calls)
            cpu_us[name].append((time.thread_time() - cpu) / calls * 1e6)
            samples[name].append(times)
            return np.median(times)
        return measure

    medians = interleaved({
        'fast': block('fast', checker.check, s.single_calls),
        'kernel': block('kernel', lambda p: check_one(p, geo, segs, pairs, rsum, row),
                        s.single_calls),
        'verdict_only': block('verdict_only', checker.safe, s.single_calls),
        'numpy_check_poses': block('numpy_check_poses', lambda p: check_poses(manip, p, thr),
                                   s.baseline_calls),
        'baseline_lp': block('baseline_lp', lambda p: straightforward_check(manip, p, thr),
                             s.baseline_calls),
    }, s.repeat)
    fast = median(medians['fast'])
    baseline = median(medians['baseline_lp'])
    all_fast = np.concatenate(samples['fast'])
    return {
        'figures': {
            'fast_check_us_median': fast,
            'fast_check_us_p99': float(np.percentile(all_fast, 99)),
            'kernel_only_us_median': median(medians['kernel']),
            'verdict_only_us_median': median(medians['verdict_only']),
        },
        'baseline': {
            'numpy_highs_lp_us_median': baseline,
            'numpy_check_poses_us_median': median(medians['numpy_check_poses']),
        },
        'speedup_vs_baseline': baseline / fast,
        'meets_goal': fast <= 20.0,
        'details': {'calls_per_repetition': s.single_calls,
                    'baseline_calls_per_repetition': s.baseline_calls,
                    'repetitions': s.repeat, 'poses': '64 random + 1 safe, cycled',
                    'per_repetition_medians_us': medians,
                    'cpu_time_us_per_call_mean_median': {k: median(v)
                                                         for k, v in cpu_us.items()}},
    }


def row7(ctx) -> dict:
    """Forward kinematics per call (the compiled single-start kernel) against the numpy path
    it replaced (solve_batch behind the same wrapper) and scipy least_squares, on the same
    lengths/starts, warm-started and cold (no start: the three fallback starts)."""
    from scipy.optimize import least_squares

    from ..model import forward_kinematics as fk
    from ..model.kinematics import inverse_kinematics, jacobian_pose
    manip, s = ctx['manipulator'], ctx['s']
    load_s = fk.warm_up()                              # compile or cache load of the kernel
    rng = np.random.default_rng(12)
    poses = random_poses(64, seed=12)
    poses[:, 3:6] *= 0.5                               # +-0.3 rad
    starts = poses.copy()
    starts[:, :3] += rng.choice([-1.0, 1.0], (64, 3)) * rng.uniform(0.01, 0.05, (64, 3))
    starts[:, 3:6] += rng.choice([-1.0, 1.0], (64, 3)) * 0.02
    lengths = inverse_kinematics(manip, poses).cable_lengths_m
    cases = list(zip(lengths, poses[:, 6], starts))
    m = manip.cable_count

    def ours(case):
        return fk.forward_kinematics(manip, case[0], case[1], case[2])

    def numpy_path(case):
        return fk._forward_kinematics(manip, case[0], case[1], case[2],
                                      fk.RESIDUAL_TOLERANCE_M, fk.MAX_ITERATIONS,
                                      fk._solve_start_numpy)

    def ours_cold(case):
        return fk.forward_kinematics(manip, case[0], case[1])

    def numpy_cold(case):
        return fk._forward_kinematics(manip, case[0], case[1], None, fk.RESIDUAL_TOLERANCE_M,
                                      fk.MAX_ITERATIONS, fk._solve_start_numpy)

    def scipy_lm(case):
        length, stroke, start = case

        def fun(x6):
            return inverse_kinematics(manip, np.r_[x6, stroke]).cable_lengths_m - length

        def jac(x6):
            return jacobian_pose(manip, np.r_[x6, stroke])[:m, :6]
        return least_squares(fun, start[:6], jac=jac, method='lm', xtol=1e-12, ftol=1e-12)

    worst = {name: max(float(np.max(np.abs(f(c).pose - p))) for c, p in zip(cases, poses))
             for name, f in (('ours', ours), ('numpy', numpy_path), ('ours_cold', ours_cold))}
    worst['scipy'] = max(float(np.max(np.abs(scipy_lm(c).x - p[:6])))
                         for c, p in zip(cases, poses))
    statuses = {name: sorted({f(c).status for c in cases})
                for name, f in (('ours', ours), ('ours_cold', ours_cold))}
    fast_calls = max(s.single_calls, 64)
    slow_calls = max(s.baseline_calls, 64)
    samples = {name: [] for name in ('ours', 'numpy', 'scipy', 'ours_cold', 'numpy_cold')}

    def measure(name, function, calls):
        def run_once():
            times = per_call_us(function, cases, calls)
            samples[name].append(times)
            return np.median(times)
        return run_once
    medians = interleaved({
        'ours': measure('ours', ours, fast_calls),
        'numpy': measure('numpy', numpy_path, slow_calls),
        'scipy': measure('scipy', scipy_lm, slow_calls),
        'ours_cold': measure('ours_cold', ours_cold, slow_calls),
        'numpy_cold': measure('numpy_cold', numpy_cold, max(s.baseline_calls // 4, 16)),
    }, s.repeat)
    median = {k: median(v) for k, v in medians.items()}
    p99 = {k: float(np.percentile(np.concatenate(v), 99)) for k, v in samples.items()}
    return {
        'figures': {'forward_kinematics_us_median': median['ours'],
                    'forward_kinematics_us_p99': p99['ours'],
                    'forward_kinematics_cold_start_us_median': median['ours_cold'],
                    'forward_kinematics_cold_start_us_p99': p99['ours_cold'],
                    'forward_kinematics_max_pose_error': worst['ours'],
                    'forward_kinematics_cold_max_pose_error': worst['ours_cold'],
                    'kernel_compile_or_load_s': load_s,
                    'speedup_vs_scipy': median['scipy'] / median['ours']},
        'baseline': {'numpy_path_us_median': median['numpy'],
                     'numpy_path_us_p99': p99['numpy'],
                     'numpy_path_cold_start_us_median': median['numpy_cold'],
                     'numpy_path_max_pose_error': worst['numpy'],
                     'scipy_least_squares_lm_us_median': median['scipy'],
                     'scipy_least_squares_lm_us_p99': p99['scipy'],
                     'scipy_max_pose_error': worst['scipy']},
        'speedup_vs_baseline': median['numpy'] / median['ours'],
        'meets_goal': bool(median['ours'] <= 150.0 and statuses['ours'] == ['converged']),
        'details': {'calls_per_repetition': {'ours': fast_calls, 'numpy': slow_calls,
                                             'scipy': slow_calls, 'ours_cold': slow_calls,
                                             'numpy_cold': max(s.baseline_calls // 4, 16)},
                    'repetitions': s.repeat,
                    'poses': '64 of random_poses (angles halved), starts 1-5 cm, 0.02 rad off;'
                             ' cold: no start (fallback_starts)',
                    'baseline': 'numpy path = solve_batch behind the same wrapper (the '
                                'implementation before the kernel)',
                    'statuses': statuses,
                    'p99': 'over all calls of all repetitions',
                    'per_repetition_medians_us': medians},
    }


def _stage_costs(checker, poses, repeat: int) -> dict:
    """ns per pose of each stage of the SIMD kernel (batch_check.check_rows_simd stopped
    after stage k, minus stopped after k - 1; thread CPU time, best of `repeat`), and the
    cycles per pose at the nominal clock."""
    from ..kernels import batch_check as bc
    rows = np.empty((len(poses), checker.width))
    redo = np.zeros(len(poses), dtype=np.uint8)
    args = (poses, checker._geo, checker._segs, checker._pairs, checker._rsum, rows, redo,
            checker.sweeps)
    names = ['kinematics', 'clearances_84_pairs', 'qr_and_triangle', 'jacobi_sigma_j',
             'sector_margin', 'tensions_polygon_zeta', 'verdict_and_row_output']
    best = [np.inf] * len(names)
    for _ in range(repeat):
        for k in range(len(names)):
            start = time.thread_time()
            bc.check_rows_simd(*args, k + 1)
            best[k] = min(best[k], time.thread_time() - start)
    ns = np.diff([0.0] + best) / len(poses) * 1e9
    mhz = _cpu_mhz()
    return {'ns_per_pose': dict(zip(names, (float(v) for v in ns))),
            'cycles_per_pose_at_nominal_clock': (
                dict(zip(names, (float(v * mhz * 1e-3) for v in ns))) if mhz else None),
            'nominal_clock_mhz': mhz}


def _cpu_mhz():
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as stream:
            for line in stream:
                if line.startswith('cpu MHz'):
                    return float(line.split(':', 1)[1])
    except (OSError, ValueError):
        pass
    return None


def row2(ctx) -> dict:
    from ..model.safety import check_poses
    manip, thr, checker, s = ctx['manipulator'], ctx['thresholds'], ctx['checker'], ctx['s']
    poses = random_poses(s.batch_poses)
    loop = poses[:s.loop_poses]
    numpy_batch = poses[:s.numpy_batch_poses]
    safe_poses = SAFE_POSE + np.random.default_rng(5).normal(0, 0.01, (s.batch_poses, 7))

    cpu_rates = {}

    def rate(function, batch, name=None):
        def measure():
            start, cpu = time.perf_counter(), time.thread_time()
            function(batch)
            wall, cpu = time.perf_counter() - start, time.thread_time() - cpu
            if name:
                cpu_rates.setdefault(name, []).append(len(batch) / cpu)
            return len(batch) / wall
        return measure

    def python_loop(batch):
        for pose in batch:
            checker.check(pose)

    redone = {}
    # one preallocated, pre-touched rows buffer for the SIMD batch and the per-pose loop
    # alike (check_rows(out=...)): neither pays the page faults of a fresh 200,000-row array
    out = np.zeros((len(poses), checker.width))

    def simd(batch):
        checker.check_rows(batch, kernel='simd', out=out)
        redone['count'] = checker.last_redo_count

    use_simd = ctx.get('simd', True)
    with numba_threads(1):
        checker.check_rows(poses[:10])
        checker.safe_batch(poses[:10])
        simd_rates = {}
        if use_simd:
            checker.check_rows(poses[:64], kernel='simd')
            simd_rates = {
                'simd_batch': rate(simd, poses, 'simd_batch'),
                'verdict_only_batch': rate(lambda b: checker.safe_batch(b, kernel='simd'),
                                           poses, 'verdict_only_batch'),
                'verdict_only_batch_safe_poses': rate(
                    lambda b: checker.safe_batch(b, kernel='simd'), safe_poses,
                    'verdict_only_batch_safe_poses')}
        rates = interleaved({
            **simd_rates,
            'per_pose_loop_compiled': rate(
                lambda b: checker.check_rows(b, kernel='per_pose', out=out), poses,
                'per_pose_loop_compiled'),
            'verdict_only_per_pose_early_out': rate(checker.safe_batch, poses,
                                                    'verdict_only_per_pose_early_out'),
            'fast_single_pose_python_loop': rate(python_loop, loop),
            'numpy_check_poses_batched': rate(lambda b: check_poses(manip, b, thr),
                                              numpy_batch),
        }, s.repeat)
        stages = (_stage_costs(checker, poses[:min(len(poses), 20_000)], s.repeat)
                  if use_simd else None)
        from .arithmetic import arithmetic_costs
        arithmetic = arithmetic_costs(s.arithmetic_passes)
    import numba
    threads = numba.config.NUMBA_NUM_THREADS
    with numba_threads(threads):
        checker.check_rows(poses[:1024])
        # the default batch path (per-pose kernel, numba prange): what needs no SIMD compile
        all_threads = interleaved({'per_pose_batch_all_threads': rate(checker.check_rows,
                                                                      poses)}, s.repeat)
    safe_fraction = float(np.mean(checker.safe_batch(poses)))
    per_pose = median(rates['per_pose_loop_compiled'])
    figures = {'per_pose_batch_all_threads_poses_per_s':
               median(all_threads['per_pose_batch_all_threads'])}
    fast = None
    if use_simd:
        fast = median(rates['simd_batch'])
        figures = {
            'fast_batch_poses_per_s': fast,
            'verdict_only_batch_poses_per_s': median(rates['verdict_only_batch']),
            'verdict_only_batch_safe_poses_per_s':
                median(rates['verdict_only_batch_safe_poses']),
            **figures,
            'simd_speedup_over_per_pose_loop': fast / per_pose}
    return {
        'figures': figures,
        **({} if use_simd else {'partly_not_available': {
            'fast_batch (SIMD kernel)': 'not run: --no-simd (the optional SIMD kernel '
                                        'compiles for minutes on first use)'}}),
        'baseline': {
            'per_pose_loop_compiled_poses_per_s': per_pose,
            'verdict_only_per_pose_early_out_poses_per_s':
                median(rates['verdict_only_per_pose_early_out']),
            'fast_single_pose_python_loop_poses_per_s':
                median(rates['fast_single_pose_python_loop']),
            'numpy_check_poses_batched_poses_per_s':
                median(rates['numpy_check_poses_batched']),
        },
        'meets_goal': fast is not None and fast >= 1e6,
        'details': {'poses': s.batch_poses, 'loop_poses': s.loop_poses,
                    'numpy_batch_poses': s.numpy_batch_poses, 'repetitions': s.repeat,
                    'kernel': 'batch_check (SIMD across poses, blocks of 16; optional, '
                              "kernel='simd'); the default batch path is the per-pose loop",
                    'output_buffer': 'simd_batch and per_pose_loop_compiled both write into '
                                     'one preallocated, pre-touched rows array '
                                     '(check_rows(out=...)); the other rows allocate',
                    'poses_redone_per_pose_by_simd_kernel': redone.get('count'),
                    'jacobi_sweeps': checker.sweeps,
                    'stage_costs': stages,
                    'square_root_and_division_costs': arithmetic,
                    'safe_fraction_random_poses': safe_fraction, 'all_threads': threads,
                    'cpu_time_poses_per_s_median': {k: median(v)
                                                    for k, v in cpu_rates.items()},
                    'per_repetition_poses_per_s': {**rates, **all_threads}},
    }


def motion_path(steps: int, rate_hz: float = 1000.0) -> np.ndarray:
    """A 1 kHz command stream around SAFE_POSE: x, z and phi_x, phi_z oscillate (up to
    0.31 m/s and 0.16 rad/s), (steps + 1, 7)."""
    t = np.arange(steps + 1) / rate_hz
    path = np.tile(SAFE_POSE, (steps + 1, 1))
    w = 2 * np.pi * 0.5
    path[:, 0] += 0.1 * np.sin(w * t)
    path[:, 2] += 0.1 * np.sin(0.5 * w * t)
    path[:, 3] += 0.05 * np.sin(w * t)
    path[:, 5] += 0.05 * np.sin(0.7 * w * t)
    return path


def row3(ctx) -> dict:
    try:
        motion = importlib.import_module('cdpm_twin.analyses.motion')
    except ImportError as error:
        return {'not_available': f'cdpm_twin.analyses.motion not available yet ({error})'}
    motion_checker = getattr(motion, 'MotionChecker', None)
    if motion_checker is None:
        return {'not_available': 'cdpm_twin.analyses.motion has no MotionChecker yet '
                                 '(hook: MotionChecker(manipulator, thresholds, '
                                 'start_pose=...).check(end_pose))'}
    from ..model.safety import check_poses
    manip, thr, checker, s = ctx['manipulator'], ctx['thresholds'], ctx['checker'], ctx['s']
    path = motion_path(s.motion_steps)
    start = time.perf_counter()
    mc = motion_checker(manip, thr, start_pose=path[0])
    mc.check(path[1], advance=False)
    compile_s = time.perf_counter() - start
    end_safe = check_poses(manip, path, thr).safe
    if not np.all(end_safe):
        return {'not_available': 'bench motion path is not safe at every step (bench bug)'}

    motion_times = []
    vetoes = []

    def run_motion():
        mc.reset(path[0])
        times = np.empty(len(path) - 1)
        vetoed = 0
        for k in range(1, len(path)):
            begin = time.perf_counter()
            result = mc.check(path[k])
            times[k - 1] = time.perf_counter() - begin
            vetoed += not result.safe
            if not result.safe:
                mc.reset(path[k])
        motion_times.append(times * 1e6)
        vetoes.append(vetoed)
        return np.median(times) * 1e6

    ends = list(path[1:])
    medians = interleaved({
        'motion': run_motion,
        'end_pose_fast': lambda: np.median(per_call_us(checker.check, ends, len(ends))),
        'end_pose_numpy': lambda: np.median(per_call_us(lambda p: check_poses(manip, p, thr),
                                                        ends[:100], 100)),
    }, s.repeat)
    step = median(medians['motion'])
    end_fast = median(medians['end_pose_fast'])
    every = np.concatenate(motion_times)
    return {
        'figures': {'motion_step_us_median': step,
                    'motion_step_us_p99': float(np.percentile(every, 99)),
                    'ratio_to_fast_end_pose_check': step / end_fast},
        'baseline': {'end_pose_fast_check_us_median': end_fast,
                     'end_pose_numpy_check_us_median': median(medians['end_pose_numpy'])},
        'meets_goal': bool(step <= 100.0 and step <= 5.0 * end_fast),
        'details': {'steps': s.motion_steps, 'repetitions': s.repeat,
                    'first_call_incl_compile_s': compile_s,
                    'vetoed_steps_per_repetition': vetoes,
                    'path': 'SAFE_POSE, x/z +-0.1 m, phi_x/phi_z +-0.05 rad, 1 kHz steps'},
    }


def row6(ctx) -> dict:
    from ..kernels.check_layout import O_BITS
    try:
        workspace = importlib.import_module('cdpm_twin.analyses.workspace')
        sweep, box_grid = workspace.sweep_workspace, workspace.box_grid
        default_bounds = workspace.default_bounds
    except (ImportError, AttributeError) as error:
        sweep = None
        reason = f'cdpm_twin.analyses.workspace not usable ({error})'
    manip, thr, checker, s = ctx['manipulator'], ctx['thresholds'], ctx['checker'], ctx['s']
    if sweep is not None:
        grid = box_grid(default_bounds(manip), s.workspace_resolution_m)
        strokes = workspace.stroke_grid(manip, 9)
        positions = grid.positions().reshape(-1, 3)
    else:
        axis = np.arange(0.0, 10.0 + 1e-9, s.workspace_resolution_m)
        positions = np.stack(np.meshgrid(axis, axis, np.arange(0.0, 8.0 + 1e-9,
                                         s.workspace_resolution_m), indexing='ij'),
                             -1).reshape(-1, 3)
        strokes = np.linspace(manip.stroke_min_m, manip.stroke_max_m, 9)
    poses = np.zeros((len(positions), len(strokes), 7))
    poses[..., 0:3] = positions[:, None, :]
    poses[..., 6] = strokes
    poses = poses.reshape(-1, 7)
    out = {}

    def timed(function):
        start = time.perf_counter()
        value = function()
        return time.perf_counter() - start, value

    with numba_threads(1):
        kernel = 'simd' if ctx.get('simd', True) else 'per_pose'
        fast_s, rows = timed(lambda: checker.check_rows(poses, kernel=kernel))
        verdict_s, safe = timed(lambda: checker.safe_batch(poses, kernel=kernel))
    figures = {'fast_batch_poses_per_s': len(poses) / fast_s,
               'verdict_only_batch_poses_per_s': len(poses) / verdict_s}
    baseline = {}
    details = {'kernel': kernel, 'poses': len(poses), 'resolution_m': s.workspace_resolution_m,
               'strokes': len(strokes), 'orientations': 1,
               'safe_fraction': float(np.mean(safe))}
    if sweep is not None:
        sweep_s, result = timed(lambda: sweep(manip, grid, strokes=strokes, thresholds=thr))
        baseline['workspace_sweep_workspace_numpy_poses_per_s'] = len(poses) / sweep_s
        reference = result.flags['safe'].reshape(-1)
        details['fast_safe_agrees_with_sweep'] = bool(np.array_equal(
            reference, rows[:, O_BITS] == 0) and np.array_equal(reference, safe))
    else:
        details['note'] = reason + '; fast batch check on a plain grid instead'
    out.update({'figures': figures, 'baseline': baseline, 'meets_goal': None,
                'details': details})
    return out
