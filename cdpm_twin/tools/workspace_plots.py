"""The figures of a `cdpm-twin workspace` result (matplotlib, headless Agg backend): slices of
each fixed stroke's workspace (xz and xy), the reachable rotation about x against s23, and
the volumes per stroke. `plot_workspace(manipulator, result, out_dir)` writes them all.
"""
from __future__ import annotations

import os

import numpy as np

from .workspace_summary import THESIS_FIRST_COLLISION

# categories of a fixed-stroke slice, drawn in this order of precedence
_CATEGORIES = (('safe', '#4daf4a'), ('collision', '#e41a1c'),
               ('force-closure singular', '#377eb8'), ('other failure', '#ff7f00'))


def _categories(sweep, o: int, k: int) -> np.ndarray:
    """(nx, ny, nz) int: 0 safe, 1 collision, 2 force-closure singular (no collision),
    3 another criterion (wrench, limits, Jacobian)."""
    f = sweep.flags
    cat = np.full(sweep.grid.shape, 3, dtype=int)
    cat[~f['force_closed'][o, ..., k]] = 2
    cat[~f['collision_free'][o, ..., k]] = 1
    cat[f['safe'][o, ..., k]] = 0
    return cat


def _slice_figure(manipulator, result, o: int, axis: str, value: float, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    sweep = result['sweep']
    grid = sweep.grid
    i = grid.index(axis, value)
    take = (lambda a: a[:, i, :]) if axis == 'y' else (lambda a: a[:, :, i])
    h_axis, v_axis = ('x', 'z') if axis == 'y' else ('x', 'y')
    h, v = getattr(grid, h_axis), getattr(grid, v_axis)
    extent = (h[0] - grid.resolution_m / 2, h[-1] + grid.resolution_m / 2,
              v[0] - grid.resolution_m / 2, v[-1] + grid.resolution_m / 2)
    strokes = sweep.strokes
    panels = [(f's23 = {strokes[0]:g} m', 0)]
    if len(strokes) > 1:
        panels.append((f's23 = {strokes[-1]:g} m', len(strokes) - 1))
    panels.append(('adjustable (colour: best s23)', None))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.6),
                             sharey=True, squeeze=False)
    cmap = ListedColormap([c for _, c in _CATEGORIES])
    best = sweep.best_stroke()[o]
    image = None
    for ax, (title, k) in zip(axes[0], panels):
        if k is not None:
            cat = take(_categories(sweep, o, k)).T
            ax.imshow(cat, origin='lower', extent=extent, cmap=cmap, vmin=-0.5, vmax=3.5,
                      interpolation='nearest', aspect='auto')
        else:
            ax.imshow(np.ones(take(best).T.shape), origin='lower', extent=extent,
                      cmap=ListedColormap(['#d9d9d9']), interpolation='nearest',
                      aspect='auto')
            image = ax.imshow(np.ma.masked_invalid(take(best).T), origin='lower',
                              extent=extent, cmap='viridis', vmin=strokes[0],
                              vmax=max(strokes[-1], strokes[0] + 1e-9),
                              interpolation='nearest', aspect='auto')
        if axis == 'y':
            for level in result['levels']:
                ax.axhline(level, color='k', ls='--', lw=1)
                ax.text(extent[0] + 0.1, level + 0.08, f'frame points z = {level:g} m',
                        fontsize=7)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(f'{h_axis} [m]')
    axes[0][0].set_ylabel(f'{v_axis} [m]')
    handles = [Patch(color=c, label=n) for n, c in _CATEGORIES]
    handles.append(Patch(color='#d9d9d9', label='no stroke safe'))
    fig.legend(handles=handles, loc='lower center', ncol=5, fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=axes[0][-1], label='best s23 [m]', shrink=0.8)
    phi = sweep.orientations[o]
    fig.suptitle(f'{manipulator.name}: {axis} = {getattr(grid, axis)[i]:g} m slice, '
                 f"orientation ({', '.join(f'{a:.3g}' for a in phi)}) rad, all criteria",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _rotation_figure(result, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rot = result['rotation']
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for c, style in (('collision_free', '-o'), ('safe', '--')):
        if c not in rot.positive:
            continue
        ax.plot(rot.strokes, rot.positive[c].first_fail, style, ms=3,
                label=f'+phi_x: first failure, {c.replace("_", " ")}')
        ax.plot(rot.strokes, -rot.negative[c].first_fail, style, ms=3,
                label=f'-phi_x: first failure, {c.replace("_", " ")}')
    for s, (angle, step) in ((rot.strokes[-1], THESIS_FIRST_COLLISION['s23_max']),
                             (rot.strokes[0], THESIS_FIRST_COLLISION['s23_min'])):
        ax.plot([s], [angle], 'kx', ms=8)
        ax.annotate(f'thesis step {step}: {angle}', (s, angle), fontsize=7,
                    xytext=(5, 5), textcoords='offset points')
    ax.axhline(0, color='k', lw=0.5)
    ax.set_xlabel('s23 [m]')
    ax.set_ylabel('phi_x [rad]')
    ax.set_title(f"reachable phi_x at ({', '.join(f'{v:g}' for v in rot.point_m)}) m "
                 '(bisection to 1e-6 rad)', fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _volumes_figure(result, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    strokes = result['strokes']
    vol = result['volumes']
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, c in zip(axes, ('safe', 'collision_free_force_closed')):
        for o, phi in enumerate(result['orientations']):
            label = f"({', '.join(f'{a:.3g}' for a in phi)})"
            line, = ax.plot(strokes, vol[c]['fixed_m3'][o], '-o', ms=3,
                            label=f'fixed s23, orientation {label}')
            ax.axhline(vol[c]['adjustable_m3'][o], color=line.get_color(), ls='--',
                       label=f'adjustable, {label}')
        ax.set_xlabel('s23 [m]')
        ax.set_ylabel('volume [m^3]')
        ax.set_title(c.replace('_', ' '), fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_workspace(manipulator, result: dict, out_dir: str) -> dict:
    """Write the plots into out_dir; returns {name: path}."""
    files = {}
    grid = result['sweep'].grid
    (x0, x1), (y0, y1), (z0, _z1) = grid.bounds
    y_mid = grid.y[grid.index('y', (y0 + y1) / 2)]
    z_plane = result['z_plane']
    z_low = grid.z[grid.index('z', z0 + 0.25 * (z_plane - z0))] if z_plane > z0 else None
    for o in range(len(result['orientations'])):
        suffix = '' if o == 0 else f'_o{o}'
        path = os.path.join(out_dir, f'slices_xz_y{y_mid:g}{suffix}.png')
        _slice_figure(manipulator, result, o, 'y', y_mid, path)
        files[f'plot_slices_xz{suffix}'] = path
        if z_low is not None:
            path = os.path.join(out_dir, f'slices_xy_z{z_low:g}{suffix}.png')
            _slice_figure(manipulator, result, o, 'z', z_low, path)
            files[f'plot_slices_xy{suffix}'] = path
    files['plot_phi_x_range'] = os.path.join(out_dir, 'phi_x_range.png')
    _rotation_figure(result, files['plot_phi_x_range'])
    files['plot_volumes'] = os.path.join(out_dir, 'volumes.png')
    _volumes_figure(result, files['plot_volumes'])
    return files
