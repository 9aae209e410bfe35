"""A workspace sweep cut into chunks that are checked independently and reduced to maps.

A sweep (`SweepSpec`) is every position of a `workspace.Grid` (O2 in CS1, m) x every
orientation of a set (phi_x, phi_y, phi_z, rad) x every stroke of a grid (s23, m), judged by
the criteria of `workspace.WORKSPACE_CRITERIA` with the compiled check
(`fast_checker.FastChecker.check_rows`; verdict bits equal to `safety.check_poses`'s).

A chunk is a block of positions x a block of orientations, all strokes. `check_chunk`
returns no per-pose rows, only what the reduction needs (per criterion c):

- stroke_bits[c, o, p] (uint64): bit k set iff the pose (position p, orientation o, stroke
  k) passes c: every fixed-stroke and the adjustable constant-orientation workspace
  (kept only with `per_orientation_maps`, it is (no, npos) words);
- all_orientation_bits[c, p]: the AND of stroke_bits over the orientations: bit k set iff
  EVERY orientation passes at stroke k (the total orientation workspace at a fixed stroke;
  != 0: one stroke serves every orientation);
- orientations_passing[c, p]: how many orientations pass at SOME stroke (== no: the total
  orientation workspace when the stroke may differ per orientation);
- pose_counts[c, o, k]: passing poses per orientation and stroke.

The reductions (AND, sum, placement) are associative and exact, so any chunking and any
order of completion give the same integers as the serial sweep (`run_serial`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import time
import uuid

import numpy as np

from ..analyses.redundancy import _CompiledFigures, stroke_margins
from ..analyses.workspace import WORKSPACE_CRITERIA, Grid, WorkspaceSweep
from ..kernels.check_layout import (BIT_COLLISION, BIT_FORCE_CLOSURE, BIT_JACOBIAN, BIT_LIMIT,
                                    BIT_WRENCH, O_BITS)
from ..kernels.fast_checker import FastChecker
from ..model.manipulator import Manipulator
from ..model.safety import SafetyThresholds

# verdict bits (check_layout.BIT_*) whose absence makes each criterion pass
CRITERION_BITS = {
    'within_limits': BIT_LIMIT,
    'collision_free': BIT_COLLISION,
    'jacobian_regular': BIT_JACOBIAN,
    'force_closed': BIT_FORCE_CLOSURE,
    'wrench_feasible': BIT_WRENCH,
    'collision_free_force_closed': BIT_COLLISION | BIT_FORCE_CLOSURE,
    'safe': BIT_LIMIT | BIT_COLLISION | BIT_JACOBIAN | BIT_FORCE_CLOSURE | BIT_WRENCH,
}
assert tuple(CRITERION_BITS) == WORKSPACE_CRITERIA

# Poses per chunk: ~0.5 s of the per-pose kernel on one core (67,000 poses/s), ~35 MB of
# packed rows; Dask's own cost per task (a few ms, doc/benchmarks.md) is then ~1 %.
DEFAULT_CHUNK_POSES = 32768
MAX_STROKES = 64        # one bit per stroke in a uint64 word


@dataclasses.dataclass(frozen=True, eq=False)
class SweepSpec:
    """One sweep: grid positions x orientations (no, 3) rad x strokes (ns,) m.

    per_orientation_maps: keep each orientation's per-position stroke bits (the
    constant-orientation workspaces; (7, no, npos) words) and best stroke; off for a large
    orientation set, where only the all-orientation reductions are kept. key: names the
    spec's compiled checker in a worker's cache (unique per spec)."""

    manipulator: Manipulator
    thresholds: SafetyThresholds
    grid: Grid
    orientations: np.ndarray
    strokes: np.ndarray
    per_orientation_maps: bool = True
    label: str = ''
    key: str = dataclasses.field(default_factory=lambda: uuid.uuid4().hex)

    def __post_init__(self):
        orientations = np.atleast_2d(np.asarray(self.orientations, dtype=float))
        strokes = np.atleast_1d(np.asarray(self.strokes, dtype=float))
        if orientations.ndim != 2 or orientations.shape[1] != 3 or len(orientations) == 0 \
                or not np.all(np.isfinite(orientations)):
            raise ValueError(f'orientations: expected finite (no, 3) rad, got shape '
                             f'{orientations.shape}')
        if strokes.ndim != 1 or not 1 <= len(strokes) <= MAX_STROKES \
                or not np.all(np.isfinite(strokes)):
            raise ValueError(f'strokes: expected 1..{MAX_STROKES} finite values (m), got '
                             f'{strokes.shape}')
        object.__setattr__(self, 'orientations', orientations)
        object.__setattr__(self, 'strokes', strokes)

    @property
    def position_count(self) -> int:
        return self.grid.size

    @property
    def pose_count(self) -> int:
        return self.grid.size * len(self.orientations) * len(self.strokes)


@dataclasses.dataclass(frozen=True)
class Chunk:
    """Positions [p0, p1) (flat C-order index of the grid) x orientations [o0, o1)."""

    p0: int
    p1: int
    o0: int
    o1: int

    def pose_count(self, stroke_count: int) -> int:
        return (self.p1 - self.p0) * (self.o1 - self.o0) * stroke_count


def plan_chunks(spec: SweepSpec, chunk_poses: int = DEFAULT_CHUNK_POSES) -> list[Chunk]:
    """Chunks of about chunk_poses poses (at least one position x one orientation x all
    strokes) covering the sweep exactly once."""
    chunk_poses = int(chunk_poses)
    if chunk_poses < 1:
        raise ValueError(f'chunk_poses: must be >= 1, got {chunk_poses}')
    no, ns, npos = len(spec.orientations), len(spec.strokes), spec.position_count
    orientation_block = min(no, max(1, chunk_poses // ns))
    position_block = max(1, chunk_poses // (orientation_block * ns))
    return [Chunk(p0, min(p0 + position_block, npos), o0, min(o0 + orientation_block, no))
            for p0 in range(0, npos, position_block)
            for o0 in range(0, no, orientation_block)]


# one compiled checker per spec and process (a worker checks many chunks of one spec)
_CHECKERS: dict[str, FastChecker] = {}


def _checker(spec: SweepSpec) -> FastChecker:
    checker = _CHECKERS.get(spec.key)
    if checker is None:
        if len(_CHECKERS) >= 16:
            _CHECKERS.clear()
        checker = _CHECKERS[spec.key] = FastChecker(spec.manipulator, spec.thresholds)
    return checker


@contextlib.contextmanager
def _one_numba_thread():
    """One numba thread: a chunk is one core's work (the workers are the parallelism), and
    the threaded kernels would need a compile of their own."""
    import numba
    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(previous)


def chunk_poses_array(spec: SweepSpec, chunk: Chunk) -> np.ndarray:
    """(|P|, |O|, ns, 7) poses of a chunk."""
    index = np.arange(chunk.p0, chunk.p1)
    ix, iy, iz = np.unravel_index(index, spec.grid.shape)
    orientations = spec.orientations[chunk.o0:chunk.o1]
    poses = np.empty((len(index), len(orientations), len(spec.strokes), 7))
    poses[..., 0] = spec.grid.x[ix][:, None, None]
    poses[..., 1] = spec.grid.y[iy][:, None, None]
    poses[..., 2] = spec.grid.z[iz][:, None, None]
    poses[..., 3:6] = orientations[None, :, None, :]
    poses[..., 6] = spec.strokes
    return poses


def check_chunk(spec: SweepSpec, chunk: Chunk, kernel: str = 'per_pose') -> dict:
    """Check one chunk and reduce it (module docstring). kernel: 'per_pose' (default) or
    'simd' (`FastChecker.check_rows`). Runs on a Dask worker or in this process."""
    started = time.perf_counter()
    poses = chunk_poses_array(spec, chunk)
    n_p, n_o, ns = poses.shape[:3]
    checker = _checker(spec)
    with _one_numba_thread():
        rows = checker.check_rows(poses.reshape(-1, 7), kernel=kernel)
    bits = rows[:, O_BITS].astype(np.int64).reshape(n_p, n_o, ns)
    weights = np.left_shift(np.uint64(1), np.arange(ns, dtype=np.uint64))
    n_c = len(WORKSPACE_CRITERIA)
    stroke_bits = np.empty((n_c, n_o, n_p), dtype=np.uint64)
    pose_counts = np.empty((n_c, n_o, ns), dtype=np.int64)
    for c, mask in enumerate(CRITERION_BITS.values()):
        passed = (bits & mask) == 0                             # (P, O, S)
        # distinct powers of two: the sum is the bitwise OR, exact in uint64
        stroke_bits[c] = (passed.astype(np.uint64) * weights).sum(axis=-1).T
        pose_counts[c] = passed.sum(axis=0)
    result = {
        'chunk': chunk,
        'all_orientation_bits': np.bitwise_and.reduce(stroke_bits, axis=1),
        'orientations_passing': (stroke_bits != 0).sum(axis=1).astype(np.int32),
        'pose_counts': pose_counts,
        'stroke_bits': None,
        'best_stroke': None,
        'redo_count': int(checker.last_redo_count),
    }
    if spec.per_orientation_maps:
        figures = checker.rows_to_dict(rows, (n_p, n_o, ns))
        score = stroke_margins(_CompiledFigures(
            thresholds=checker.thresholds, min_clearance_m=figures['min_clearance_m'],
            force_closure_margin=figures['force_closure_margin'],
            sigma_min=figures['sigma_min'], wrench_feasible=figures['wrench_feasible'],
            limit_violation=figures['limit'], safe=figures['safe'])).score
        result['stroke_bits'] = stroke_bits
        result['best_stroke'] = np.argmax(score, axis=-1).T.astype(np.int8)
    result['compute_s'] = time.perf_counter() - started     # on the worker (bench: overhead)
    return result


class SweepReduction:
    """Accumulates chunk results of one spec into the whole sweep's maps (exact integers)."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        n_c, no, ns = len(WORKSPACE_CRITERIA), len(spec.orientations), len(spec.strokes)
        npos = spec.position_count
        full = np.uint64((1 << ns) - 1) if ns < 64 else np.uint64(2 ** 64 - 1)
        self.all_orientation_bits = np.full((n_c, npos), full, dtype=np.uint64)
        self.orientations_passing = np.zeros((n_c, npos), dtype=np.int32)
        self.pose_counts = np.zeros((n_c, no, ns), dtype=np.int64)
        self.stroke_bits = (np.zeros((n_c, no, npos), dtype=np.uint64)
                            if spec.per_orientation_maps else None)
        self.best_stroke = (np.zeros((no, npos), dtype=np.int8)
                            if spec.per_orientation_maps else None)
        self.covered = np.zeros((no, npos), dtype=bool)
        self.redo_count = 0
        self.compute_s = 0.0        # summed over the chunks, where they ran

    def add(self, result: dict) -> None:
        ch = result['chunk']
        if self.covered[ch.o0:ch.o1, ch.p0:ch.p1].any():
            raise ValueError(f'chunk {ch} reduced twice')
        self.covered[ch.o0:ch.o1, ch.p0:ch.p1] = True
        self.all_orientation_bits[:, ch.p0:ch.p1] &= result['all_orientation_bits']
        self.orientations_passing[:, ch.p0:ch.p1] += result['orientations_passing']
        self.pose_counts[:, ch.o0:ch.o1] += result['pose_counts']
        if self.stroke_bits is not None:
            self.stroke_bits[:, ch.o0:ch.o1, ch.p0:ch.p1] = result['stroke_bits']
            self.best_stroke[ch.o0:ch.o1, ch.p0:ch.p1] = result['best_stroke']
        self.redo_count += result['redo_count']
        self.compute_s += result['compute_s']

    def finish(self, seconds: float = 0.0) -> 'SweepMaps':
        if not self.covered.all():
            raise ValueError(f'sweep {self.spec.label!r}: {int((~self.covered).sum())} '
                             '(orientation, position) pairs never checked')
        return SweepMaps(self.spec, self.all_orientation_bits, self.orientations_passing,
                         self.pose_counts, self.stroke_bits, self.best_stroke, seconds,
                         self.compute_s)


@dataclasses.dataclass(frozen=True, eq=False)
class SweepMaps:
    """The reduced sweep (module docstring); positions flat in the grid's C order."""

    spec: SweepSpec
    all_orientation_bits: np.ndarray     # (7, npos) uint64
    orientations_passing: np.ndarray     # (7, npos) int32
    pose_counts: np.ndarray              # (7, no, ns) int64
    stroke_bits: np.ndarray | None       # (7, no, npos) uint64
    best_stroke: np.ndarray | None       # (no, npos) int8: index of the best-score stroke
    seconds: float = 0.0                 # wall time of the run (of all specs run together)
    compute_s: float = 0.0               # time in check_chunk, summed over the chunks

    def _grid_shaped(self, flat: np.ndarray) -> np.ndarray:
        return flat.reshape(flat.shape[:-1] + self.spec.grid.shape)

    def flags(self, criterion: str) -> np.ndarray:
        """(no, nx, ny, nz, ns) bool, as `WorkspaceSweep.flags[criterion]`."""
        if self.stroke_bits is None:
            raise ValueError('flags: the sweep kept no per-orientation maps')
        words = self.stroke_bits[WORKSPACE_CRITERIA.index(criterion)]
        k = np.arange(len(self.spec.strokes), dtype=np.uint64)
        passed = ((words[..., None] >> k) & np.uint64(1)).astype(bool)     # (no, npos, ns)
        return passed.reshape((len(words),) + self.spec.grid.shape + (len(k),))

    # -- total orientation workspace: positions where every orientation passes ---------------
    def total_fixed(self, criterion: str, stroke_index: int) -> np.ndarray:
        """(nx, ny, nz) bool: every orientation passes at strokes[stroke_index]."""
        words = self.all_orientation_bits[WORKSPACE_CRITERIA.index(criterion)]
        return self._grid_shaped(((words >> np.uint64(stroke_index)) & np.uint64(1))
                                 .astype(bool))

    def total_one_stroke(self, criterion: str) -> np.ndarray:
        """(nx, ny, nz) bool: one stroke of the grid serves every orientation."""
        return self._grid_shaped(self.all_orientation_bits[
            WORKSPACE_CRITERIA.index(criterion)] != 0)

    def total_adjustable(self, criterion: str) -> np.ndarray:
        """(nx, ny, nz) bool: every orientation passes at some stroke (may differ per
        orientation)."""
        return self._grid_shaped(self.orientations_passing[
            WORKSPACE_CRITERIA.index(criterion)] == len(self.spec.orientations))

    def total_orientation_volumes(self, z_range=None) -> dict:
        """Per criterion, the total orientation workspace's volume (m^3, trapezoidal as
        `WorkspaceSweep.volume`): {'fixed_m3': (ns,), 'best_fixed_m3', 'best_fixed_stroke_m',
        'one_stroke_m3', 'adjustable_m3', 'box_m3'} and node counts of the same sets."""
        grid = self.spec.grid
        w = grid.weights(z_range)
        cell = grid.cell_volume_m3
        out = {}
        for c in WORKSPACE_CRITERIA:
            fixed_masks = [self.total_fixed(c, k) for k in range(len(self.spec.strokes))]
            fixed = np.array([float(np.sum(w[m])) * cell for m in fixed_masks])
            best = int(np.argmax(fixed))
            one, adj = self.total_one_stroke(c), self.total_adjustable(c)
            out[c] = {'fixed_m3': fixed, 'best_fixed_m3': float(fixed[best]),
                      'best_fixed_stroke_m': float(self.spec.strokes[best]),
                      'one_stroke_m3': float(np.sum(w[one])) * cell,
                      'adjustable_m3': float(np.sum(w[adj])) * cell,
                      'box_m3': grid.box_volume_m3(z_range),
                      'fixed_nodes': [int(m.sum()) for m in fixed_masks],
                      'one_stroke_nodes': int(one.sum()), 'adjustable_nodes': int(adj.sum())}
        return out

    def workspace_sweep(self) -> 'ReducedWorkspaceSweep':
        """The constant-orientation workspaces as a `workspace.WorkspaceSweep` (flags from
        the stroke bits; the best stroke from the reduced index)."""
        spec = self.spec
        return ReducedWorkspaceSweep(
            spec.manipulator.name, spec.grid, spec.orientations, spec.strokes,
            {c: self.flags(c) for c in WORKSPACE_CRITERIA}, None, self.seconds,
            best_stroke_index=self._grid_shaped(self.best_stroke))


@dataclasses.dataclass(frozen=True)
class ReducedWorkspaceSweep(WorkspaceSweep):
    """A WorkspaceSweep without per-pose scores: best_stroke_index (no, nx, ny, nz) is the
    stroke with the largest redundancy score, computed where the poses were checked."""

    best_stroke_index: np.ndarray | None = None

    def best_stroke(self) -> np.ndarray:
        best = self.strokes[self.best_stroke_index.astype(int)]
        return np.where(self.adjustable('safe'), best, np.nan)


def run_serial(specs, chunk_poses: int = DEFAULT_CHUNK_POSES, kernel: str = 'per_pose',
               progress=None) -> list[SweepMaps]:
    """Every chunk of every spec in this process, in order: the reference for the
    distributed run (`dask_runner.run_sweeps`). progress(done_poses, total_poses)."""
    specs = list(specs)
    plans = [plan_chunks(s, chunk_poses) for s in specs]
    total = sum(s.pose_count for s in specs)
    done = 0
    maps = []
    for spec, plan in zip(specs, plans):
        started = time.monotonic()
        reduction = SweepReduction(spec)
        for chunk in plan:
            reduction.add(check_chunk(spec, chunk, kernel))
            done += chunk.pose_count(len(spec.strokes))
            if progress is not None:
                progress(done, total)
        maps.append(reduction.finish(time.monotonic() - started))
    return maps
