"""The summary of a `cdpm-twin workspace` result: the JSON figures and the statements made
from the analysis's own numbers, set beside the thesis's (first-collision angles of
simulations c/d, eqs. 4.2.11-4.2.12).
"""
from __future__ import annotations

import math

import numpy as np

from ..analyses import workspace as ws

# The thesis's simulations c/d sample phi_x at (k - 1) pi / 800, k = 1..101 (doc/design.md §9).
THESIS_PHI_STEP_RAD = math.pi / 800
# Published first-collision angles (thesis eqs. 4.2.11, 4.2.12), rad, and their steps.
THESIS_FIRST_COLLISION = {'s23_max': (0.10603, 28), 's23_min': (0.27489, 71)}


def thesis_step(angle: float) -> int:
    """The 1-based step of simulations c/d (phi_x = (k - 1) pi / 800) that is the first sampled
    angle at or past `angle` (rad)."""
    return int(math.ceil(angle / THESIS_PHI_STEP_RAD - 1e-12)) + 1


def _fmt(value: float, digits: int = 4) -> str:
    return f'{value:.{digits}f}' if math.isfinite(value) else str(value)


def _volume_entry(vol: dict, criterion: str, o: int, strokes: np.ndarray) -> dict:
    v = vol[criterion]
    return {'fixed_m3': {f'{s:.4g}': float(x) for s, x in zip(strokes, v['fixed_m3'][o])},
            'adjustable_m3': float(v['adjustable_m3'][o]),
            'best_fixed_m3': float(v['best_fixed_m3'][o]),
            'best_fixed_stroke_m': float(v['best_fixed_stroke_m'][o]),
            'ratio_adjustable_to_best_fixed': float(v['ratio_adjustable_to_best_fixed'][o]),
            'adjustable_fraction': float(v['adjustable_m3'][o] / v['box_m3']),
            'box_m3': float(v['box_m3'])}


def summarise(manipulator, result: dict) -> dict:
    """The JSON summary and the statements, from the analysis's own numbers."""
    strokes = result['strokes']
    s_lo, s_hi = float(strokes[0]), float(strokes[-1])
    sweep = result['sweep']
    statements = []
    summary = {'manipulator': manipulator.name, 'settings': result['settings'],
               'stroke_range_m': [manipulator.stroke_min_m, manipulator.stroke_max_m],
               'strokes_m': strokes.tolist(), 'frame_levels_m': result['levels'].tolist(),
               'sweep_seconds': sweep.seconds, 'sweep_poses': int(sweep.flags['safe'].size),
               'orientations': []}
    for o, phi in enumerate(result['orientations']):
        entry = {'orientation_rad': phi.tolist(),
                 'volumes': {c: _volume_entry(result['volumes'], c, o, strokes)
                             for c in ws.WORKSPACE_CRITERIA}}
        if result['volumes_below']:
            entry['volumes_below_plane'] = {
                c: _volume_entry(result['volumes_below'], c, o, strokes)
                for c in ws.WORKSPACE_CRITERIA}
        summary['orientations'].append(entry)

    # 1. below the lowest frame plane
    column = result['column']
    z_plane = result['z_plane']
    if column is not None:
        crit = 'collision_free_force_closed'
        lowest = column.lowest[crit]
        reach = {f'{s:.4g}': {'lowest_failure_z_m': float(z), 'lowest_ok_z_m': float(zo),
                              'failed': f}
                 for s, z, zo, f in zip(strokes, lowest, column.lowest_ok[crit],
                                        column.failed_criteria[crit])}
        best = int(np.argmin(column.lowest_ok[crit]))
        depth = z_plane - column.z_bottom_m
        frac = {f'{s:.4g}': float((z_plane - zo) / depth)
                for s, zo in zip(strokes, column.lowest_ok[crit])}
        adj_low = float(column.lowest_ok[crit][best])
        adj_frac = (z_plane - adj_low) / depth
        # every sampled z of the line, below the plane: which strokes work there
        below_line = column.z_samples < z_plane - 1e-12
        line_flags = column.flags[crit][below_line]
        summary['column'] = {
            'x_m': column.x_m, 'y_m': column.y_m, 'z_from_m': z_plane,
            'z_to_m': column.z_bottom_m, 'criterion': crit, 'per_stroke': reach,
            'fraction_of_line_per_stroke': frac,
            'adjustable_lowest_ok_z_m': adj_low, 'adjustable_stroke_there_m': float(strokes[best]),
            'adjustable_fraction_of_line': float(adj_frac),
            'sampled_fraction_fixed_min': float(np.mean(line_flags[:, 0])),
            'sampled_fraction_adjustable': float(np.mean(np.any(line_flags, axis=1))),
            'sample_step_m': float(column.z_samples[0] - column.z_samples[1])
            if len(column.z_samples) > 1 else 0.0}
        lo_key = f'{s_lo:.4g}'
        text = (f'Below the lowest frame points (z = {z_plane:g} m), on the line x = '
                f'{column.x_m:g} m, y = {column.y_m:g} m (orientation 0): with s23 = {s_lo:g} m '
                f'the platform is collision-free and force-closed only down to z = '
                f'{_fmt(column.lowest_ok[crit][0], 6)} m (fails at z = {_fmt(lowest[0], 6)} m: '
                f"{', '.join(column.failed_criteria[crit][0]) or 'never'}), i.e. "
                f'{100 * frac[lo_key]:.1f} % of the line from z = {column.z_bottom_m:g} to '
                f'{z_plane:g} m; with the adjustable platform (some s23 in [{s_lo:g}, {s_hi:g}] '
                f'm) down to z = {_fmt(adj_low, 6)} m (with s23 = {strokes[best]:g} m), '
                f'{100 * adj_frac:.1f} % of the line (sampled every '
                f"{summary['column']['sample_step_m']:g} m: "
                f"{100 * summary['column']['sampled_fraction_adjustable']:.1f} % against "
                f"{100 * summary['column']['sampled_fraction_fixed_min']:.1f} %).")
        statements.append(text)
        vb = result['volumes_below']
        for o, phi in enumerate(result['orientations']):
            if np.any(phi != 0):
                continue
            for c in ('collision_free_force_closed', 'safe'):
                v = vb[c]
                fixed = v['fixed_m3'][o]
                statements.append(
                    f"Region below z = {z_plane:g} m ({v['box_m3']:g} m^3 of the box), "
                    f"orientation 0, {c.replace('_', ' ')}: adjustable {v['adjustable_m3'][o]:.2f}"
                    f" m^3 ({100 * v['adjustable_m3'][o] / v['box_m3']:.1f} %); s23 = {s_lo:g} m: "
                    f'{fixed[0]:.2f} m^3 ({100 * fixed[0] / v["box_m3"]:.1f} %); s23 = {s_hi:g} '
                    f'm: {fixed[-1]:.2f} m^3; best fixed s23 = {v["best_fixed_stroke_m"][o]:g} '
                    f'm: {v["best_fixed_m3"][o]:.2f} m^3 (ratio adjustable / best fixed '
                    f'{v["ratio_adjustable_to_best_fixed"][o]:.3f}).')

    # 2. rotation about x
    rot = result['rotation']
    per_stroke = []
    for i, s in enumerate(rot.strokes):
        row = {'s23_m': float(s)}
        for c in rot.positive:
            pos, neg = rot.positive[c], rot.negative[c]
            row[c] = {'plus_first_fail_rad': float(pos.first_fail[i]),
                      'plus_last_ok_rad': float(pos.last_ok[i]),
                      'minus_first_fail_rad': -float(neg.first_fail[i]),
                      'minus_last_ok_rad': -float(neg.last_ok[i]),
                      'plus_failed': pos.failed_criteria[i],
                      'minus_failed': neg.failed_criteria[i]}
        per_stroke.append(row)
    cf = rot.positive['collision_free']
    summary['rotation_x'] = {'point_m': list(rot.point_m), 'per_stroke': per_stroke,
                             'thesis_step_rad': THESIS_PHI_STEP_RAD}
    if len(rot.strokes) >= 1:
        hi_angle, lo_angle = float(cf.first_fail[-1]), float(cf.first_fail[0])
        neg_cf = rot.negative['collision_free']
        widest = int(np.argmax(np.minimum(cf.last_ok, neg_cf.last_ok)))
        step_hi, step_lo = thesis_step(hi_angle), thesis_step(lo_angle)
        summary['rotation_x'].update({
            'first_collision_at_max_stroke_rad': hi_angle,
            'first_collision_at_min_stroke_rad': lo_angle,
            'thesis_grid_step_at_max_stroke': step_hi,
            'thesis_grid_angle_at_max_stroke_rad': (step_hi - 1) * THESIS_PHI_STEP_RAD,
            'thesis_grid_step_at_min_stroke': step_lo,
            'thesis_grid_angle_at_min_stroke_rad': (step_lo - 1) * THESIS_PHI_STEP_RAD,
            'widest_range_rad': [-float(neg_cf.last_ok[widest]), float(cf.last_ok[widest])],
            'widest_range_stroke_m': float(rot.strokes[widest])})
        pairs = _collision_pairs(manipulator, rot, cf)
        statements.append(
            f'Rotation about x at ({", ".join(f"{v:g}" for v in rot.point_m)}) m: the first '
            f'collision (bisection to 1e-6 rad) is at phi_x = {hi_angle:.6f} rad with s23 = '
            f'{rot.strokes[-1]:g} m and {lo_angle:.6f} rad with s23 = {rot.strokes[0]:g} m '
            f'(-phi_x: {-float(neg_cf.first_fail[-1]):.6f} / {-float(neg_cf.first_fail[0]):.6f} '
            f'rad){pairs}; on the thesis\'s step grid (pi/800 rad) these are steps {step_hi} '
            f'(phi_x = {(step_hi - 1) * THESIS_PHI_STEP_RAD:.5f}) and {step_lo} '
            f'({(step_lo - 1) * THESIS_PHI_STEP_RAD:.5f}): the thesis reports step 28 '
            f'(0.10603) and 71 (0.27489). Collision-free phi_x range: '
            f'[{-float(neg_cf.last_ok[-1]):.4f}, {float(cf.last_ok[-1]):.4f}] rad at s23 = '
            f'{rot.strokes[-1]:g} m, widest [{-float(neg_cf.last_ok[widest]):.4f}, '
            f'{float(cf.last_ok[widest]):.4f}] rad at s23 = {rot.strokes[widest]:g} m.')

    # 3. volume ratios per orientation
    for o, phi in enumerate(result['orientations']):
        for c in ('safe', 'collision_free_force_closed'):
            v = result['volumes'][c]
            statements.append(
                f"Workspace at orientation ({', '.join(f'{a:.4g}' for a in phi)}) rad, "
                f"{c.replace('_', ' ')}: adjustable {v['adjustable_m3'][o]:.2f} m^3 "
                f"({100 * v['adjustable_m3'][o] / v['box_m3']:.1f} % of the box), best fixed "
                f"s23 = {v['best_fixed_stroke_m'][o]:g} m: {v['best_fixed_m3'][o]:.2f} m^3; "
                f"ratio {v['ratio_adjustable_to_best_fixed'][o]:.3f}.")
    # 4. total orientation workspace
    total = result.get('total')
    if total is not None:
        summary['total_orientation'] = total_orientation_summary(total)
        orientations = total.spec.orientations
        for c in ('safe', 'collision_free_force_closed'):
            v = summary['total_orientation']['volumes'][c]
            statements.append(
                f'Total orientation workspace ({len(orientations)} orientations, phi_x in '
                f'[{orientations[:, 0].min():.4g}, {orientations[:, 0].max():.4g}], phi_y in '
                f'[{orientations[:, 1].min():.4g}, {orientations[:, 1].max():.4g}], phi_z in '
                f'[{orientations[:, 2].min():.4g}, {orientations[:, 2].max():.4g}] rad), '
                f"{c.replace('_', ' ')}: best fixed s23 = {v['best_fixed_stroke_m']:g} m "
                f"{v['best_fixed_m3']:.2f} m^3; one stroke for all orientations "
                f"{v['one_stroke_m3']:.2f} m^3; stroke per orientation {v['adjustable_m3']:.2f}"
                f' m^3 (box {v["box_m3"]:g} m^3).')
    summary['statements'] = statements
    return summary


def total_orientation_summary(maps) -> dict:
    """JSON-ready volumes of a total orientation sweep (`SweepMaps.total_orientation_volumes`)."""
    volumes = maps.total_orientation_volumes()
    spec = maps.spec
    return {'orientations_rad': spec.orientations.tolist(), 'strokes_m': spec.strokes.tolist(),
            'poses': spec.pose_count, 'seconds': maps.seconds,
            'volumes': {c: {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                            for k, v in entry.items()} for c, entry in volumes.items()}}


def _collision_pairs(manipulator, rot, ff) -> str:
    """' (pairs ...)' colliding at the first-collision angle of the two end strokes."""
    from ..model.collision import collision_model
    from ..model.safety import check_poses
    names = collision_model(manipulator).pair_names
    parts = []
    for i in sorted({0, len(rot.strokes) - 1}):
        if not ff.found[i]:
            continue
        pose = np.array([*rot.point_m, 0.0, 0.0, 0.0, rot.strokes[i]])
        pose[3 + 'xyz'.index(rot.axis)] = ff.first_fail[i]
        report = check_poses(manipulator, pose)
        hit = [names[k] for k in np.flatnonzero(report.colliding_pairs)]
        parts.append(f"s23 = {rot.strokes[i]:g} m: {' and '.join(hit) or 'none'}")
    return f" (pairs {'; '.join(parts)})" if parts else ''
