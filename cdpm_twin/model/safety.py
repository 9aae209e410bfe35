"""The one safety check: limits, self-collision, both singularities and wrench feasibility.

`check_poses` evaluates a batch of poses (..., 7) and returns a `SafetyReport` of arrays;
`SafetyReport.reasons(index)` lists every failed criterion of one pose with its figures.
Criteria (a pose is safe when none fails):
- limit: stroke s23 outside [stroke_min, stroke_max]; a cable length outside
  [cable_length_min, cable_length_max];
- collision: a pair's clearance eps <= clearance_min_m (eps = delta - rho_i - rho_j);
- jacobian_singular: sigma_min(J) <= sigma_min_threshold (J of `kinematics.jacobian_twist`);
- force_closure_singular: the exact force-closure margin <= force_closure_margin_min;
- wrench_infeasible: no tensions within [tension_min, tension_max] balance the gravity wrench
  of both bodies plus the optional external wrench.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .collision import Clearances, clearances, collision_model
from .kinematics import (inverse_kinematics, jacobian_conditioning, jacobian_twist,
                         structure_matrix, PoseKinematics)
from .loads import gravity_wrenches, prismatic_joint_force
from .manipulator import Manipulator
from .pose import as_batch
from .statics import distribute_tensions, force_closure

CRITERIA = ('limit', 'collision', 'jacobian_singular', 'force_closure_singular',
            'wrench_infeasible')


@dataclasses.dataclass(frozen=True)
class SafetyThresholds:
    """Where the safety check draws its lines (defaults: thesis listing 4.1's 1e-3)."""

    clearance_min_m: float = 0.0          # collision iff eps <= this, m
    sigma_min_threshold: float = 1e-3     # Jacobian-singular iff sigma_min(J) <= this
    force_closure_margin_min: float = 1e-3  # force-closure singular iff margin <= this

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f'SafetyThresholds.{field.name}: must be a finite number, '
                                 f'got {value!r}')
        if self.sigma_min_threshold < 0:
            raise ValueError('SafetyThresholds.sigma_min_threshold: must be >= 0')


@dataclasses.dataclass(frozen=True)
class SafetyReport:
    """Every figure of the safety check for a batch of poses (leading shape `...`)."""

    manipulator: Manipulator
    thresholds: SafetyThresholds
    kinematics: PoseKinematics
    clearances: Clearances
    sigma_min: np.ndarray                 # (...)
    condition_number: np.ndarray          # (...)
    force_closure_margin: np.ndarray      # (...) in [-1, 1], > 0 iff force-closed
    tensions_n: np.ndarray                # (..., m), NaN where infeasible
    prismatic_force_n: np.ndarray         # (...) zeta_9, NaN where infeasible
    wrench_feasible: np.ndarray           # (...) bool
    stroke_within: np.ndarray             # (...) bool
    cable_length_within: np.ndarray       # (..., m) bool

    @property
    def actuator_positions(self) -> np.ndarray:
        return self.kinematics.actuator_positions

    @property
    def limit_violation(self) -> np.ndarray:
        return ~self.stroke_within | ~np.all(self.cable_length_within, axis=-1)

    @property
    def colliding_pairs(self) -> np.ndarray:
        """(..., n_pairs) bool: pairs whose clearance is at or below the threshold."""
        return self.clearances.clearance_m <= self.thresholds.clearance_min_m

    @property
    def collision(self) -> np.ndarray:
        return np.any(self.colliding_pairs, axis=-1)

    @property
    def min_clearance_m(self) -> np.ndarray:
        return np.min(self.clearances.clearance_m, axis=-1)

    @property
    def jacobian_singular(self) -> np.ndarray:
        return ~(self.sigma_min > self.thresholds.sigma_min_threshold)

    @property
    def force_closure_singular(self) -> np.ndarray:
        return ~(self.force_closure_margin > self.thresholds.force_closure_margin_min)

    @property
    def wrench_infeasible(self) -> np.ndarray:
        return ~self.wrench_feasible

    def failed(self, criterion: str) -> np.ndarray:
        return getattr(self, 'limit_violation' if criterion == 'limit' else criterion)

    @property
    def safe(self) -> np.ndarray:
        bad = np.zeros(self.sigma_min.shape, dtype=bool)
        for criterion in CRITERIA:
            bad |= self.failed(criterion)
        return ~bad

    def reasons(self, index=()) -> list[dict]:
        """Every failed criterion of the pose at `index` (a tuple into the batch), each a dict
        with `criterion`, a human `message` and its `figures`."""
        index = index if isinstance(index, tuple) else (index,)
        manip, thr = self.manipulator, self.thresholds
        out = []
        stroke = float(self.kinematics.poses[index + (6,)])
        if not self.stroke_within[index]:
            out.append({'criterion': 'limit', 'message':
                        f'stroke s23 = {stroke:.6g} m outside [{manip.stroke_min_m:g}, '
                        f'{manip.stroke_max_m:g}] m',
                        'figures': {'limit': 'stroke', 's23_m': stroke,
                                    'min_m': manip.stroke_min_m, 'max_m': manip.stroke_max_m}})
        lengths = self.kinematics.cable_lengths_m[index]
        for k in np.flatnonzero(~self.cable_length_within[index]):
            out.append({'criterion': 'limit', 'message':
                        f'cable_{k + 1} length {lengths[k]:.6g} m outside '
                        f'[{manip.cable_length_min_m:g}, {manip.cable_length_max_m:g}] m',
                        'figures': {'limit': f'cable_{k + 1}_length', 'length_m': float(lengths[k]),
                                    'min_m': manip.cable_length_min_m,
                                    'max_m': manip.cable_length_max_m}})
        if self.collision[index]:
            names = collision_model(manip).pair_names
            eps = self.clearances.clearance_m[index]
            hits = np.flatnonzero(self.colliding_pairs[index])
            hits = hits[np.argsort(eps[hits], kind='stable')]
            pairs = {names[k]: float(eps[k]) for k in hits}
            text = ', '.join(f'{n} (eps = {e:.4g} m)' for n, e in pairs.items())
            out.append({'criterion': 'collision', 'message': f'self-collision: {text}',
                        'figures': {'pairs': pairs, 'clearance_min_m': thr.clearance_min_m}})
        if self.jacobian_singular[index]:
            s = float(self.sigma_min[index])
            out.append({'criterion': 'jacobian_singular', 'message':
                        f'Jacobian singular: sigma_min(J) = {s:.4g} <= {thr.sigma_min_threshold:g}',
                        'figures': {'sigma_min': s, 'threshold': thr.sigma_min_threshold,
                                    'condition_number': float(self.condition_number[index])}})
        if self.force_closure_singular[index]:
            fc = float(self.force_closure_margin[index])
            out.append({'criterion': 'force_closure_singular', 'message':
                        f'force-closure singular: margin {fc:.4g} <= '
                        f'{thr.force_closure_margin_min:g}',
                        'figures': {'margin': fc, 'threshold': thr.force_closure_margin_min}})
        if self.wrench_infeasible[index]:
            out.append({'criterion': 'wrench_infeasible', 'message':
                        f'no feasible tensions in [{manip.tension_min_n:g}, '
                        f'{manip.tension_max_n:g}] N balance the load',
                        'figures': {'tension_min_n': manip.tension_min_n,
                                    'tension_max_n': manip.tension_max_n}})
        return out


def check_poses(manipulator: Manipulator, poses, thresholds: SafetyThresholds | None = None,
                external_wrench=None) -> SafetyReport:
    """Run every safety criterion on poses (..., 7).

    external_wrench: optional (..., 6) [N; N m about O2, CS1], acting on body 2, added to the
    gravity of both bodies. Limit violations are reported, never raised; malformed input
    (NaN, inf, wrong shape) raises ValueError.
    """
    thresholds = thresholds or SafetyThresholds()
    kin = inverse_kinematics(manipulator, poses)
    clear = clearances(manipulator, kin)
    cond = jacobian_conditioning(jacobian_twist(manipulator, kin))
    a = structure_matrix(manipulator, kin)
    closure = force_closure(a)
    w2, w3 = gravity_wrenches(manipulator, kin)
    load = w2 + w3
    if external_wrench is not None:
        load = load + as_batch(external_wrench, 6, 'external_wrench')
    tensions = distribute_tensions(a, load, manipulator.tension_min_n, manipulator.tension_max_n)
    zeta9 = prismatic_joint_force(manipulator, kin, tensions.tensions, w3[..., :3])
    stroke = kin.poses[..., 6]
    lengths = kin.cable_lengths_m
    return SafetyReport(
        manipulator=manipulator, thresholds=thresholds, kinematics=kin, clearances=clear,
        sigma_min=cond.sigma_min, condition_number=cond.condition_number,
        force_closure_margin=closure.margin, tensions_n=tensions.tensions,
        prismatic_force_n=zeta9, wrench_feasible=np.asarray(tensions.feasible),
        stroke_within=(stroke >= manipulator.stroke_min_m) & (stroke <= manipulator.stroke_max_m),
        cable_length_within=(lengths >= manipulator.cable_length_min_m)
        & (lengths <= manipulator.cable_length_max_m))


THRESHOLD_KEYS = tuple(f.name for f in dataclasses.fields(SafetyThresholds))


def thresholds_from_parameters(params: dict, source: str = '') -> SafetyThresholds:
    """SafetyThresholds from a node's ros__parameters mapping (other keys are the node's)."""
    values = {}
    for key in THRESHOLD_KEYS:
        if key in params:
            value = params[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not np.isfinite(value):
                raise ValueError(f"{source + ': ' if source else ''}parameter '{key}': "
                                 f'expected a finite number, got {value!r}')
            values[key] = float(value)
    return SafetyThresholds(**values)


def load_thresholds(path) -> SafetyThresholds:
    """The safety thresholds of a ROS 2 parameter file (params/safety_monitor.yaml)."""
    import yaml

    from .manipulator import ros_parameters
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    return thresholds_from_parameters(ros_parameters(document, str(path)), str(path))
