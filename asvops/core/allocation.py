"""Bounded thrust allocation (24)-(25): the in-loop solver and two reference solvers behind one API.

Problem
-------
Given the thrust matrix B ∈ R^{3×N} (columns B_i of (4)-(5)), bounds τ_min ≤ τ ≤ τ_max and a demanded net
force τ_net ∈ R³, the allocator returns the lexicographic optimum

    stage 1:   w* = B τ¹,   τ¹ ∈ argmin_τ ‖B τ − τ_net‖²         s.t. τ_min ≤ τ ≤ τ_max          (25)
    stage 2:   τ*  ∈ argmin_τ 1ᵀ τ   s.t. B τ = w*,  τ_min ≤ τ ≤ τ_max

Stage 1 is convex but, for N > 3, has a whole face of minimisers (B has a null space). The achieved force
w* is nevertheless unique: it is the Euclidean projection of τ_net onto the zonotope {B τ : bounds}, which is
convex. Stage 2 picks, among all residual-optimal τ, the one of least total thrust Σ τ_i. This is the exact
lexicographic tie-break, not an ε-weighted approximation: for configuration (34) it keeps opposing thrusters
(1 & 4, 2 & 5, 3 & 6) from firing together for demands inside the τ̄_net ball (§5), which a min-‖τ‖²
tie-break does not.

Algorithm (``method="active_set"``, the default)
------------------------------------------------
Both stages are finite active-set methods whose every linear-algebra step involves at most three columns of
B, so each step is a dense 3×k problem (k ≤ 3) and costs O(N) for the pricing. They run in one numba-compiled
kernel (nopython, cached), which keeps a six-thruster solve at a few microseconds; the same method in numpy
spends hundreds of microseconds in interpreter overhead.

* Start (purification). The warm start (the previous solution, or a given ``tau0``) is clipped to the
  bounds. Its interior variables form the initial free set F; while the columns B_F are linearly dependent
  the point is moved along a null-space direction of B (B τ unchanged, so the objective is unchanged) until
  one more variable reaches a bound. Afterwards B_F has independent columns, hence |F| ≤ 3.
* Stage 1, a primal active set in the manner of Lawson–Hanson NNLS / Stark–Parker BVLS. The non-free
  variables sit exactly on a bound. Solve the free subproblem  z = argmin ‖B_F z − (τ_net − B_∖F τ_∖F)‖²
  (modified Gram–Schmidt QR, twice orthogonalised). If z is inside the bounds, take it; otherwise step
  towards it as far as the bounds allow and release the blocking variable(s) to their bound, then re-solve.
  At a subproblem optimum the gradient is g = Bᵀ(B τ − τ_net); if every variable at its lower bound has
  g_i ≥ 0 and every one at its upper bound g_i ≤ 0 (to a rounding tolerance), τ is optimal (KKT of a
  convex problem). Otherwise the variable with the largest normalised violation |g_i|/‖B_i‖ joins F. Since
  B_Fᵀ r = 0 at the subproblem optimum while B_jᵀ r ≠ 0, the new column is independent of B_F: the free
  columns stay independent and there are never more than three. Iterates stay feasible and the objective
  never increases, so the current iterate is always the best feasible point so far.
* Stage 2, a bounded-variable primal simplex on min 1ᵀτ s.t. B τ = w*, bounds. The stage-1 point is already
  a feasible basic solution: its free columns are completed to a 3×3 basis with the non-fixed columns most
  orthogonal to the basis so far (degenerate basic variables at a bound), so no phase 1 is needed. Pricing
  is Dantzig's rule (largest reduced cost) with Harris's two-pass ratio test (prefers large pivots, which
  keeps the basis well conditioned when thrusters are nearly parallel); after a few consecutive degenerate
  pivots it switches to Bland's smallest-index rule with an exact ratio test until the objective decreases
  again, which rules out cycling. Basic values are recomputed from w* every pivot, so B τ does not drift;
  iterates stay residual-optimal and their total thrust never increases.

Why this and not an interior-point or an ε-weighted QP: the active sets are exact (the optimum up to
rounding, not to a barrier tolerance), they warm-start naturally (a slowly varying τ_net typically needs one
subproblem and zero pivots), their per-iteration work is a handful of 3-vectors, and both stages keep a
feasible iterate at all times, which gives a meaningful fallback when a time budget is cut.

Warm start, budgets and reproducibility
---------------------------------------
Each call starts from the previous call's τ (``warm_start=True``) or from clip(0, τ_min, τ_max). With no
time budget the result is a deterministic function of (B, bounds, τ_net, starting τ): no clock is read
inside the computation. With ``time_budget_s`` the kernel runs in chunks of ``check_every`` iterations and
the clock is read between chunks (so a budget can be overrun by at most one chunk). On a cut the current
iterate is returned: ``status="budget_exceeded"`` if stage 1 was cut (feasible, best residual so far), or
``"tiebreak_budget_exceeded"`` if only the tie-break was cut (residual-optimal, total thrust not yet least).
A replay reproduces a cut result exactly with ``solve(tau_net, tau0=…, max_iter=result.iterations)``.
The iteration cap ``max_iter`` gives ``"iteration_limit"`` / ``"tiebreak_iteration_limit"`` likewise.

Reference solvers
-----------------
``method="clarabel"``: the stage-1 QP  min ½τᵀ(BᵀB)τ − (Bᵀτ_net)ᵀτ  s.t. bounds, by the interior-point solver
Clarabel (problem data built once, only q updated per call), clipped to the bounds; ``method="bvls"``:
scipy's ``lsq_linear(method="bvls")``. Both are followed by the same stage 2 (purification, then the
simplex). They are slower and not warm-started; they exist to cross-check and benchmark the in-loop solver.
"""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np
from numba import njit

from asvops.core._checks import as_array
from asvops.core.thrusters import tau_bar_net
from asvops.errors import InputError, ShapeError, SpanError

__all__ = ["AllocationResult", "Allocator", "METHODS", "STATUSES"]

METHODS: tuple[str, ...] = ("active_set", "clarabel", "bvls")
"""Accepted values of ``Allocator(method=…)``."""

STATUSES: tuple[str, ...] = ("optimal", "budget_exceeded", "tiebreak_budget_exceeded", "iteration_limit",
                             "tiebreak_iteration_limit", "tiebreak_failed", "inaccurate", "failed")
"""Every value ``AllocationResult.status`` can take."""

# ---------------------------------------------------------------------------------------------------------
# Kernel state layout (int64 ``iw`` and float64 ``fw`` work arrays, owned by one Allocator).

_PHASE, _ITER, _NF, _F0, _BAS0, _DEGEN, _NSKIP = 0, 1, 2, 3, 6, 9, 10
_HDR = 16  # iw[_HDR:_HDR+N] = where codes, iw[_HDR+N:_HDR+2N] = skip flags
_FW_W, _FW_ACH, _FW_RES, _FW_S, _FW_SCALEB = 0, 3, 6, 7, 8
_FW_LEN = 16

# where codes
_LO, _HI, _FREE, _FIXED, _CAND = 0, 1, 2, 3, 4
# phases
_PH_STAGE1, _PH_BASIS, _PH_SIMPLEX, _PH_DONE = 1, 2, 3, 4
# kernel modes
_MODE_CONTINUE, _MODE_FULL, _MODE_TIEBREAK = 0, 1, 2
# kernel return codes
_RC_OPTIMAL, _RC_PAUSED, _RC_CAP, _RC_NONFINITE, _RC_TIEBREAK_FAILED = 0, 1, 2, 3, 4

_RANK_TOL = 1e-11  # a column whose part orthogonal to the others is below this (relative) is dependent
_TOL_D = 1e-11  # stage-2 reduced-cost tolerance (relative)
_PIV_TOL = 1e-9  # stage-2 ratio-test pivot tolerance (relative to the largest entry of B_basis⁻¹ B_j)
_BLOCK_TOL = 1e-14  # stage-1 step ratios within this of the smallest also block (ratios are in [0, 1])
_DEGEN_SWITCH = 3  # consecutive degenerate pivots before Bland's rule
_HARRIS_TOL = 1e-11  # stage-2 ratio test: a leaving row may end this fraction of its range off its bound
_BASIS_TOL = 1e-9  # basis completion: a column must have at least this relative part outside the basis
_SNAP_TOL = 1e-12  # final values within this fraction of the range from a bound are put on the bound,
_SNAP_SCALE = 1e-13  # … or within this fraction of S/‖B_i‖ (S: the scale of the sums, ‖τ_net‖ + Σ‖B_i‖|τ_i|max)


# ---------------------------------------------------------------------------------------------------------
# numba kernel


@njit(cache=True)
def _qr(B, cols, k, Q, R):  # pragma: no cover - compiled
    """Thin QR of B[:, cols[:k]] by twice-orthogonalised Gram–Schmidt into Q (3×k), R (k×k).

    Returns False if a column's part orthogonal to the previous ones is below _RANK_TOL of its norm.
    """
    for c in range(k):
        j = cols[c]
        v0 = B[0, j]
        v1 = B[1, j]
        v2 = B[2, j]
        nrm0 = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        for p in range(c):
            R[p, c] = 0.0
        for _rep in range(2):
            for p in range(c):
                h = Q[0, p] * v0 + Q[1, p] * v1 + Q[2, p] * v2
                R[p, c] += h
                v0 -= h * Q[0, p]
                v1 -= h * Q[1, p]
                v2 -= h * Q[2, p]
        nv = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if not nv > _RANK_TOL * nrm0:
            return False
        R[c, c] = nv
        Q[0, c] = v0 / nv
        Q[1, c] = v1 / nv
        Q[2, c] = v2 / nv
    return True


@njit(cache=True)
def _qr_solve(Q, R, k, r0, r1, r2, z):  # pragma: no cover - compiled
    """z[:k] = argmin ‖B_F z − r‖ given the thin QR of B_F."""
    for c in range(k - 1, -1, -1):
        s = Q[0, c] * r0 + Q[1, c] * r1 + Q[2, c] * r2
        for p in range(c + 1, k):
            s -= R[c, p] * z[p]
        z[c] = s / R[c, c]


@njit(cache=True)
def _inv3(B, basis, Minv):  # pragma: no cover - compiled
    """Minv = B[:, basis]⁻¹ by Gauss–Jordan with partial pivoting; False if (numerically) singular."""
    A = np.empty((3, 6))
    scale = 0.0
    for r in range(3):
        for c in range(3):
            A[r, c] = B[r, basis[c]]
            scale = max(scale, abs(A[r, c]))
            A[r, 3 + c] = 1.0 if r == c else 0.0
    if scale == 0.0:
        return False
    for c in range(3):
        piv = c
        for r in range(c + 1, 3):
            if abs(A[r, c]) > abs(A[piv, c]):
                piv = r
        if not abs(A[piv, c]) > 1e-13 * scale:
            return False
        if piv != c:
            for q in range(6):
                tmp = A[c, q]
                A[c, q] = A[piv, q]
                A[piv, q] = tmp
        d = A[c, c]
        for q in range(6):
            A[c, q] /= d
        for r in range(3):
            if r != c:
                f = A[r, c]
                if f != 0.0:
                    for q in range(6):
                        A[r, q] -= f * A[c, q]
    for r in range(3):
        for c in range(3):
            Minv[r, c] = A[r, 3 + c]
    return True


@njit(cache=True)
def _begin(B, lo, hi, tau, iw, fw, Q, R, z):  # pragma: no cover - compiled
    """Clip the start point, classify variables and purify the free set to independent columns."""
    n = B.shape[1]
    nf = 0
    F = iw[_F0:_F0 + 3]
    for i in range(n):
        iw[_HDR + n + i] = 0
        if not lo[i] < hi[i]:
            tau[i] = lo[i]
            iw[_HDR + i] = _FIXED
        elif not tau[i] > lo[i]:  # also catches a NaN start (cannot happen: tau0 is checked)
            tau[i] = lo[i]
            iw[_HDR + i] = _LO
        elif tau[i] >= hi[i]:
            tau[i] = hi[i]
            iw[_HDR + i] = _HI
        else:
            iw[_HDR + i] = _CAND
    iw[_NSKIP] = 0
    for i in range(n):
        if iw[_HDR + i] != _CAND:
            continue
        while True:
            if nf < 3:
                F[nf] = i
            if nf < 3 and _qr(B, F, nf + 1, Q, R):
                iw[_HDR + i] = _FREE
                nf += 1
                break
            # B_i depends on B_F: move along d (d_i = s, d_F = −s c, B d ≈ 0) until a bound is hit.
            sumc = 0.0
            if nf > 0:
                _qr(B, F, nf, Q, R)
                _qr_solve(Q, R, nf, B[0, i], B[1, i], B[2, i], z)
                for p in range(nf):
                    sumc += z[p]
            s = -1.0 if 1.0 - sumc > 0.0 else 1.0  # the way that lowers Σ τ (deterministic)
            delta = (hi[i] - tau[i]) if s > 0 else (tau[i] - lo[i])
            block = -1
            for p in range(nf):
                k = F[p]
                rate = -s * z[p]
                if rate > 0.0:
                    room = (hi[k] - tau[k]) / rate
                elif rate < 0.0:
                    room = (tau[k] - lo[k]) / (-rate)
                else:
                    continue
                if room < delta:
                    delta = room
                    block = p
            if delta < 0.0:
                delta = 0.0
            tau[i] += s * delta
            for p in range(nf):
                k = F[p]
                tau[k] = min(max(tau[k] - s * z[p] * delta, lo[k]), hi[k])
            if block < 0:
                if s > 0:
                    tau[i] = hi[i]
                    iw[_HDR + i] = _HI
                else:
                    tau[i] = lo[i]
                    iw[_HDR + i] = _LO
                break
            k = F[block]
            if -s * z[block] > 0.0:
                tau[k] = hi[k]
                iw[_HDR + k] = _HI
            else:
                tau[k] = lo[k]
                iw[_HDR + k] = _LO
            for p in range(block, nf - 1):
                F[p] = F[p + 1]
            nf -= 1
            tau[i] = min(max(tau[i], lo[i]), hi[i])
    iw[_NF] = nf
    iw[_ITER] = 0
    iw[_DEGEN] = 0


@njit(cache=True)
def _stage1(B, lo, hi, bn, t, tau, iw, fw, iter_stop, max_iter, Q, R, z):  # pragma: no cover - compiled
    """Primal active set for min ‖Bτ − t‖² s.t. bounds; returns a kernel code (or -1 when stage 1 is done)."""
    n = B.shape[1]
    F = iw[_F0:_F0 + 3]
    rooms = np.empty(3)
    tol = (1e-13 + 16.0 * n * 2.220446049250313e-16) * fw[_FW_S]
    while True:
        nf = iw[_NF]
        it = iw[_ITER]
        if it >= max_iter:
            return _RC_CAP
        if it >= iter_stop:
            return _RC_PAUSED
        iw[_ITER] = it + 1
        # free subproblem: argmin ‖B_F z − (t − Σ_{i∉F} B_i τ_i)‖
        r0 = t[0]
        r1 = t[1]
        r2 = t[2]
        for i in range(n):
            if iw[_HDR + i] != _FREE:
                ti = tau[i]
                if ti != 0.0:
                    r0 -= B[0, i] * ti
                    r1 -= B[1, i] * ti
                    r2 -= B[2, i] * ti
        if nf > 0:
            if not _qr(B, F, nf, Q, R):
                # only the column added last can make B_F dependent: put it back on its bound, skip it
                j = F[nf - 1]
                iw[_HDR + j] = _LO if tau[j] <= lo[j] else _HI
                iw[_HDR + n + j] = 1
                iw[_NSKIP] += 1
                nf -= 1
                iw[_NF] = nf
            else:
                if iw[_NSKIP] > 0:
                    for i in range(n):
                        iw[_HDR + n + i] = 0
                    iw[_NSKIP] = 0
                _qr_solve(Q, R, nf, r0, r1, r2, z)
                alpha = 1.0
                for p in range(nf):
                    i = F[p]
                    rooms[p] = 2.0
                    if z[p] > hi[i]:
                        rooms[p] = (hi[i] - tau[i]) / (z[p] - tau[i])
                    elif z[p] < lo[i]:
                        rooms[p] = (tau[i] - lo[i]) / (tau[i] - z[p])
                    if rooms[p] < alpha:
                        alpha = rooms[p]
                if alpha >= 1.0:
                    for p in range(nf):
                        tau[F[p]] = z[p]
                else:
                    if alpha < 0.0:
                        alpha = 0.0
                    keep = 0
                    for p in range(nf):
                        i = F[p]
                        if rooms[p] <= alpha + _BLOCK_TOL:
                            if z[p] > hi[i]:
                                tau[i] = hi[i]
                                iw[_HDR + i] = _HI
                            else:
                                tau[i] = lo[i]
                                iw[_HDR + i] = _LO
                        else:
                            tau[i] = min(max(tau[i] + alpha * (z[p] - tau[i]), lo[i]), hi[i])
                            F[keep] = i
                            keep += 1
                    iw[_NF] = keep
                    continue  # re-solve on the smaller free set
        # optimality: g = Bᵀ(Bτ − t); pick the largest normalised violation among variables on a bound
        e0 = -t[0]
        e1 = -t[1]
        e2 = -t[2]
        for i in range(n):
            ti = tau[i]
            if ti != 0.0:
                e0 += B[0, i] * ti
                e1 += B[1, i] * ti
                e2 += B[2, i] * ti
        best = -1
        bestv = 0.0
        for j in range(n):
            wj = iw[_HDR + j]
            if wj == _FREE or wj == _FIXED or iw[_HDR + n + j] != 0:
                continue
            g = B[0, j] * e0 + B[1, j] * e1 + B[2, j] * e2
            viol = -g if wj == _LO else g
            if viol > tol * bn[j]:
                v = viol / bn[j]
                if v > bestv:
                    bestv = v
                    best = j
        if best < 0 or nf >= 3:
            return -1
        F[nf] = best
        iw[_HDR + best] = _FREE
        iw[_NF] = nf + 1


@njit(cache=True)
def _complete_basis(B, lo, hi, bn, tau, iw, fw, Q, R):  # pragma: no cover - compiled
    """Extend the stage-1 free set to a 3-column basis; store w = Bτ. False if B has rank < 3."""
    n = B.shape[1]
    bas = iw[_BAS0:_BAS0 + 3]
    nb = iw[_NF]
    for p in range(nb):
        bas[p] = iw[_F0 + p]
    while nb < 3:
        if nb > 0:
            _qr(B, bas, nb, Q, R)
        best = -1
        bestv = _BASIS_TOL
        for j in range(n):
            wj = iw[_HDR + j]
            if (wj != _LO and wj != _HI) or not bn[j] > 0.0:
                continue
            v0 = B[0, j]
            v1 = B[1, j]
            v2 = B[2, j]
            for _rep in range(2):
                for p in range(nb):
                    h = Q[0, p] * v0 + Q[1, p] * v1 + Q[2, p] * v2
                    v0 -= h * Q[0, p]
                    v1 -= h * Q[1, p]
                    v2 -= h * Q[2, p]
            v = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) / bn[j]
            if v > bestv:
                bestv = v
                best = j
        if best < 0:
            return False
        bas[nb] = best
        iw[_HDR + best] = _FREE
        nb += 1
    for k in range(3):
        s = 0.0
        for i in range(n):
            s += B[k, i] * tau[i]
        fw[_FW_W + k] = s
    iw[_DEGEN] = 0
    return True


@njit(cache=True)
def _basic_values(B, lo, hi, tau, iw, fw, Minv):  # pragma: no cover - compiled
    """τ_B = B_B⁻¹ (w − Σ_{i non-basic} B_i τ_i): keeps B τ = w without drift."""
    n = B.shape[1]
    r0 = fw[_FW_W]
    r1 = fw[_FW_W + 1]
    r2 = fw[_FW_W + 2]
    for i in range(n):
        if iw[_HDR + i] != _FREE:
            ti = tau[i]
            if ti != 0.0:
                r0 -= B[0, i] * ti
                r1 -= B[1, i] * ti
                r2 -= B[2, i] * ti
    for p in range(3):
        tau[iw[_BAS0 + p]] = Minv[p, 0] * r0 + Minv[p, 1] * r1 + Minv[p, 2] * r2


@njit(cache=True)
def _simplex(B, lo, hi, bn, tau, iw, fw, iter_stop, max_iter, Minv):  # pragma: no cover - compiled
    """Bounded primal simplex for min 1ᵀτ s.t. Bτ = w, bounds, from the current basis; a kernel code."""
    n = B.shape[1]
    bas = iw[_BAS0:_BAS0 + 3]
    a = np.empty(3)
    rooms = np.empty(3)
    while True:
        if not _inv3(B, bas, Minv):
            return _RC_TIEBREAK_FAILED
        _basic_values(B, lo, hi, tau, iw, fw, Minv)
        y0 = Minv[0, 0] + Minv[1, 0] + Minv[2, 0]  # y = B_B⁻ᵀ 1
        y1 = Minv[0, 1] + Minv[1, 1] + Minv[2, 1]
        y2 = Minv[0, 2] + Minv[1, 2] + Minv[2, 2]
        ynorm = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        bland = iw[_DEGEN] >= _DEGEN_SWITCH
        enter = -1
        bestv = 0.0
        for j in range(n):
            wj = iw[_HDR + j]
            if wj != _LO and wj != _HI:
                continue
            d = 1.0 - (y0 * B[0, j] + y1 * B[1, j] + y2 * B[2, j])
            tol = _TOL_D * (1.0 + ynorm * bn[j])
            if wj == _LO:
                v = -d
            else:
                v = d
            if v > tol:
                if bland:
                    enter = j
                    break
                if v > bestv:
                    bestv = v
                    enter = j
        if enter < 0:
            return _RC_OPTIMAL
        it = iw[_ITER]
        if it >= max_iter:
            return _RC_CAP
        if it >= iter_stop:
            return _RC_PAUSED
        iw[_ITER] = it + 1
        s = 1.0 if iw[_HDR + enter] == _LO else -1.0
        amax = 0.0
        for p in range(3):
            a[p] = Minv[p, 0] * B[0, enter] + Minv[p, 1] * B[1, enter] + Minv[p, 2] * B[2, enter]
            amax = max(amax, abs(a[p]))
        ptol = _PIV_TOL * amax
        delta = hi[enter] - lo[enter]  # the bound flip
        leave = -1
        if bland:
            # exact ratio test, ties to the smallest index (with Bland's entering rule: no cycling)
            for p in range(3):
                k = bas[p]
                rate = -s * a[p]
                if rate > ptol:
                    room = max(hi[k] - tau[k], 0.0) / rate
                elif rate < -ptol:
                    room = max(tau[k] - lo[k], 0.0) / (-rate)
                else:
                    continue
                if room < delta or (room == delta and leave >= 0 and k < bas[leave]):
                    delta = room
                    leave = p
        else:
            # A Harris-style two-pass ratio test: the step is the exact smallest ratio (no bound is overstepped);
            # the leaving variable is, among the rows that would end within a hair (a 1e-11 fraction of their
            # own range) of their bound, the one with the largest pivot, and is put on that bound. Tiny pivots
            # make near-singular bases when thrusters are nearly parallel.
            exact = np.inf
            for p in range(3):
                rate = -s * a[p]
                rooms[p] = np.inf
                if rate > ptol:
                    rooms[p] = max(hi[bas[p]] - tau[bas[p]], 0.0) / rate
                elif rate < -ptol:
                    rooms[p] = max(tau[bas[p]] - lo[bas[p]], 0.0) / (-rate)
                exact = min(exact, rooms[p])
            if delta > exact:  # the bound flip would overstep a basic bound: a basic variable leaves
                best = 0.0
                for p in range(3):
                    k = bas[p]
                    arate = abs(a[p])
                    if rooms[p] < np.inf and rooms[p] <= exact + _HARRIS_TOL * (hi[k] - lo[k]) / arate \
                            and arate > best:
                        best = arate
                        leave = p
                delta = exact
        for p in range(3):
            k = bas[p]
            tau[k] -= s * a[p] * delta
        if leave < 0:
            if s > 0:
                tau[enter] = hi[enter]
                iw[_HDR + enter] = _HI
            else:
                tau[enter] = lo[enter]
                iw[_HDR + enter] = _LO
        else:
            tau[enter] += s * delta
            k = bas[leave]
            if -s * a[leave] > 0.0:
                tau[k] = hi[k]
                iw[_HDR + k] = _HI
            else:
                tau[k] = lo[k]
                iw[_HDR + k] = _LO
            bas[leave] = enter
            iw[_HDR + enter] = _FREE
        if delta > 0.0:
            iw[_DEGEN] = 0
        else:
            iw[_DEGEN] += 1


@njit(cache=True)
def _finish(B, lo, hi, bn, t, tau, iw, fw, sat, recompute):  # pragma: no cover - compiled
    """Final basic values (stage 2), clip (and snap) to the bounds, achieved force, residual, saturation flags."""
    n = B.shape[1]
    if recompute and iw[_PHASE] == _PH_SIMPLEX:
        Minv = np.empty((3, 3))
        if _inv3(B, iw[_BAS0:_BAS0 + 3], Minv):
            _basic_values(B, lo, hi, tau, iw, fw, Minv)
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    S = fw[_FW_S]
    for i in range(n):
        ti = tau[i]
        # rounding of a recomputed basic value is about ‖B_B⁻¹‖·eps·S: snap within a generous multiple of that
        snap = _SNAP_TOL * (hi[i] - lo[i])
        if bn[i] > 0.0:
            snap += _SNAP_SCALE * S / bn[i]
        # a degenerate basic value within rounding of a bound goes on it (the nearer one if both are that close)
        if ti <= lo[i] + snap and (ti - lo[i] <= hi[i] - ti or ti < hi[i] - snap):
            ti = lo[i]
        elif ti >= hi[i] - snap:
            ti = hi[i]
        tau[i] = ti
        a0 += B[0, i] * ti
        a1 += B[1, i] * ti
        a2 += B[2, i] * ti
        sat[i] = ti >= hi[i] and hi[i] > lo[i]
    fw[_FW_ACH] = a0
    fw[_FW_ACH + 1] = a1
    fw[_FW_ACH + 2] = a2
    d0 = a0 - t[0]
    d1 = a1 - t[1]
    d2 = a2 - t[2]
    fw[_FW_RES] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(cache=True)
def _kernel(B, lo, hi, bn, t, tau, iw, fw, sat, mode, iter_stop, max_iter):  # pragma: no cover - compiled
    """One entry point: (re)start per ``mode``, run until done, paused at ``iter_stop`` or capped.

    Returns a kernel code; unless _RC_PAUSED, the result (τ, achieved force, residual, saturation) is final.
    """
    Q = np.empty((3, 3))
    R = np.empty((3, 3))
    z = np.empty(3)
    if mode != _MODE_CONTINUE:
        if not (math.isfinite(t[0]) and math.isfinite(t[1]) and math.isfinite(t[2])):
            return _RC_NONFINITE
        fw[_FW_S] = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]) + fw[_FW_SCALEB]
        _begin(B, lo, hi, tau, iw, fw, Q, R, z)
        iw[_PHASE] = _PH_STAGE1 if mode == _MODE_FULL else _PH_BASIS
    rc = -1
    if iw[_PHASE] == _PH_STAGE1:
        rc = _stage1(B, lo, hi, bn, t, tau, iw, fw, iter_stop, max_iter, Q, R, z)
        if rc == -1:
            iw[_PHASE] = _PH_BASIS
    if iw[_PHASE] == _PH_BASIS:
        if _complete_basis(B, lo, hi, bn, tau, iw, fw, Q, R):
            iw[_PHASE] = _PH_SIMPLEX
        else:
            rc = _RC_TIEBREAK_FAILED
    if iw[_PHASE] == _PH_SIMPLEX:
        rc = _simplex(B, lo, hi, bn, tau, iw, fw, iter_stop, max_iter, Q)
    if rc == _RC_PAUSED:
        return rc
    _finish(B, lo, hi, bn, t, tau, iw, fw, sat, rc != _RC_OPTIMAL)
    return rc


# ---------------------------------------------------------------------------------------------------------
# Python API


class AllocationResult(msgspec.Struct, frozen=True, eq=False, gc=False):  # holds arrays: compared by identity
    """One allocation.

    Attributes:
        tau: thrust per thruster, shape (N,), always inside [tau_min, tau_max].
        tau_net_achieved: B τ, shape (3,).
        residual: ‖B τ − τ_net‖ (N, N·m mixed, as τ_net).
        saturated: per thruster, True when at its upper bound (thrusters with tau_min = tau_max excluded).
        iterations: stage-1 subproblems plus stage-2 pivots (reference methods: their solver's iterations
            plus the pivots).
        status: one of :data:`STATUSES`; ``"optimal"`` means both stages finished.
        solve_time_s: wall time of the call.
    """

    tau: np.ndarray
    tau_net_achieved: np.ndarray
    residual: float
    saturated: np.ndarray
    iterations: int
    status: str
    solve_time_s: float

    @property
    def optimal(self) -> bool:
        """Both stages finished: least residual, and least total thrust among the least-residual τ."""
        return self.status == "optimal"

    @property
    def residual_optimal(self) -> bool:
        """Stage 1 finished: τ minimises ‖Bτ − τ_net‖ (the tie-break may have been cut)."""
        return self.status in ("optimal", "tiebreak_budget_exceeded", "tiebreak_iteration_limit",
                               "tiebreak_failed")


def _bounds(value: object, name: str, n: int) -> np.ndarray:
    if np.ndim(value) == 0:
        value = np.full(n, float(value))  # type: ignore[arg-type]
    return np.array(as_array(value, name, (n,)), dtype=np.float64)


class Allocator:
    """Bounded least-squares thrust allocation with a least-total-thrust tie-break, (24)-(25).

    Solves, for each demand τ_net ∈ R³ (see the module docstring for the method)::

        τ* = lexmin [ ‖B τ − τ_net‖² ,  Σ_i τ_i ]   subject to   τ_min ≤ τ ≤ τ_max

    Args:
        B: thrust matrix, shape (3, N); its columns must positively span R³ (Assumption 4).
        tau_min: lower bounds, shape (N,) or a scalar (usually 0).
        tau_max: upper bounds, shape (N,) or a scalar; tau_min ≤ tau_max. A thruster with
            tau_min = tau_max is held there.
        method: ``"active_set"`` (the in-loop solver, default), ``"clarabel"`` or ``"bvls"`` (reference).
        warm_start: start each solve from the previous solution (default True); otherwise from
            clip(0, tau_min, tau_max).
        time_budget_s: per-call wall-time budget in seconds, or None (default: no clock is read).
        max_iter: iteration cap per call (stage-1 subproblems plus stage-2 pivots); default 100 + 20 N.
        check_every: iterations between clock reads when a time budget is set (default 8).
        tol: reference methods only: solver tolerance (default 1e-10).
        weights: optional positive weights w (3,) on the force and moment rows: the allocator then solves
            lexmin [ ‖W(Bτ − τ_net)‖², Σ τ_i ] with W = diag(w), and reports the unweighted achieved force and
            residual. Weighting the moment keeps the heading controllable when a demand is unattainable.

    Raises:
        ShapeError: B, tau_min or tau_max of the wrong shape (the message names the argument).
        InputError: NaN/inf entries, tau_min > tau_max, unknown method or a bad option.
        SpanError: the thrusters do not positively span R³.
    """

    def __init__(self, B: np.ndarray, tau_min: object, tau_max: object, *, method: str = "active_set",
                 warm_start: bool = True, time_budget_s: float | None = None, max_iter: int | None = None,
                 check_every: int = 8, tol: float = 1e-10, weights: object | None = None) -> None:
        B = np.ascontiguousarray(as_array(B, "B", (3, None)), dtype=np.float64)
        n = B.shape[1]
        if n < 1:
            raise ShapeError("B: expected shape (3, n) with n ≥ 1 thrusters, got (3, 0)")
        lo = _bounds(tau_min, "tau_min", n)
        hi = _bounds(tau_max, "tau_max", n)
        if np.any(lo > hi):
            bad = np.flatnonzero(lo > hi)
            raise InputError(f"tau_min > tau_max for thrusters {bad.tolist()}: "
                             f"{lo[bad].tolist()} > {hi[bad].tolist()}")
        if method not in METHODS:
            raise InputError(f"method: got {method!r}; expected one of {', '.join(METHODS)}")
        if time_budget_s is not None and not (float(time_budget_s) >= 0.0 and math.isfinite(time_budget_s)):
            raise InputError(f"time_budget_s: got {time_budget_s!r}; expected None or a finite number ≥ 0")
        if max_iter is None:
            max_iter = 100 + 20 * n
        if int(max_iter) != max_iter or max_iter < 1:
            raise InputError(f"max_iter: got {max_iter!r}; expected a positive integer")
        if int(check_every) != check_every or check_every < 1:
            raise InputError(f"check_every: got {check_every!r}; expected a positive integer")
        if not tol > 0:
            raise InputError(f"tol: got {tol!r}; expected a positive number")
        radius = tau_bar_net(B, hi, lo)
        scale = float(np.max(np.abs(B) * np.maximum(np.abs(lo), np.abs(hi))))
        if not radius > 1e-9 * max(scale, 1e-300):
            raise SpanError(f"B: the {n} thrusters do not positively span R³ (Assumption 4) within their bounds: "
                            f"the attainable set holds no ball about the origin (τ̄_net = {radius:.3g}); expected "
                            "at least four thrusters whose forces surround the origin")

        self.weights = None
        self.B_physical = B
        if weights is not None:
            w = as_array(weights, "weights", (3,))
            if np.any(w <= 0):
                raise InputError(f"weights: expected three positive numbers, got {w.tolist()}")
            self.weights = w.copy()
            B = np.ascontiguousarray(w[:, None] * B)
        for arr in (B, lo, hi, self.B_physical):
            arr.setflags(write=False)
        self.B, self.tau_min, self.tau_max = B, lo, hi
        self.n = n
        self.method = method
        self.tau_bar_net = radius
        self.warm_start = bool(warm_start)
        self.time_budget_s = None if time_budget_s is None else float(time_budget_s)
        self.max_iter = int(max_iter)
        self.check_every = int(check_every)
        self.tol = float(tol)

        self._bn = np.sqrt(np.sum(B * B, axis=0))
        self._cold = np.clip(np.zeros(n), lo, hi)
        self._tau = self._cold.copy()
        self._iw = np.zeros(_HDR + 2 * n, dtype=np.int64)
        self._fw = np.zeros(_FW_LEN)
        self._fw[_FW_SCALEB] = float(np.sum(self._bn * np.maximum(np.abs(lo), np.abs(hi))))
        self._sat = np.zeros(n, dtype=np.bool_)
        self._t_in = np.zeros(3)
        self._returned: np.ndarray | None = None
        self._ref = None
        if method == "clarabel":
            self._ref = _ClarabelStage1(B, lo, hi, self.tol)
        elif method == "bvls":
            self._ref = _BvlsStage1(B, lo, hi, self.tol)
        self._warm_up()

    # -- warm state --------------------------------------------------------------------------------------

    @property
    def warm_tau(self) -> np.ndarray:
        """A copy of the τ the next solve starts from (the previous solution when warm-starting)."""
        return self._tau.copy()

    def reset(self, tau0: np.ndarray | None = None) -> None:
        """Forget the previous solution: the next solve starts from ``tau0`` (clipped) or the cold start."""
        if tau0 is None:
            self._tau[:] = self._cold
        else:
            self._tau[:] = as_array(tau0, "tau0", (self.n,))

    def _warm_up(self) -> None:
        """Compile (or load from cache) the kernel and run it on a few demands, then reset the warm start."""
        r = max(self.tau_bar_net, 1e-3)
        for demand in (np.zeros(3), np.array([0.3, -0.2, 0.1]) * r, np.array([1e3, 1e3, -1e3]) * r):
            self.solve(demand)
        # the entry a budget cut calls from Python
        _finish(self.B, self.tau_min, self.tau_max, self._bn, np.zeros(3), self._tau, self._iw, self._fw, self._sat,
                False)
        self.reset()

    # -- solving -----------------------------------------------------------------------------------------

    def solve(self, tau_net: np.ndarray, *, tau0: np.ndarray | None = None,
              max_iter: int | None = None) -> AllocationResult:
        """Allocate τ_net (shape (3,)): the lexicographic optimum of (‖Bτ − τ_net‖², Σ τ) within the bounds.

        Args:
            tau_net: demanded net force and moment [X, Y, N].
            tau0: start from this τ (shape (N,), clipped to the bounds) instead of the warm start.
            max_iter: iteration cap for this call (default: the allocator's).

        Raises:
            ShapeError: tau_net (or tau0) of the wrong shape.
            InputError: NaN or infinity in tau_net (or tau0).
        """
        t_start = time.perf_counter_ns()
        t = tau_net
        # fast path: a float64 (3,) array as the kernel was compiled for (contiguous, writeable: numba types a
        # read-only array differently and would compile again), or one copied into the allocator's own (a
        # controller's read-only τ_net); anything else is converted once
        if type(t) is np.ndarray and t.shape == (3,) and t.dtype == np.float64:
            if not ((flags := t.flags).c_contiguous and flags.writeable):
                t = self._t_in
                t[:] = tau_net
        else:
            t = np.array(as_array(tau_net, "tau_net", (3,), finite=False), dtype=np.float64, order="C")
        if tau0 is not None:
            # the τ this allocator returned last is read-only, so still finite and in shape: no check
            if tau0 is not self._returned and not (
                    type(tau0) is np.ndarray and tau0.shape == (self.n,) and tau0.dtype == np.float64
                    and math.isfinite(tau0.sum())):
                tau0 = as_array(tau0, "tau0", (self.n,))
            self._tau[:] = tau0  # a non-finite τ_net is refused by the kernel (InputError below)
        elif not self.warm_start:
            self._tau[:] = self._cold
        cap = self.max_iter if max_iter is None else int(max_iter)
        if self.weights is not None:
            return self._unweighted(self._solve_weighted(t, tau0, cap, t_start), t, t_start)
        if self._ref is not None:
            return self._solve_reference(t, t_start, cap)
        tau, iw = self._tau, self._iw
        budget = self.time_budget_s
        if budget is None:
            rc = _kernel(self.B, self.tau_min, self.tau_max, self._bn, t, tau, iw, self._fw, self._sat,
                         _MODE_FULL, cap, cap)
        else:
            deadline = t_start + int(budget * 1e9)
            step = self.check_every
            rc = _kernel(self.B, self.tau_min, self.tau_max, self._bn, t, tau, iw, self._fw, self._sat,
                         _MODE_FULL, step, cap)
            while rc == _RC_PAUSED:
                if time.perf_counter_ns() >= deadline:
                    _finish(self.B, self.tau_min, self.tau_max, self._bn, t, tau, iw, self._fw, self._sat, True)
                    break
                rc = _kernel(self.B, self.tau_min, self.tau_max, self._bn, t, tau, iw, self._fw, self._sat,
                             _MODE_CONTINUE, int(iw[_ITER]) + step, cap)
        if rc == _RC_OPTIMAL:
            status = "optimal"
        elif rc == _RC_NONFINITE:
            raise InputError(f"tau_net: contains NaN or infinity: {t!r}")
        else:
            status = self._status(rc)
        fw = self._fw
        return AllocationResult(self._hand_out(tau), fw[_FW_ACH:_FW_ACH + 3].copy(), float(fw[_FW_RES]),
                                self._sat.copy(), int(iw[_ITER]), status, (time.perf_counter_ns() - t_start) * 1e-9)

    def _hand_out(self, tau: np.ndarray) -> np.ndarray:
        """A read-only copy of ``tau`` for the result, remembered: passed back as ``tau0`` it needs no check."""
        out = tau.copy()
        out.setflags(write=False)
        self._returned = out
        return out

    def _solve_weighted(self, t: np.ndarray, tau0: np.ndarray | None, cap: int, t_start: int) -> AllocationResult:
        w, self.weights = self.weights, None  # solve the weighted problem through the plain path
        try:
            return self.solve(np.ascontiguousarray(w * t), max_iter=cap)
        finally:
            self.weights = w

    def _unweighted(self, r: AllocationResult, t: np.ndarray, t_start: int) -> AllocationResult:
        achieved = self.B_physical @ r.tau
        return AllocationResult(r.tau, achieved, float(np.linalg.norm(achieved - t)), r.saturated, r.iterations,
                                r.status, (time.perf_counter_ns() - t_start) * 1e-9)

    def _status(self, rc: int) -> str:
        stage2 = self._iw[_PHASE] in (_PH_BASIS, _PH_SIMPLEX)
        if rc == _RC_PAUSED:
            return "tiebreak_budget_exceeded" if stage2 else "budget_exceeded"
        if rc == _RC_CAP:
            return "tiebreak_iteration_limit" if stage2 else "iteration_limit"
        if rc == _RC_TIEBREAK_FAILED:
            return "tiebreak_failed"
        return "failed"  # pragma: no cover - no other code exists

    def _solve_reference(self, t: np.ndarray, t_start: int, cap: int) -> AllocationResult:
        if not np.all(np.isfinite(t)):
            raise InputError(f"tau_net: contains NaN or infinity: {t!r}")
        x, ref_status, ref_iter = self._ref.solve(t)
        tau = self._tau
        tau[:] = np.clip(x, self.tau_min, self.tau_max)
        rc = _kernel(self.B, self.tau_min, self.tau_max, self._bn, t, tau, self._iw, self._fw, self._sat,
                     _MODE_TIEBREAK, cap, cap)
        status = ref_status if rc == _RC_OPTIMAL or ref_status != "optimal" else self._status(rc)
        fw = self._fw
        return AllocationResult(self._hand_out(tau), fw[_FW_ACH:_FW_ACH + 3].copy(), float(fw[_FW_RES]),
                                self._sat.copy(), int(ref_iter + self._iw[_ITER]), status,
                                (time.perf_counter_ns() - t_start) * 1e-9)


class _ClarabelStage1:
    """Stage 1 by Clarabel: min ½τᵀPτ + qᵀτ, P = BᵀB, q = −Bᵀτ_net, s.t. τ = τ_min (fixed), τ ≤ τ_max, −τ ≤ −τ_min.

    The data are built once; each call updates P and q in place (the sparsity pattern never changes).
    """

    def __init__(self, B: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float) -> None:
        import clarabel
        import scipy.sparse as sp

        n = B.shape[1]
        fixed = np.flatnonzero(lo >= hi)
        free = np.flatnonzero(lo < hi)
        eye = np.eye(n)
        A = np.vstack((eye[fixed], eye[free], -eye[free]))
        b = np.concatenate((lo[fixed], hi[free], -lo[free]))
        cones = []
        if fixed.size:
            cones.append(clarabel.ZeroConeT(int(fixed.size)))
        cones.append(clarabel.NonnegativeConeT(int(2 * free.size)))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = tol
        settings.tol_gap_rel = tol
        settings.tol_feas = tol
        settings.tol_ktratio = max(tol, 1e-8)
        settings.presolve_enable = False  # keep the data shape fixed so that q can be updated in place
        self._B = B
        self._solved = clarabel.SolverStatus.Solved
        self._almost = clarabel.SolverStatus.AlmostSolved
        P = sp.csc_matrix(np.triu(B.T @ B))
        self._P = P.data.copy()
        self._solver = clarabel.DefaultSolver(P, np.zeros(n), sp.csc_matrix(A), b, cones, settings)

    def solve(self, t: np.ndarray) -> tuple[np.ndarray, str, int]:
        # the objective is scaled by 1/max(1, ‖τ_net‖) (same minimiser): huge demands upset the solver otherwise
        g = 1.0 / max(1.0, float(np.linalg.norm(t)))
        self._solver.update(P=self._P * g, q=-(self._B.T @ t) * g)
        sol = self._solver.solve()
        status = "optimal" if sol.status == self._solved else "inaccurate" if sol.status == self._almost else "failed"
        return np.asarray(sol.x, dtype=np.float64), status, int(sol.iterations)


class _BvlsStage1:
    """Stage 1 by scipy ``lsq_linear(method="bvls")`` over the thrusters that can move."""

    def __init__(self, B: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float) -> None:
        from scipy.optimize import lsq_linear

        self._lsq = lsq_linear
        self._free = np.flatnonzero(lo < hi)
        fixed = np.flatnonzero(lo >= hi)
        self._Bf = np.ascontiguousarray(B[:, self._free])
        self._offset = B[:, fixed] @ lo[fixed]
        self._lo, self._hi = lo, hi
        self._bounds = (lo[self._free], hi[self._free])
        self._tol = tol

    def solve(self, t: np.ndarray) -> tuple[np.ndarray, str, int]:
        res = self._lsq(self._Bf, t - self._offset, bounds=self._bounds, method="bvls", tol=self._tol)
        x = self._lo.copy()
        x[self._free] = res.x
        status = "optimal" if res.status > 0 else "iteration_limit" if res.status == 0 else "failed"
        return x, status, int(res.nit)
