"""`FastChecker`: the compiled full safety check of `safety.check_poses` for one manipulator and
one set of thresholds, as a Python object.

It packs the manipulator's geometry and thresholds once and calls the kernels of `fast_check`
(the per-pose stages and entry kernels) or, with `kernel='simd'`, of `batch_check`:
`check(pose) -> FastResult`, `check_with_motion_figures(pose)` (also the end-pose figures the
motion check shares, doc/design.md §8.4), `check_batch(poses)` (dict of arrays),
`check_rows(poses)` (packed rows), `safe_batch(poses)`, `safe(pose)` and `actuator_rates`.
m = 8 cables; m, rad and N as in `check_poses`. `warm_up()` compiles (or loads) the kernels.
"""
from __future__ import annotations

import numba
import numpy as np

from ..model.collision import collision_model
from ..model.manipulator import Manipulator
from ..model.pose import as_pose_batch
from ..model.safety import CRITERIA, SafetyThresholds
from . import fast_check
from .check_layout import (BIT_WRENCH, G_AXIS, G_COLUMN, G_COM2, G_COM3, G_EXT, G_FRAME, G_GRAV,
                           G_LMAX, G_LMIN, G_LOCAL, G_MASS2, G_MASS3, G_SIZE, G_SMAX, G_SMIN,
                           G_THR_CLEAR, G_THR_FC, G_THR_SIGMA, G_TMAX, G_TMIN, G_UPPER, M_CABLES,
                           O_BITS, O_CLEAR, O_FALLBACK, O_FEASIBLE, O_TAU, O_ZETA, ROW_FIELDS)
from .fast_check import (CHUNK_POSES, check_many, check_many_parallel, check_one,
                         check_one_with_motion_figures, rates_one, safe_many,
                         safe_many_parallel, safe_one)
from .fast_result import FastResult
from .motion_layout import raw_size
from .numba_cache import compile_notice

__all__ = ['FastChecker', 'FastResult', 'warm_up']

# what a cold compile of a threaded batch variant takes (quoted on stderr at its first use)
EXPECTED_THREADED_COMPILE = 'about 1 min'


def _serial(count: int) -> bool:
    """One thread for small batches or when numba is set to one thread (the parallel
    kernels are compiled only when first used)."""
    return count <= 2 * CHUNK_POSES or numba.get_num_threads() == 1


class FastChecker:
    """The compiled safety check for one manipulator (m = 8) and one set of thresholds.

    external_wrench: optional constant (6,) [N; N m about O2, CS1] added to gravity, as
    `check_poses(..., external_wrench=...)`.
    """

    def __init__(self, manipulator: Manipulator, thresholds: SafetyThresholds | None = None,
                 external_wrench=None):
        if manipulator.cable_count != M_CABLES:
            raise ValueError(f'FastChecker: needs m = 8 cables, the manipulator '
                             f"'{manipulator.name}' has {manipulator.cable_count}")
        self.manipulator = manipulator
        self.thresholds = thresholds or SafetyThresholds()
        model = collision_model(manipulator)
        self.pair_names = model.pair_names
        geo = np.zeros(G_SIZE)
        geo[G_FRAME:G_FRAME + 24] = manipulator.frame_points_m.ravel()
        geo[G_LOCAL:G_LOCAL + 24] = manipulator.anchors_local_m.ravel()
        geo[G_UPPER:G_UPPER + 8] = manipulator.upper_mask
        geo[G_AXIS:G_AXIS + 3] = manipulator.prismatic_axis
        geo[G_COM2:G_COM2 + 3] = manipulator.com_body2_m
        geo[G_COM3:G_COM3 + 3] = manipulator.com_body3_m
        geo[G_MASS2] = manipulator.mass_body2_kg
        geo[G_MASS3] = manipulator.mass_body3_kg
        geo[G_GRAV:G_GRAV + 3] = manipulator.gravity_mps2
        geo[G_COLUMN] = manipulator.column_length_m
        geo[G_SMIN] = manipulator.stroke_min_m
        geo[G_SMAX] = manipulator.stroke_max_m
        geo[G_LMIN] = manipulator.cable_length_min_m
        geo[G_LMAX] = manipulator.cable_length_max_m
        geo[G_TMIN] = manipulator.tension_min_n
        geo[G_TMAX] = manipulator.tension_max_n
        geo[G_THR_CLEAR] = self.thresholds.clearance_min_m
        geo[G_THR_SIGMA] = self.thresholds.sigma_min_threshold
        geo[G_THR_FC] = self.thresholds.force_closure_margin_min
        self.external_wrench = None
        if external_wrench is not None:
            ext = np.asarray(external_wrench, dtype=float)
            if ext.shape != (6,) or not np.all(np.isfinite(ext)):
                raise ValueError('external_wrench: expected 6 finite numbers')
            geo[G_EXT:G_EXT + 6] = ext
            self.external_wrench = ext
        self._geo = geo
        self._segs = np.array(model.platform_segments, dtype=np.int64).reshape(-1, 2)
        self._pairs = np.stack([model.pair_first, model.pair_second], axis=1).astype(np.int64)
        self._rsum = np.array(model.pair_radius_sum_m, dtype=float)
        self.width = O_CLEAR + len(self.pair_names)
        self.sweeps = 8             # most Jacobi sweeps of the SIMD kernel (batch_check)
        self.last_redo_count = 0

    # -- one pose ---------------------------------------------------------------------------
    def check_row(self, pose) -> np.ndarray:
        """The packed result row of one pose (no reference fallback applied)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f'pose: expected shape (7,), got {pose.shape}')
        row = np.empty(self.width)
        if check_one(pose, self._geo, self._segs, self._pairs, self._rsum, row) != 0:
            raise ValueError('pose: contains NaN or inf')
        return row

    def check(self, pose) -> FastResult:
        """Every figure of the safety check of one pose (7,)."""
        row = self.check_row(pose)
        if row[O_FALLBACK]:
            self._reference_tensions(np.asarray(pose, dtype=float)[None], row[None])
        return FastResult(row, self.thresholds)

    def check_with_motion_figures(self, pose) -> tuple[FastResult, np.ndarray]:
        """`check(pose)` and, from the same evaluation, the pose's raw figures for the motion
        check (`MotionChecker.check(..., end_figures=...)`; layout `motion_layout`): the
        command check evaluates its end pose once (doc/design.md §8.4)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f'pose: expected shape (7,), got {pose.shape}')
        row = np.empty(self.width)
        raw = np.empty(raw_size(len(self.pair_names), M_CABLES))
        if check_one_with_motion_figures(pose, self._geo, self._segs, self._pairs, self._rsum,
                                         row, raw) != 0:
            raise ValueError('pose: contains NaN or inf')
        if row[O_FALLBACK]:
            self._reference_tensions(pose[None], row[None])
        return FastResult(row, self.thresholds), raw

    def actuator_rates(self, pose, pose_rate) -> np.ndarray:
        """q dot (9,), m/s, of the pose X (7,) moving at X dot (7,) (m/s, Euler-angle rates
        rad/s, m/s): `kinematics.actuator_rates` compiled (~1 us instead of ~150 us)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        pose_rate = np.ascontiguousarray(pose_rate, dtype=np.float64)
        if pose.shape != (7,) or pose_rate.shape != (7,):
            raise ValueError(f'pose, pose_rate: expected shapes (7,), got {pose.shape}, '
                             f'{pose_rate.shape}')
        out = np.empty(9)
        rates_one(pose, pose_rate, self._geo, out)
        return out

    # -- batches ----------------------------------------------------------------------------
    def check_rows(self, poses, kernel: str = 'auto', out: np.ndarray | None = None
                   ) -> np.ndarray:
        """Packed rows (P, width) of poses (P, 7), reference fallback applied.

        kernel: 'per_pose' (the per-pose kernel in a loop; threaded for large batches when
        numba has more than one thread) or 'auto' (the same), or 'simd' (`batch_check`:
        blocks of poses, vectorised across poses, one thread, ~4x the per-pose loop; the
        rare pose it cannot prove equal to the per-pose result is recomputed per pose). The
        SIMD kernel is optional: its first use on a machine compiles it for minutes (said on
        stderr, `numba_cache.compile_notice`). The figures agree to ~1e-15, not bit for bit.
        `last_redo_count`: poses the SIMD kernel handed to the per-pose kernel.

        out: optional (P, width) float64 C-contiguous writeable array, not overlapping
        poses, that receives the rows (and is returned); a reused buffer spares a batch
        the page faults of a fresh array (~10 % of the SIMD kernel's time at 200,000
        poses). Anything else: ValueError."""
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 7:
            raise ValueError(f'poses: expected shape (P, 7), got {poses.shape}')
        if kernel not in ('auto', 'simd', 'per_pose'):
            raise ValueError(f"kernel: 'auto', 'simd' or 'per_pose', got {kernel!r}")
        count = poses.shape[0]
        if out is None:
            rows = np.empty((count, self.width))
        else:
            if not isinstance(out, np.ndarray) or out.dtype != np.float64 or \
                    out.shape != (count, self.width) or not out.flags.c_contiguous or \
                    not out.flags.writeable:
                raise ValueError(f'out: expected a writeable C-contiguous float64 array of '
                                 f'shape {(count, self.width)}, got '
                                 f'{getattr(out, "shape", None)} '
                                 f'{getattr(out, "dtype", type(out).__name__)}')
            if np.may_share_memory(out, poses):
                raise ValueError('out: overlaps poses')
            rows = out
        args = (poses, self._geo, self._segs, self._pairs, self._rsum, rows)
        self.last_redo_count = 0
        if kernel == 'simd':
            from . import batch_check
            redo = np.zeros(count, dtype=np.uint8)
            with compile_notice(batch_check.check_rows_simd, batch_check.__file__,
                                'the SIMD batch kernel', batch_check.EXPECTED_COMPILE):
                bad, _n = batch_check.check_rows_simd(*args, redo, self.sweeps,
                                                     batch_check.STAGE_OUTPUT)
            if bad < 0:
                again = np.flatnonzero(redo)
                self.last_redo_count = int(again.size)
                if again.size:
                    sub = np.empty((again.size, self.width))
                    check_many(poses[again], self._geo, self._segs, self._pairs,
                               self._rsum, sub)
                    rows[again] = sub
        elif _serial(count):
            bad = check_many(*args)
        else:
            with compile_notice(check_many_parallel, fast_check.__file__,
                                'the threaded per-pose batch kernel', EXPECTED_THREADED_COMPILE):
                bad = check_many_parallel(*args)
        if bad >= 0:
            raise ValueError(f'poses: contains NaN or inf (first at pose {bad})')
        fallback = np.flatnonzero(rows[:, O_FALLBACK] != 0.0)
        if fallback.size:
            sub = rows[fallback]
            self._reference_tensions(poses[fallback], sub)
            rows[fallback] = sub
        return rows

    def check_batch(self, poses) -> dict:
        """Every figure for poses (..., 7): a dict of arrays with leading shape `...`:
        q, clearance_m, min_clearance_m, sigma_min, condition_number, force_closure_margin,
        force_closure_rank, tensions_n, prismatic_force_n, wrench_feasible, stroke_within,
        cable_length_within, reference_fallback, verdict_bits, and one bool array per
        criterion (limit, collision, jacobian_singular, force_closure_singular,
        wrench_infeasible) plus safe."""
        poses = as_pose_batch(poses)
        batch = poses.shape[:-1]
        rows = self.check_rows(poses.reshape(-1, 7))
        return self.rows_to_dict(rows, batch)

    def rows_to_dict(self, rows: np.ndarray, batch=None) -> dict:
        batch = (rows.shape[0],) if batch is None else tuple(batch)
        out = {}
        for name, (start, size) in ROW_FIELDS.items():
            part = rows[:, start:start + size]
            out[name] = part.reshape(batch + ((size,) if size > 1 else ()))
        out['clearance_m'] = rows[:, O_CLEAR:].reshape(batch + (rows.shape[1] - O_CLEAR,))
        for name in ('wrench_feasible', 'stroke_within', 'cable_length_within',
                     'reference_fallback'):
            out[name] = out[name] != 0.0
        out['force_closure_rank'] = out['force_closure_rank'].astype(int)
        bits = out['verdict_bits'].astype(np.int64)
        out['verdict_bits'] = bits
        for k, criterion in enumerate(CRITERIA):
            out[criterion] = (bits >> k & 1).astype(bool)
        out['safe'] = bits == 0
        return out

    def safe_batch(self, poses, kernel: str = 'auto') -> np.ndarray:
        """(...) bool: safe poses. kernel 'auto'/'per_pose': the verdict only, per pose
        (stops at the first failed criterion); 'simd': the full SIMD check (faster on large
        batches, see `check_rows`)."""
        poses = as_pose_batch(poses)
        batch = poses.shape[:-1]
        flat = np.ascontiguousarray(poses.reshape(-1, 7))
        if kernel == 'simd':
            return (self.check_rows(flat, kernel='simd')[:, O_BITS] == 0).reshape(batch)
        if kernel not in ('auto', 'per_pose'):
            raise ValueError(f"kernel: 'auto', 'simd' or 'per_pose', got {kernel!r}")
        out = np.empty(flat.shape[0], dtype=np.int8)
        if _serial(flat.shape[0]):
            safe_many(flat, self._geo, self._segs, self._pairs, self._rsum, out)
        else:
            with compile_notice(safe_many_parallel, fast_check.__file__,
                                'the threaded per-pose verdict kernel', EXPECTED_THREADED_COMPILE):
                safe_many_parallel(flat, self._geo, self._segs, self._pairs, self._rsum, out)
        if np.any(out < 0):
            raise ValueError(f'poses: contains NaN or inf (first at pose '
                             f'{int(np.flatnonzero(out < 0)[0])})')
        undecided = np.flatnonzero(out == 2)
        if undecided.size:
            out[undecided] = self.check_rows(flat[undecided])[:, O_BITS] == 0
        return (out == 1).reshape(batch)

    def safe(self, pose) -> bool:
        """The verdict of one pose (7,) only (stops at the first failed criterion)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f'pose: expected shape (7,), got {pose.shape}')
        verdict = safe_one(pose, self._geo, self._segs, self._pairs, self._rsum)
        if verdict < 0:
            raise ValueError('pose: contains NaN or inf')
        if verdict == 2:
            return self.check(pose).safe
        return verdict == 1

    def _reference_tensions(self, poses: np.ndarray, rows: np.ndarray) -> None:
        """rank(A) < 6: tensions, zeta_9 and feasibility from check_poses (NNLS fallback)."""
        from ..model.safety import check_poses
        report = check_poses(self.manipulator, poses, self.thresholds,
                             None if self.external_wrench is None else
                             np.broadcast_to(self.external_wrench, (len(poses), 6)))
        rows[:, O_TAU:O_TAU + 8] = report.tensions_n
        rows[:, O_ZETA] = report.prismatic_force_n
        rows[:, O_FEASIBLE] = report.wrench_feasible
        bits = rows[:, O_BITS].astype(np.int64) & ~BIT_WRENCH
        bits |= np.where(report.wrench_feasible, 0, BIT_WRENCH)
        rows[:, O_BITS] = bits


def warm_up(manipulator: Manipulator | None = None, parallel: bool = False,
            simd: bool = False) -> float:
    """Compile (or load from the cache) the per-pose kernels (with parallel, also their
    threaded batch variants; with simd, the SIMD batch kernel); returns the seconds it took."""
    import time
    from ..model.manipulator import thesis_manipulator
    start = time.perf_counter()
    checker = FastChecker(manipulator or thesis_manipulator())
    pose = np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 2.0])
    checker.check(pose)
    checker.check_with_motion_figures(pose)
    checker.check_rows(pose[None])
    checker.safe_batch(pose[None])
    checker.safe(pose)
    checker.actuator_rates(pose, np.zeros(7))
    if simd:
        checker.check_rows(np.repeat(pose[None], 32, axis=0), kernel='simd')
    if parallel and numba.config.NUMBA_NUM_THREADS > 1:
        many = np.repeat(pose[None], 4 * CHUNK_POSES, axis=0)   # above _serial's limit
        checker.check_rows(many)
        checker.safe_batch(many)
    return time.perf_counter() - start
