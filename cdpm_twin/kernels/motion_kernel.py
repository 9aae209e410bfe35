"""The motion check's advancement, compiled (numba): `_nb_motion` runs the conservative
advancement of every figure of one step (the rules of `analyses.motion_reference.advance`,
one figure after another), refines the earliest brackets and picks the first failure;
`_nb_entry_raw` and `_nb_entry_motion` are the packed entry points `analyses.motion` calls.

The figures come from `motion_figures`; the layout of the packed arrays is `motion_layout`.
test/test_motion.py holds this kernel to the numpy reference. Method: doc/design.md §8.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..model.tolerances import BRACKET_ROUNDING, REFINE_FRACTION
from .motion_figures import _nb_bounds, _nb_figure, _nb_figure_from_raw, _nb_raw
from .motion_layout import (BUDGET, CERTIFIED, CUT, F_BUDGET, F_COLUMN, F_LMAX, F_LMIN,
                            F_LOCATE, F_TCUT, F_THR_C, F_THR_FC, F_THR_S, F_TOL, FAILED,
                            FLAG_ACTIVE, FLAG_STRICT, NEAR, REFINE_ITERATIONS, SB_SCALARS,
                            SB_SPEED)

# cached on disk (a cold compile takes 10-15 s, which every node start would otherwise pay)
_NB = dict(cache=True, fastmath=False, error_model='numpy')
# helpers are only called from numba code: no Python wrapper to compile
_NBI = dict(_NB, no_cpython_wrapper=True, no_cfunc_wrapper=True)


@numba.njit(**_NBI)
def _nb_fails(f, strict):
    if f != f:
        return True
    return f < 0 if strict else f <= 0


@numba.njit(**_NBI)
def _nb_motion(x0, x1, raw0, raw1, active, strict, frame, local, upper, axis, column_length,
               pair_points, radius_sum, thr_c, thr_s, thr_fc, l_min, l_max, tol, t_cut, budget,
               locate_iterations, out_state, out_t, out_certified):
    """The advancement of every active figure, one after another (same rules as `advance`),
    then the refinement of the earliest brackets and the choice of the first failure.

    Returns (evaluations, figure, t, located, certified, tau): figure -1 when every figure is
    proven; t its first failure; certified the proven prefix of all figures."""
    m = frame.shape[0]
    n_pairs = pair_points.shape[0]
    n_fun = n_pairs + 2 * m + 2
    sb = np.empty((5, m))
    pair_rate = np.empty(n_pairs)
    _nb_bounds(x0, x1, local, upper, axis, column_length, pair_points, tol, sb, pair_rate)
    tau = sb[SB_SCALARS, 2]
    evaluations = 0
    a_t = np.zeros(n_fun)
    a_f = np.zeros(n_fun)
    b_f = np.zeros(n_fun)
    for j in range(n_fun):
        out_state[j] = CERTIFIED      # figures not asked for: nothing to prove
        out_t[j] = np.inf
        out_certified[j] = 1.0
    # quick pass: figures whose two end certificates already cover [0, 1] (the usual case for
    # a 1 kHz step), from the step-independent raw figures of the two end poses
    # (written out for pairs and cables: a call per figure costs more than the test itself)
    pending = np.zeros(n_fun, dtype=np.bool_)
    matrix_first = n_pairs + 2 * m
    for j in range(n_fun):
        if not active[j]:
            continue
        if j < matrix_first:
            if j < n_pairs:
                g0 = raw0[j] - thr_c
                g1 = raw1[j] - thr_c
                rate = pair_rate[j]
            else:
                k = (j - n_pairs) % m
                if j < n_pairs + m:
                    g0 = raw0[n_pairs + k] - l_min
                    g1 = raw1[n_pairs + k] - l_min
                else:
                    g0 = l_max - raw0[n_pairs + k]
                    g1 = l_max - raw1[n_pairs + k]
                rate = sb[SB_SPEED, k]
            if g0 > 0 and g1 > 0 and g0 + g1 > rate:
                continue                 # stays CERTIFIED
        else:
            g0, h0 = _nb_figure_from_raw(j, raw0, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                         l_max, upper, sb, pair_rate)
            g1, h1 = _nb_figure_from_raw(j, raw1, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                         l_max, upper, sb, pair_rate)
            if g0 > 0 and g1 > 0 and h0 + h1 > 1.0:
                continue
        pending[j] = True
    for j in range(n_fun):
        if not pending[j]:
            continue
        out_certified[j] = 0.0
        st = strict[j]
        if j < matrix_first:
            f0, hf0 = _nb_figure_from_raw(j, raw0, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                          l_max, upper, sb, pair_rate)
            f1, hb1 = _nb_figure_from_raw(j, raw1, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                          l_max, upper, sb, pair_rate)
        else:
            # the second-order steps need the step direction: evaluate the ends again
            f0, hf0, _hb = _nb_figure(j, 0.0, x0, x1, frame, local, upper, axis,
                                      column_length, pair_points, radius_sum, thr_c, thr_s,
                                      thr_fc, l_min, l_max, sb, pair_rate)
            f1, _hf, hb1 = _nb_figure(j, 1.0, x0, x1, frame, local, upper, axis,
                                      column_length, pair_points, radius_sum, thr_c, thr_s,
                                      thr_fc, l_min, l_max, sb, pair_rate)
            evaluations += 2
        if _nb_fails(f0, st):
            out_state[j] = FAILED
            out_t[j] = 0.0
            a_t[j] = 0.0
            a_f[j] = f0
            b_f[j] = f0
            t_cut = 0.0
            continue
        cover = 1.0 if _nb_fails(f1, st) else 1.0 - (hb1 if hb1 < 2.0 else 2.0)
        lo, flo, hlo = 0.0, f0, hf0
        entry = -1.0
        near_iterations = 0
        spent = 0
        while True:
            if lo >= t_cut:
                out_state[j] = CUT
                out_certified[j] = lo
                break
            nxt = lo + hlo
            if nxt > cover:
                out_state[j] = CERTIFIED
                out_certified[j] = 1.0
                break
            if spent >= budget:
                out_state[j] = BUDGET
                out_t[j] = lo if entry < 0 else entry
                out_certified[j] = lo
                t_cut = min(t_cut, out_t[j])
                break
            near = flo <= tol or not hlo > 0
            if near and entry < 0:
                entry = lo
            if (not near) or hlo >= tau:
                f, hf, _hb = _nb_figure(j, nxt, x0, x1, frame, local, upper, axis,
                                        column_length, pair_points, radius_sum, thr_c, thr_s,
                                        thr_fc, l_min, l_max, sb, pair_rate)
                evaluations += 1
                spent += 1
                if _nb_fails(f, st):
                    out_state[j] = FAILED
                    out_t[j] = nxt
                    a_t[j], a_f[j], b_f[j] = lo, flo, f
                    t_cut = min(t_cut, nxt)
                    break
                lo, flo, hlo = nxt, f, hf
                continue
            near_iterations += 1
            if near_iterations > locate_iterations:
                out_state[j] = NEAR
                out_t[j] = entry
                out_certified[j] = lo
                t_cut = min(t_cut, entry)
                break
            p = min(lo + tau, 1.0)
            fp, hfp, hbp = _nb_figure(j, p, x0, x1, frame, local, upper, axis, column_length,
                                      pair_points, radius_sum, thr_c, thr_s, thr_fc, l_min,
                                      l_max, sb, pair_rate)
            evaluations += 1
            spent += 1
            if _nb_fails(fp, st):
                out_state[j] = FAILED
                out_t[j] = p
                a_t[j], a_f[j], b_f[j] = lo, flo, fp
                t_cut = min(t_cut, p)
                break
            if nxt > p - hbp:
                lo, flo, hlo = p, fp, hfp
                continue
            f, hf, _hb = _nb_figure(j, nxt, x0, x1, frame, local, upper, axis, column_length,
                                    pair_points, radius_sum, thr_c, thr_s, thr_fc, l_min,
                                    l_max, sb, pair_rate)
            evaluations += 1
            spent += 1
            if _nb_fails(f, st):
                out_state[j] = FAILED
                out_t[j] = nxt
                a_t[j], a_f[j], b_f[j] = lo, flo, f
                t_cut = min(t_cut, nxt)
                break
            lo, flo, hlo = nxt, f, hf
    # refine the brackets that can hold the first failure, earliest first
    best_t = np.inf
    winner = -1
    for j in range(n_fun):
        if out_state[j] == FAILED:
            out_certified[j] = a_t[j]
    done = np.zeros(n_fun, dtype=np.bool_)
    while True:
        # the unrefined failure with the earliest proven bracket end (np.argsort compiles
        # slowly)
        j = -1
        for i in range(n_fun):
            if out_state[i] == FAILED and not done[i] and (j < 0 or a_t[i] < a_t[j]):
                j = i
        if j < 0 or a_t[j] >= best_t:
            break
        done[j] = True
        a, fa, b, fb = a_t[j], a_f[j], out_t[j], b_f[j]
        if b > a:
            st = strict[j]
            side = 0
            target = max(REFINE_FRACTION * tau, BRACKET_ROUNDING * max(1.0, abs(b)))
            fa_w, fb_w = fa, fb
            for it in range(REFINE_ITERATIONS):
                width = b - a
                if width <= target:
                    break
                if it % 4 == 3 or fa_w == fb_w or not (math.isfinite(fa_w)
                                                       and math.isfinite(fb_w)):
                    c = a + 0.5 * width
                else:
                    c = a + width * fa_w / (fa_w - fb_w)
                    c = min(max(c, a + 0.01 * width), b - 0.01 * width)
                fc, _hf, _hb = _nb_figure(j, c, x0, x1, frame, local, upper, axis,
                                          column_length, pair_points, radius_sum, thr_c, thr_s,
                                          thr_fc, l_min, l_max, sb, pair_rate)
                evaluations += 1
                if _nb_fails(fc, st):
                    b, fb, fb_w = c, fc, fc
                    if side == -1:
                        fa_w *= 0.5
                    side = -1
                else:
                    a, fa, fa_w = c, fc, fc
                    if side == 1:
                        fb_w *= 0.5
                    side = 1
            out_t[j] = b
        if out_t[j] < best_t:
            best_t = out_t[j]
            winner = j
    located = True
    certified = 1.0
    for j in range(n_fun):
        if (out_state[j] == NEAR or out_state[j] == BUDGET) and out_t[j] < best_t:
            best_t = out_t[j]
            winner = j
            located = False
        if out_state[j] != CERTIFIED:
            certified = min(certified, out_certified[j])
    return evaluations, winner, best_t, located, min(certified, best_t), tau


@numba.njit(**_NBI)
def _nb_unpack(pts3, fvec, pair_points):
    m = (pts3.shape[0] - 1) // 2
    n_pairs = pair_points.shape[0]
    base = m + n_pairs
    return (m, n_pairs, pts3[:m], pts3[m:2 * m], pts3[2 * m], fvec[:m], fvec[m:base],
            fvec[base:])


@numba.njit(**_NB)
def _nb_entry_raw(x, pts3, fvec, pair_points, raw):
    """Packed entry (few arguments: numba's dispatch costs ~0.5 us per argument): the raw
    figures of one pose."""
    m, n_pairs, frame, local, axis, upper, radius_sum, sc = _nb_unpack(pts3, fvec, pair_points)
    _nb_raw(x, frame, local, upper, axis, sc[F_COLUMN], pair_points, radius_sum, raw)


@numba.njit(**_NB)
def _nb_entry_motion(x0, x1, raw0, raw1, want_raw1, pts3, fvec, pair_points, flags, out_state,
                     out_f):
    """Packed entry: evaluate the end pose into raw1 if want_raw1, then `_nb_motion`.
    out_f (2, n_fun): first failing / reported t, proven prefix per figure."""
    m, n_pairs, frame, local, axis, upper, radius_sum, sc = _nb_unpack(pts3, fvec, pair_points)
    if want_raw1:
        _nb_raw(x1, frame, local, upper, axis, sc[F_COLUMN], pair_points, radius_sum, raw1)
    n_fun = flags.shape[0]
    active = np.empty(n_fun, dtype=np.bool_)
    strict = np.empty(n_fun, dtype=np.bool_)
    for j in range(n_fun):
        active[j] = (flags[j] & FLAG_ACTIVE) != 0
        strict[j] = (flags[j] & FLAG_STRICT) != 0
    return _nb_motion(x0, x1, raw0, raw1, active, strict, frame, local, upper, axis,
                      sc[F_COLUMN], pair_points, radius_sum, sc[F_THR_C], sc[F_THR_S],
                      sc[F_THR_FC], sc[F_LMIN], sc[F_LMAX], sc[F_TOL], sc[F_TCUT],
                      int(sc[F_BUDGET]), int(sc[F_LOCATE]), out_state, out_f[0], out_f[1])
