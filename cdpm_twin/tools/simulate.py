"""Offline simulation of a trajectory: the thesis's CONTROL.m, batched.

Every pose of the trajectory goes through the one safety check; the result is per-step
figures (CSV), a summary (dict / JSON / text) and plots. Steps are 1-based as in the thesis.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import os

import numpy as np

from ..model.collision import collision_model
from ..model.manipulator import Manipulator
from ..model.pose import POSE_NAMES
from ..model.safety import CRITERIA, SafetyReport, SafetyThresholds, check_poses


def step_ranges(mask: np.ndarray) -> list[list[int]]:
    """1-based inclusive [first, last] ranges of the True entries of a 1-D mask."""
    mask = np.asarray(mask, dtype=bool)
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [[int(a) + 1, int(b)] for a, b in zip(starts, stops)]


@dataclasses.dataclass(frozen=True)
class Simulation:
    """A simulated trajectory: its poses (n, 7) and the safety report of every step."""

    name: str
    poses: np.ndarray
    report: SafetyReport

    def summary(self) -> dict:
        rep = self.report
        names = collision_model(rep.manipulator).pair_names
        collision = rep.collision
        first = int(np.argmax(collision)) if collision.any() else None
        eps = rep.clearances.clearance_m
        worst_step, worst_pair = np.unravel_index(int(np.argmin(eps)), eps.shape)
        return {
            'trajectory': self.name,
            'manipulator': rep.manipulator.name,
            'steps': int(len(self.poses)),
            'first_collision_step': None if first is None else first + 1,
            'first_collision_pairs': [] if first is None else [
                names[k] for k in np.flatnonzero(rep.colliding_pairs[first])],
            'first_collision_pose': None if first is None else self.poses[first].tolist(),
            'collision_steps': step_ranges(collision),
            'force_closure_singular_steps': step_ranges(rep.force_closure_singular),
            'jacobian_singular_steps': step_ranges(rep.jacobian_singular),
            'wrench_infeasible_steps': step_ranges(rep.wrench_infeasible),
            'limit_steps': step_ranges(rep.limit_violation),
            'unsafe_steps': step_ranges(~rep.safe),
            'min_clearance': float(eps[worst_step, worst_pair]),
            'min_clearance_step': int(worst_step) + 1,
            'min_clearance_pair': names[worst_pair],
            'min_sigma_min': float(np.min(rep.sigma_min)),
            'min_force_closure_margin': float(np.min(rep.force_closure_margin)),
            'thresholds': dataclasses.asdict(rep.thresholds),
        }


def simulate(manipulator: Manipulator, poses: np.ndarray, name: str = 'trajectory',
             thresholds: SafetyThresholds | None = None) -> Simulation:
    """Check every pose (n, 7) of a trajectory."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ValueError(f'simulate: poses must have shape (n, 7), got {poses.shape}')
    return Simulation(name, poses, check_poses(manipulator, poses, thresholds))


def write_steps_csv(sim: Simulation, path: str) -> None:
    """One row per step: pose, the nine setpoints, tensions, zeta_9, sigma_min, condition
    number, force-closure margin, verdict, failed criteria, then every pair's clearance (m)."""
    rep = sim.report
    manip = rep.manipulator
    m = manip.cable_count
    names = collision_model(manip).pair_names
    header = (['step'] + list(POSE_NAMES) + [f'q_cable_{i}_m' for i in range(1, m + 1)]
              + ['q_prismatic_m'] + [f'tension_{i}_n' for i in range(1, m + 1)]
              + ['prismatic_force_n', 'sigma_min', 'condition_number', 'force_closure_margin',
                 'verdict', 'failed'] + [f'eps[{n}]' for n in names])
    q = rep.actuator_positions
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.writer(stream)
        writer.writerow(header)
        for k in range(len(sim.poses)):
            failed = [c for c in CRITERIA if rep.failed(c)[k]]
            writer.writerow(
                [k + 1] + [repr(float(v)) for v in sim.poses[k]] + [repr(float(v)) for v in q[k]]
                + [repr(float(v)) for v in rep.tensions_n[k]]
                + [repr(float(rep.prismatic_force_n[k])), repr(float(rep.sigma_min[k])),
                   repr(float(rep.condition_number[k])), repr(float(rep.force_closure_margin[k])),
                   'safe' if rep.safe[k] else 'veto', ';'.join(failed)]
                + [repr(float(v)) for v in rep.clearances.clearance_m[k]])


def summary_text(summary: dict) -> str:
    """A human summary of `Simulation.summary()`."""
    def ranges(r):
        return ', '.join(f'{a}-{b}' if a != b else f'{a}' for a, b in r) or 'none'

    lines = [f"trajectory {summary['trajectory']} on {summary['manipulator']}: "
             f"{summary['steps']} poses"]
    if summary['first_collision_step'] is None:
        lines.append('no self-collision')
    else:
        lines.append(f"first self-collision at step {summary['first_collision_step']} "
                     f"(phi_x = {summary['first_collision_pose'][3]:.5f} rad): "
                     + ', '.join(summary['first_collision_pairs']))
    contact = summary.get('first_contact') or {}
    if contact.get('step') is not None:
        lines.append(f"first contact along the path: between steps {contact['step']} and "
                     f"{contact['next_step']} at t = {contact['t']:.9f}, pose "
                     + ', '.join(f'{v:.9g}' for v in contact['pose'])
                     + f" ({', '.join(contact['pairs'])})")
    lines += [f"collision steps: {ranges(summary['collision_steps'])}",
              f"force-closure singular steps: {ranges(summary['force_closure_singular_steps'])}",
              f"Jacobian singular steps: {ranges(summary['jacobian_singular_steps'])}",
              f"wrench-infeasible steps: {ranges(summary['wrench_infeasible_steps'])}",
              f"limit violations: {ranges(summary['limit_steps'])}",
              f"smallest clearance {summary['min_clearance']:.4f} m at step "
              f"{summary['min_clearance_step']} ({summary['min_clearance_pair']})",
              f"smallest sigma_min(J) {summary['min_sigma_min']:.4g}, smallest force-closure "
              f"margin {summary['min_force_closure_margin']:.4g}"]
    return '\n'.join(lines) + '\n'


def write_outputs(sim: Simulation, out_dir: str, plots: bool = True,
                  render_steps: list[int] | None = None) -> dict:
    """Write steps.csv, summary.json, summary.txt and (optionally) the plots into out_dir.
    Returns the summary with the paths written under `files`."""
    os.makedirs(out_dir, exist_ok=True)
    summary = sim.summary()
    # the exact first contact along the path, between poses too (motion check, to 1e-6)
    from ..analyses.motion import first_contact_summary
    summary['first_contact'] = first_contact_summary(sim.report.manipulator, sim.poses,
                                                     sim.report.thresholds)
    files = {'steps_csv': os.path.join(out_dir, 'steps.csv'),
             'summary_json': os.path.join(out_dir, 'summary.json'),
             'summary_txt': os.path.join(out_dir, 'summary.txt')}
    write_steps_csv(sim, files['steps_csv'])
    with open(files['summary_txt'], 'w', encoding='utf-8') as stream:
        stream.write(summary_text(summary))
    if plots:
        from . import plots as plotting
        files.update(plotting.plot_simulation(sim, out_dir, render_steps=render_steps))
    summary = dict(summary, files=files)
    with open(files['summary_json'], 'w', encoding='utf-8') as stream:
        json.dump(summary, stream, indent=2)
    return summary
