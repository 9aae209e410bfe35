"""Plots of a simulated trajectory (matplotlib, headless Agg backend).

- clearances.png: the clearance of the worst pairs against step;
- singularity.png: sigma_min(J) and the force-closure margin against step, with thresholds;
- render_step_<k>.png: the manipulator at chosen steps in 3D, with its capsules and the
  closest-distance segments of the worst pairs (like the thesis's figures 3.3, 4.1-4.4).
"""
from __future__ import annotations

import os

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model.collision import capsule_segments, collision_model  # noqa: E402


def plot_simulation(sim, out_dir: str, worst_pairs: int = 6,
                    render_steps: list[int] | None = None) -> dict:
    """Write the plots of a `simulate.Simulation` into out_dir; returns {name: path}."""
    rep = sim.report
    model = collision_model(rep.manipulator)
    steps = np.arange(1, len(sim.poses) + 1)
    eps = rep.clearances.clearance_m
    files = {}

    order = np.argsort(np.min(eps, axis=0))[:worst_pairs]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k in order:
        ax.plot(steps, eps[:, k], label=model.pair_names[k])
    ax.axhline(rep.thresholds.clearance_min_m, color='k', lw=0.8, ls='--', label='threshold')
    ax.set_xlabel('step')
    ax.set_ylabel('clearance eps [m]')
    ax.set_title(f'{sim.name}: clearance of the {len(order)} closest pairs')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    files['plot_clearances'] = os.path.join(out_dir, 'clearances.png')
    fig.tight_layout()
    fig.savefig(files['plot_clearances'], dpi=110)
    plt.close(fig)

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax1.plot(steps, rep.sigma_min, color='tab:blue')
    ax1.axhline(rep.thresholds.sigma_min_threshold, color='k', lw=0.8, ls='--')
    ax1.set_ylabel('sigma_min(J)')
    ax1.set_yscale('log')
    ax1.grid(alpha=0.3)
    ax2.plot(steps, rep.force_closure_margin, color='tab:red')
    ax2.axhline(rep.thresholds.force_closure_margin_min, color='k', lw=0.8, ls='--')
    ax2.set_ylabel('force-closure margin')
    ax2.set_xlabel('step')
    ax2.grid(alpha=0.3)
    ax1.set_title(f'{sim.name}: singularity measures (dashed: thresholds)')
    files['plot_singularity'] = os.path.join(out_dir, 'singularity.png')
    fig.tight_layout()
    fig.savefig(files['plot_singularity'], dpi=110)
    plt.close(fig)

    if render_steps is None:
        render_steps = [1, len(steps)]
        if rep.collision.any():
            render_steps.insert(1, int(np.argmax(rep.collision)) + 1)
    for step in render_steps:
        path = os.path.join(out_dir, f'render_step_{step}.png')
        render_pose(rep, step - 1, path, title=f'{sim.name}: step {step}')
        files[f'render_step_{step}'] = path
    return files


def render_pose(report, index: int, path: str, title: str = '', closest_pairs: int = 4) -> None:
    """3D picture of the pose at `index` of a SafetyReport: capsules drawn as thick lines
    (width ~ radius), frame points, and the closest-distance segments of the worst pairs."""
    model = collision_model(report.manipulator)
    segs = capsule_segments(report.manipulator, report.kinematics)[index]
    eps = report.clearances.clearance_m[index]
    fig = plt.figure(figsize=(7, 7))
    ax = fig.add_subplot(projection='3d')
    for name, seg, radius in zip(model.capsule_names, segs, model.capsule_radii_m):
        colour = ('tab:blue' if name.startswith('cable') else
                  'tab:gray' if name == 'column' else 'tab:green')
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color=colour, lw=max(1.0, 40 * radius),
                alpha=0.6, solid_capstyle='round')
    frame = report.manipulator.frame_points_m
    ax.scatter(frame[:, 0], frame[:, 1], frame[:, 2], color='k', s=12)
    for k in np.argsort(eps)[:closest_pairs]:
        p = report.clearances.closest_first_m[index, k]
        q = report.clearances.closest_second_m[index, k]
        colour = 'red' if eps[k] <= report.thresholds.clearance_min_m else 'orange'
        ax.plot([p[0], q[0]], [p[1], q[1]], [p[2], q[2]], color=colour, lw=2)
        ax.text(*((p + q) / 2), f'{model.pair_names[k]}\n{eps[k]:.3f} m', fontsize=6)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_zlabel('z [m]')
    lo, hi = frame.min(axis=0), frame.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(min(0.0, lo[2]), hi[2])
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
