"""Design studies: which manipulator parameters give the largest workspace, and how much the
adjustable platform gains over the best fixed stroke for each design.

A study file (YAML, see params/design_study_thesis.yaml):

    design_study:
      name: thesis_ring_height_and_stroke
      manipulator: thesis_manipulator.yaml     # relative to the study file, or params/
      combine: grid                            # every combination (or zip: i-th with i-th)
      parameters:                              # name: list of values
        lower_ring_height_m: [3.0, 4.0, 5.0]
        stroke_range_m: [[2.0, 4.0], [1.0, 4.0]]
      sweep:
        resolution_m: 0.5                      # grid spacing of O2, m
        bounds_m: [[0, 10], [0, 10], [0, 8]]   # default: the base manipulator's frame box
        stroke_step_m: 0.5                     # or strokes: COUNT (over each design's range)
        orientations: ['0,0,0']                # constant-orientation workspaces, rad
        total_orientation: grid:0.1,0.1,0,3    # optional (orientation_sets)

Parameters (`PARAMETERS`): the heights of the lower and upper frame-point rings
(lower_ring_height_m, upper_ring_height_m: z in CS1 of the frame points at the lowest /
highest level, m), the stroke range (stroke_range_m [min, max], stroke_min_m, stroke_max_m),
the platform body sizes (body2_anchor_scale, body3_anchor_scale: the anchors' x, y in CS2 /
CS3 scaled), and any number of the manipulator file as manipulator.<key> (e.g.
manipulator.prismatic.column_length). The box is the same for every design, so volumes
compare. A key the schema does not know is rejected by name (`DesignStudyError`).
"""
from __future__ import annotations

import copy
import csv
import dataclasses
import itertools
import json
import math
import os

import numpy as np
import yaml

from ..analyses.workspace import box_grid, default_bounds, parse_orientation
from ..model.manipulator import (SCHEMA_KEYS, Manipulator, manipulator_from_dict,
                                 package_share_path, ros_parameters)
from ..model.safety import SafetyThresholds
from .orientation_sets import parse_orientation_set
from .sweep_chunks import MAX_STROKES, SweepSpec

STUDY_KEYS = ('name', 'manipulator', 'combine', 'parameters', 'sweep')
SWEEP_KEYS = ('resolution_m', 'bounds_m', 'strokes', 'stroke_step_m', 'orientations',
              'total_orientation')
PARAMETERS = ('lower_ring_height_m', 'upper_ring_height_m', 'stroke_range_m', 'stroke_min_m',
              'stroke_max_m', 'body2_anchor_scale', 'body3_anchor_scale')
REPORTED_CRITERIA = ('safe', 'collision_free_force_closed')


class DesignStudyError(ValueError):
    """A bad study file; the message names the key."""

    def __init__(self, key: str, problem: str, source: str = ''):
        super().__init__(f"{source + ': ' if source else ''}design study '{key}': {problem}")
        self.key = key


@dataclasses.dataclass(frozen=True)
class SweepSettings:
    resolution_m: float
    bounds_m: tuple
    strokes: int | None
    stroke_step_m: float | None
    orientations: np.ndarray          # (no, 3) rad
    total_orientation: str | None


@dataclasses.dataclass(frozen=True)
class DesignStudy:
    name: str
    base_parameters: dict             # the manipulator mapping of the base file
    base_source: str
    parameters: dict                  # name -> list of values
    combine: str
    sweep: SweepSettings

    def designs(self) -> list[dict]:
        """Every design: {parameter: value}, in the file's order."""
        names = list(self.parameters)
        values = [self.parameters[n] for n in names]
        rows = itertools.product(*values) if self.combine == 'grid' else zip(*values)
        return [dict(zip(names, row)) for row in rows]


def _number(value, key: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value):
        raise DesignStudyError(key, f'expected a finite number, got {value!r}', source)
    return float(value)


def _check_parameter(name: str, values, source: str) -> list:
    key = f'parameters.{name}'
    if name.startswith('manipulator.'):
        path = name[len('manipulator.'):]
        if SCHEMA_KEYS.get(path) != 'float':
            floats = [k for k, kind in SCHEMA_KEYS.items() if kind == 'float']
            raise DesignStudyError(key, 'not a number of the manipulator schema; known: '
                                   + ', '.join(f'manipulator.{k}' for k in floats), source)
    elif name not in PARAMETERS:
        raise DesignStudyError(key, 'unknown parameter (a typo?); known: '
                               + ', '.join(PARAMETERS) + ', manipulator.<key>', source)
    if not isinstance(values, list) or not values:
        raise DesignStudyError(key, 'expected a non-empty list of values', source)
    out = []
    for i, v in enumerate(values):
        if name == 'stroke_range_m':
            if not isinstance(v, list) or len(v) != 2:
                raise DesignStudyError(f'{key}[{i}]', f'expected [min, max] (m), got {v!r}',
                                       source)
            lo, hi = (_number(x, f'{key}[{i}]', source) for x in v)
            if lo > hi:
                raise DesignStudyError(f'{key}[{i}]', f'min {lo} > max {hi}', source)
            out.append((lo, hi))
        else:
            out.append(_number(v, f'{key}[{i}]', source))
    return out


def parse_study(document, source: str = '', base_dir: str = '.') -> DesignStudy:
    """A DesignStudy from a parsed YAML document (module docstring)."""
    if not isinstance(document, dict) or set(document) != {'design_study'}:
        raise DesignStudyError('<file>', 'expected one top-level key `design_study:`', source)
    study = document['design_study']
    if not isinstance(study, dict):
        raise DesignStudyError('design_study', 'expected a mapping', source)
    for key in study:
        if key not in STUDY_KEYS:
            raise DesignStudyError(str(key), 'unknown key (a typo?); known: '
                                   + ', '.join(STUDY_KEYS), source)
    name = str(study.get('name', 'design_study'))
    path = study.get('manipulator', 'thesis_manipulator.yaml')
    if not isinstance(path, str):
        raise DesignStudyError('manipulator', 'expected a file name', source)
    candidates = [path if os.path.isabs(path) else os.path.join(base_dir, path),
                  package_share_path('params', path)]
    found = next((c for c in candidates if os.path.isfile(c)), None)
    if found is None:
        raise DesignStudyError('manipulator', f'no such file: {path}', source)
    with open(found, encoding='utf-8') as stream:
        base = ros_parameters(yaml.safe_load(stream), found).get('manipulator')
    manipulator_from_dict(base, found)         # the base itself must be valid
    combine = study.get('combine', 'grid')
    if combine not in ('grid', 'zip'):
        raise DesignStudyError('combine', f"expected 'grid' or 'zip', got {combine!r}", source)
    parameters = study.get('parameters')
    if not isinstance(parameters, dict) or not parameters:
        raise DesignStudyError('parameters', 'expected a mapping of at least one parameter '
                               'to its values', source)
    parameters = {str(n): _check_parameter(str(n), v, source)
                  for n, v in parameters.items()}
    if combine == 'zip' and len({len(v) for v in parameters.values()}) > 1:
        raise DesignStudyError('combine', 'zip needs lists of one length', source)
    return DesignStudy(name, base, found, parameters, combine,
                       _parse_sweep(study.get('sweep') or {}, base, found, source))


def _parse_sweep(sweep, base: dict, base_source: str, source: str) -> SweepSettings:
    if not isinstance(sweep, dict):
        raise DesignStudyError('sweep', 'expected a mapping', source)
    for key in sweep:
        if key not in SWEEP_KEYS:
            raise DesignStudyError(f'sweep.{key}', 'unknown key (a typo?); known: '
                                   + ', '.join(SWEEP_KEYS), source)
    resolution = _number(sweep.get('resolution_m', 0.5), 'sweep.resolution_m', source)
    if resolution <= 0:
        raise DesignStudyError('sweep.resolution_m', 'must be > 0', source)
    if 'bounds_m' in sweep:
        b = sweep['bounds_m']
        if not isinstance(b, list) or len(b) != 3 or any(
                not isinstance(a, list) or len(a) != 2 for a in b):
            raise DesignStudyError('sweep.bounds_m', 'expected [[xmin, xmax], [ymin, ymax], '
                                   '[zmin, zmax]] (m)', source)
        bounds = tuple(tuple(_number(v, 'sweep.bounds_m', source) for v in a) for a in b)
    else:
        bounds = default_bounds(manipulator_from_dict(base, base_source))
    if 'strokes' in sweep and 'stroke_step_m' in sweep:
        raise DesignStudyError('sweep.strokes', 'give strokes or stroke_step_m, not both',
                               source)
    strokes = step = None
    if 'stroke_step_m' in sweep:
        step = _number(sweep['stroke_step_m'], 'sweep.stroke_step_m', source)
        if step <= 0:
            raise DesignStudyError('sweep.stroke_step_m', 'must be > 0', source)
    else:
        strokes = sweep.get('strokes', 5)
        if isinstance(strokes, bool) or not isinstance(strokes, int) or \
                not 1 <= strokes <= MAX_STROKES:
            raise DesignStudyError('sweep.strokes', f'expected a whole number in 1..'
                                   f'{MAX_STROKES}, got {strokes!r}', source)
    texts = sweep.get('orientations', ['0,0,0'])
    if not isinstance(texts, list) or not texts:
        raise DesignStudyError('sweep.orientations', "expected a list like ['0,0,0']", source)
    try:
        orientations = np.array([parse_orientation(str(t)) for t in texts])
    except ValueError as error:
        raise DesignStudyError('sweep.orientations', str(error), source) from None
    total = sweep.get('total_orientation')
    if total is not None:
        try:
            parse_orientation_set(str(total))
        except ValueError as error:
            raise DesignStudyError('sweep.total_orientation', str(error), source) from None
    return SweepSettings(resolution, bounds, strokes, step, orientations,
                         None if total is None else str(total))


def load_study(path: str) -> DesignStudy:
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    return parse_study(document, str(path), os.path.dirname(os.path.abspath(path)))


def design_manipulator(study: DesignStudy, design: dict, label: str) -> Manipulator:
    """The base manipulator with the design's parameters applied (module docstring)."""
    params = copy.deepcopy(study.base_parameters)
    params['name'] = f"{params.get('name', 'manipulator')}[{label}]"
    frame = params['frame_points']
    levels = sorted({round(float(p[2]), 9) for p in frame.values()})
    for name, value in design.items():
        if name in ('lower_ring_height_m', 'upper_ring_height_m'):
            level = levels[0] if name.startswith('lower') else levels[-1]
            for point in frame.values():
                if round(float(point[2]), 9) == level:
                    point[2] = float(value)
        elif name == 'stroke_range_m':
            params['prismatic']['stroke_min'], params['prismatic']['stroke_max'] = value
        elif name in ('stroke_min_m', 'stroke_max_m'):
            params['prismatic']['stroke_' + name[7:10]] = float(value)
        elif name in ('body2_anchor_scale', 'body3_anchor_scale'):
            body = int(name[4])
            for cable, on in zip(sorted(params['platform_anchors'],
                                        key=lambda c: int(c.split('_')[1])),
                                 params['anchor_body']):
                if on == body:
                    anchor = params['platform_anchors'][cable]
                    anchor[0], anchor[1] = anchor[0] * value, anchor[1] * value
        else:                                   # manipulator.<key path>
            *parents, leaf = name[len('manipulator.'):].split('.')
            node = params
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = float(value)
    return manipulator_from_dict(params, f'{study.base_source} [{label}]')


def design_label(design: dict) -> str:
    def text(v):
        return '-'.join(f'{x:g}' for x in v) if isinstance(v, tuple) else f'{v:g}'
    return ', '.join(f'{n}={text(v)}' for n, v in design.items())


def design_strokes(manipulator: Manipulator, settings: SweepSettings) -> np.ndarray:
    lo, hi = manipulator.stroke_min_m, manipulator.stroke_max_m
    if settings.stroke_step_m is not None:
        count = int(math.floor((hi - lo) / settings.stroke_step_m + 1e-9)) + 1
        strokes = lo + settings.stroke_step_m * np.arange(count)
        if hi - strokes[-1] > 1e-9:         # the range's end is always a stroke
            strokes = np.append(strokes, hi)
    else:
        strokes = np.linspace(lo, hi, settings.strokes) if hi > lo else np.array([lo])
    if len(strokes) > MAX_STROKES:
        raise DesignStudyError('sweep.stroke_step_m', f'{len(strokes)} strokes for [{lo}, '
                               f'{hi}] m: at most {MAX_STROKES}')
    return strokes


def build_specs(study: DesignStudy, thresholds: SafetyThresholds):
    """[(design, label, manipulator, constant-orientation spec, total spec or None)]."""
    grid = box_grid(study.sweep.bounds_m, study.sweep.resolution_m)
    total_set = (parse_orientation_set(study.sweep.total_orientation)
                 if study.sweep.total_orientation else None)
    out = []
    for design in study.designs():
        label = design_label(design)
        manipulator = design_manipulator(study, design, label)
        strokes = design_strokes(manipulator, study.sweep)
        constant = SweepSpec(manipulator, thresholds, grid, study.sweep.orientations, strokes,
                             label=label)
        total = (SweepSpec(manipulator, thresholds, grid, total_set, strokes,
                           per_orientation_maps=False, label=label + ' (total)')
                 if total_set is not None else None)
        out.append((design, label, manipulator, constant, total))
    return out


def design_measures(constant_maps, total_maps) -> dict:
    """Per design: for REPORTED_CRITERIA, the first orientation's adjustable and best-fixed
    volumes (m^3), the best fixed stroke (m) and their ratio; with a total orientation set,
    its best fixed, one-stroke and stroke-per-orientation volumes."""
    volumes = constant_maps.workspace_sweep().volumes()
    row = {}
    for c in REPORTED_CRITERIA:
        v = volumes[c]
        row[f'{c}_adjustable_m3'] = float(v['adjustable_m3'][0])
        row[f'{c}_best_fixed_m3'] = float(v['best_fixed_m3'][0])
        row[f'{c}_best_fixed_stroke_m'] = float(v['best_fixed_stroke_m'][0])
        row[f'{c}_ratio_adjustable_to_best_fixed'] = float(
            v['ratio_adjustable_to_best_fixed'][0])
    if total_maps is not None:
        total = total_maps.total_orientation_volumes()
        for c in REPORTED_CRITERIA:
            t = total[c]
            row[f'total_{c}_best_fixed_m3'] = t['best_fixed_m3']
            row[f'total_{c}_best_fixed_stroke_m'] = t['best_fixed_stroke_m']
            row[f'total_{c}_one_stroke_m3'] = t['one_stroke_m3']
            row[f'total_{c}_adjustable_m3'] = t['adjustable_m3']
    return row


def _value_cell(v):
    return '-'.join(f'{x:g}' for x in v) if isinstance(v, tuple) else v


def write_table(rows: list[dict], csv_path: str, json_path: str, study: DesignStudy,
                extra: dict) -> None:
    with open(csv_path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (_value_cell(v) if not isinstance(v, float) else repr(v))
                             for k, v in row.items()})
    document = {'study': study.name, 'base_manipulator': study.base_source,
                'parameters': {n: [list(v) if isinstance(v, tuple) else v for v in values]
                               for n, values in study.parameters.items()},
                'combine': study.combine,
                'sweep': {'resolution_m': study.sweep.resolution_m,
                          'bounds_m': [list(b) for b in study.sweep.bounds_m],
                          'strokes': study.sweep.strokes,
                          'stroke_step_m': study.sweep.stroke_step_m,
                          'orientations_rad': study.sweep.orientations.tolist(),
                          'total_orientation': study.sweep.total_orientation},
                **extra,
                'designs': [{k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in row.items()} for row in rows]}
    with open(json_path, 'w', encoding='utf-8') as stream:
        json.dump(document, stream, indent=1)


def plot_study(study: DesignStudy, rows: list[dict], path: str) -> None:
    """Volume against each parameter (one line per value of the other parameters): solid the
    adjustable platform, dashed the best fixed stroke; a second row for the total orientation
    workspace (dotted: one stroke for all orientations)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = list(study.parameters)
    total = 'total_safe_adjustable_m3' in rows[0]
    n_rows = 2 if total else 1
    fig, axes = plt.subplots(n_rows, len(names), figsize=(5.6 * len(names), 4.0 * n_rows),
                             squeeze=False)
    for j, name in enumerate(names):
        values = study.parameters[name]
        others = [n for n in names if n != name]
        groups = {}
        for row in rows:
            groups.setdefault(tuple(_value_cell(row[o]) for o in others), []).append(row)
        positions = {_value_cell(v): i for i, v in enumerate(values)}
        numeric = all(not isinstance(v, tuple) for v in values)
        for key, group in groups.items():
            group.sort(key=lambda r: positions[_value_cell(r[name])])
            x = [r[name] if numeric else positions[_value_cell(r[name])] for r in group]
            label = ', '.join(f'{o}={k}' for o, k in zip(others, key)) or 'design'
            panels = [(axes[0][j], 'safe_adjustable_m3', 'safe_best_fixed_m3', None)]
            if total:
                panels.append((axes[1][j], 'total_safe_adjustable_m3',
                               'total_safe_best_fixed_m3', 'total_safe_one_stroke_m3'))
            for ax, adjustable, fixed, one in panels:
                line, = ax.plot(x, [r[adjustable] for r in group], '-o', ms=4, label=label)
                ax.plot(x, [r[fixed] for r in group], '--x', ms=4, color=line.get_color())
                if one:
                    ax.plot(x, [r[one] for r in group], ':', color=line.get_color())
        for i in range(n_rows):
            ax = axes[i][j]
            if not numeric:
                ax.set_xticks(range(len(values)))
                ax.set_xticklabels([_value_cell(v) for v in values])
            ax.set_xlabel(name)
            ax.set_ylabel('volume [m^3]')
            ax.grid(alpha=0.3)
        axes[0][j].set_title('safe workspace, orientation '
                             f"({', '.join(f'{a:.3g}' for a in study.sweep.orientations[0])})"
                             ':\nadjustable (solid), best fixed s23 (dashed)', fontsize=8)
        axes[0][j].legend(fontsize=7)
        if total:
            axes[1][j].set_title(f'total orientation workspace ({study.sweep.total_orientation})'
                                 ':\nstroke per orientation (solid), one stroke for all '
                                 '(dotted), best fixed (dashed)', fontsize=8)
    fig.suptitle(study.name, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
