"""Exact covering ILPs of problem (8): HiGHS LP bound, reduced-cost fixing, a small CP-SAT MIP.

Problem (8) after reduction is ``min t·x  s.t.  V^T x >= b, x in {0,1}^k``: k candidate
robots (up to 10^5), m capability rows (usually <= 10, up to 10^4). A MIP solver spends
its time on the k columns, yet almost all of them are provably out of every optimum:

1. **LP bound by sifting.** The LP relaxation is solved on a few columns (per row, the
   robots with the best time per unit until three times the need), priced on all
   columns with one matrix product (``d = t - V y``), and columns with negative reduced
   cost are added until none is left: that is the LP optimum of the whole problem.
2. **Incumbent.** Rounding the LP solution up is feasible (values are non-negative);
   dropping chosen robots that are not needed, slowest first, and one-for-one swaps
   improve it (steps 1–2 are ``relax``: the root, which a caller may compute first);
   when many robots would survive step 3, a small MIP over the 32 robots of least
   |reduced cost| (the rest of the incumbent kept) improves it again: cost UB.
3. **Reduced-cost fixing, exactly.** For *any* y >= 0 and any feasible x,
   ``t·x >= b·y + sum_j d_j x_j >= LB := b·y + sum_j min(0, d_j)``. So a solution no
   worse than the incumbent has ``d_j <= UB - LB`` for each chosen j: every robot with a
   larger reduced cost is fixed to 0, and every robot with ``-d_j > UB - LB`` to 1. The
   bound is recomputed here in float64 from y, so it does not depend on the LP solver's
   tolerances.
4. **MIP on what is left** (CP-SAT on an integer relaxation that keeps it exact, see
   ``_mip_cpsat``; or CBC or HiGHS, relative gap 0), hinted with the incumbent; at most 14
   columns left are enumerated instead (2^14 subsets in one matrix product).

With many rows (10^4 resource types) the rows are generated lazily instead: solve on a
subset of rows, add the rows the solution violates, repeat. The solution of a relaxation
that satisfies every row is optimal for the whole problem.

A time limit is allowed; a solution that is not proven optimal carries its gap. A
time limit already spent when the root is solved (0, for an anytime caller that must
answer now) returns the first incumbent with its gap, no MIP.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import highspy
import numpy as np
import numpy.typing as npt
from ortools.linear_solver import pywraplp

from mrta.core.world import EPSILON

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ROWS_AT_ONCE = 64  # above this many rows, rows are generated lazily
_SIFT_COVER = 3.0  # initial LP columns per row: the best-ratio robots covering 3x the need


@dataclass
class CoverStats:
    lps: int = 0
    mips: int = 0
    columns: int = 0  # candidate columns
    lp_columns: int = 0  # columns in the last LP (sifting)
    free: int = 0  # columns left for the MIP after reduced-cost fixing
    rows: int = 0  # rows in the last solve (row generation)
    seconds: float = 0.0
    mip: str = "cpsat"  # the solver the residue goes to: a key of ``MIPS``


@dataclass(frozen=True)
class CoverSolution:
    feasible: bool
    chosen: IntArray  # local column indices, ascending
    objective: float
    bound: float  # a proven lower bound on the optimum
    stats: CoverStats

    @property
    def gap(self) -> float:
        """Relative gap (objective - bound) / objective; 0 when proven optimal."""
        if not self.feasible or self.objective <= 0:
            return 0.0
        return max(0.0, (self.objective - self.bound) / self.objective)

    @property
    def optimal(self) -> bool:
        return self.feasible and self.objective - self.bound <= _tol(self.objective)


def _tol(value: float) -> float:
    return 1e-9 * max(1.0, abs(value))


_quiet = False


def _first_highs() -> highspy.Highs:
    """The first ``Highs()`` of a process prints a banner on file descriptor 1; keep it off stdout.

    ``mrta solve --json`` writes its document there. Later instances print nothing.
    """
    global _quiet
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            h = highspy.Highs()  # type: ignore[no-untyped-call]
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _quiet = True
    return h


def _highs(time_limit: float | None) -> highspy.Highs:
    h = highspy.Highs() if _quiet else _first_highs()  # type: ignore[no-untyped-call]
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    if time_limit is not None:
        h.setOptionValue("time_limit", max(0.01, float(time_limit)))
    return h


def _model(values: FloatArray, rhs: FloatArray, times: FloatArray, integer: bool) -> highspy.HighsLp:
    k, m = values.shape
    lp = highspy.HighsLp()
    lp.num_col_ = k
    lp.num_row_ = m
    lp.col_cost_ = np.ascontiguousarray(times, dtype=np.float64)
    lp.col_lower_ = np.zeros(k)
    lp.col_upper_ = np.ones(k)
    lp.row_lower_ = np.ascontiguousarray(rhs, dtype=np.float64)
    lp.row_upper_ = np.full(m, highspy.kHighsInf)
    mask = values > 0
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.concatenate(([0], np.cumsum(mask.sum(axis=1)))).astype(np.int32)
    lp.a_matrix_.index_ = np.nonzero(mask)[1].astype(np.int32)
    lp.a_matrix_.value_ = np.ascontiguousarray(values[mask], dtype=np.float64)
    if integer:
        lp.integrality_ = [highspy.HighsVarType.kInteger] * k
    return lp


def lp_relaxation(
    values: FloatArray, rhs: FloatArray, times: FloatArray, time_limit: float | None = None
) -> tuple[FloatArray, FloatArray] | None:
    """LP relaxation with HiGHS on all given columns: (x, y >= 0), or None when infeasible."""
    h = _highs(time_limit)
    h.passModel(_model(values, rhs, times, integer=False))
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    sol = h.getSolution()
    return np.asarray(sol.col_value, dtype=np.float64), np.maximum(np.asarray(sol.row_dual, dtype=np.float64), 0.0)


def _initial_columns(values: FloatArray, rhs: FloatArray, times: FloatArray) -> IntArray:
    picks = []
    for j in range(values.shape[1]):
        col = values[:, j]
        has = np.flatnonzero(col > 0)
        if has.size == 0:
            continue
        order = has[np.argsort(times[has] / col[has], kind="stable")]
        enough = int(np.searchsorted(np.cumsum(col[order]), _SIFT_COVER * max(rhs[j], 0.0))) + 1
        picks.append(order[:enough])
    if not picks:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.concatenate(picks)).astype(np.int64)


def _sifted_lp(
    values: FloatArray, rhs: FloatArray, times: FloatArray, stats: CoverStats, deadline: float | None
) -> tuple[FloatArray, FloatArray] | None:
    """The LP optimum over all columns, solved on a growing subset of them."""
    k = values.shape[0]
    cols = _initial_columns(values, rhs, times) if k > 4 * ROWS_AT_ONCE else np.arange(k, dtype=np.int64)
    while True:
        # No time limit on the LP: it takes milliseconds, and a stopped LP would read as infeasible.
        stats.lps += 1
        stats.lp_columns = int(cols.size)
        got = lp_relaxation(values[cols], rhs, times[cols])
        if got is None:
            if cols.size == k:
                return None
            cols = np.arange(k, dtype=np.int64)  # the subset cannot cover: take them all
            continue
        x_sub, y = got
        d = times - values @ y
        inside = np.zeros(k, dtype=bool)
        inside[cols] = True
        entering = np.flatnonzero((d < -1e-9) & ~inside)
        if entering.size == 0:
            x = np.zeros(k)
            x[cols] = x_sub
            return x, y
        entering = entering[np.argsort(d[entering])[: max(64, cols.size)]]
        cols = np.union1d(cols, entering).astype(np.int64)


def _incumbent(values: FloatArray, rhs: FloatArray, times: FloatArray, x: FloatArray) -> IntArray:
    """Round the LP solution up, then drop chosen robots that are not needed, slowest first."""
    chosen = np.flatnonzero(x > 1e-9)
    supply = values[chosen].sum(axis=0)
    keep = np.ones(chosen.size, dtype=bool)
    for pos in np.argsort(-times[chosen], kind="stable"):
        v = values[chosen[pos]]
        if (supply - v >= rhs).all():
            supply = supply - v
            keep[pos] = False
    return np.sort(chosen[keep]).astype(np.int64)


def _swaps(values: FloatArray, rhs: FloatArray, times: FloatArray, best: IntArray, pool: IntArray) -> IntArray:
    """Local search on a cover: replace one chosen robot by a cheaper one of ``pool`` while it still covers."""
    chosen = np.zeros(times.size, dtype=bool)
    chosen[best] = True
    supply = values[best].sum(axis=0)
    for _ in range(4 * best.size + 8):
        ins, outs = pool[~chosen[pool]], np.flatnonzero(chosen)
        if ins.size == 0 or outs.size == 0:
            break
        # supply - v_out + v_in >= rhs for every row, over all (out, in) pairs at once.
        after = supply[None, None, :] - values[outs][:, None, :] + values[ins][None, :, :]
        ok = (after >= rhs).all(axis=2)
        saving = np.where(ok, times[outs][:, None] - times[ins][None, :], 0.0)
        o, i = np.unravel_index(int(np.argmax(saving)), saving.shape)
        if saving[o, i] <= _tol(float(times[best].sum())):
            break
        chosen[outs[o]], chosen[ins[i]] = False, True
        supply = supply - values[outs[o]] + values[ins[i]]
    kept = np.flatnonzero(chosen)
    return _incumbent(values, rhs, times, np.where(chosen, 1.0, 0.0)) if kept.size else kept.astype(np.int64)


def _enumerate(values: FloatArray, rhs: FloatArray, times: FloatArray) -> tuple[IntArray, float, float] | None:
    """Every subset of at most ``ENUMERATE`` columns at once: exact, and cheaper than a MIP solver's setup."""
    k = values.shape[0]
    masks = ((np.arange(1 << k, dtype=np.int64)[:, None] >> np.arange(k, dtype=np.int64)) & 1).astype(np.float64)
    ok = (masks @ values >= rhs).all(axis=1)
    if not ok.any():
        return None
    cost = np.where(ok, masks @ times, np.inf)
    best = int(np.argmin(cost))  # the first of the cheapest: deterministic
    chosen = np.flatnonzero(masks[best] > 0.5).astype(np.int64)
    value = float(times[chosen].sum())
    return chosen, value, value


def _mip(
    values: FloatArray,
    rhs: FloatArray,
    times: FloatArray,
    start: IntArray,
    upper: float,
    time_limit: float | None,
) -> tuple[IntArray, float, float] | None:
    """The small MIP left after fixing with CBC, relative gap 0, hinted with the incumbent ``start``.

    On these few-row covers of 40–200 robots it proved optimality 3–10x faster than HiGHS's
    MIP and 2–5x faster than SCIP, but half as fast as CP-SAT with 3 rows (measured on the
    hard fleet family). Returns (chosen, objective, proven bound) or None when it finds no point.
    """
    solver = pywraplp.Solver.CreateSolver("CBC")
    if time_limit is not None:
        solver.SetTimeLimit(max(10, int(time_limit * 1000)))
    x = [solver.BoolVar(f"x{i}") for i in range(values.shape[0])]
    objective = solver.Objective()
    for var, t in zip(x, times.tolist(), strict=True):
        objective.SetCoefficient(var, t)
    objective.SetMinimization()
    for j, need in enumerate(rhs.tolist()):
        if need <= 0:
            continue  # already covered by the robots fixed to 1
        row = solver.RowConstraint(need, solver.infinity(), "")
        column = values[:, j]
        for i in np.flatnonzero(column > 0).tolist():
            row.SetCoefficient(x[i], float(column[i]))
    hint = np.zeros(len(x))
    hint[start] = 1.0
    solver.SetHint(x, hint.tolist())
    params = pywraplp.MPSolverParameters()
    params.SetDoubleParam(pywraplp.MPSolverParameters.RELATIVE_MIP_GAP, 0.0)
    status = solver.Solve(params)
    if status not in (pywraplp.Solver.OPTIMAL, pywraplp.Solver.FEASIBLE):
        return None
    chosen = np.flatnonzero(np.array([v.solution_value() for v in x]) > 0.5).astype(np.int64)
    value = float(times[chosen].sum())
    bound = value if status == pywraplp.Solver.OPTIMAL else float(objective.BestBound())
    return chosen, value, bound


CPSAT_BITS = 40  # integer scale: the largest time, and the largest need, become about 2^40


def _scale(largest: float) -> float:
    """A power of two taking ``largest`` to about 2^CPSAT_BITS: products with it are exact in float64."""
    if largest <= 0:
        return 1.0
    return math.ldexp(1.0, max(-1000, min(1000, CPSAT_BITS - math.frexp(largest)[1])))


def _mip_cpsat(
    values: FloatArray,
    rhs: FloatArray,
    times: FloatArray,
    start: IntArray,
    upper: float,
    time_limit: float | None,
) -> tuple[IntArray, float, float] | None:
    """The residual MIP with CP-SAT (one worker, no presolve), on integers that keep it exact.

    CP-SAT takes integer coefficients only. Times, values and needs are scaled by powers of
    two (exact in float64); values are rounded up and needs down, so every true cover is a
    cover of the integer problem, a relaxation (a value above its need is cut to the need,
    which changes no 0/1 point). Times are rounded down, so the integer optimum over the
    scale is a lower bound on the true one, and the answer's true cost exceeds that bound
    by under 2^-40 of the largest time per robot. An answer that is not a true cover (the
    relaxation is looser by as much) goes to CBC instead.

    Measured on the residues of the hard fleets (3–4 rows, 40–360 columns): twice as fast
    as CBC with 3 rows, as fast with 4. Presolve costs more than it saves on models this
    small, and a second worker was no faster on 2 cores (and is not deterministic).
    """
    from ortools.sat.python import cp_model  # 0.3 s to import: only a residue MIP needs it

    active = np.flatnonzero(rhs > 0)
    # One scale for every row: a scale per row was slower on the hard fleet (0.9 s against 0.7 s).
    scale = _scale(float(rhs[active].max(initial=0.0)))
    model = cp_model.CpModel()
    x = [model.new_bool_var(f"x{i}") for i in range(values.shape[0])]
    for j in active.tolist():
        column = values[:, j]
        nz = np.flatnonzero(column > 0)
        need = math.floor(rhs[j] * scale)
        weights = np.minimum(np.ceil(column[nz] * scale), need).astype(np.int64)
        model.add(cp_model.LinearExpr.weighted_sum([x[i] for i in nz.tolist()], weights.tolist()) >= need)
    scale_t = _scale(float(times.max(initial=0.0)))
    cost = np.floor(times * scale_t).astype(np.int64)
    model.minimize(cp_model.LinearExpr.weighted_sum(x, cost.tolist()))
    hinted = np.zeros(len(x), dtype=bool)
    hinted[start] = True
    for var, on in zip(x, hinted.tolist(), strict=True):
        model.add_hint(var, on)
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1
    solver.parameters.cp_model_presolve = False
    if time_limit is not None:
        solver.parameters.max_time_in_seconds = max(0.01, float(time_limit))
    status = solver.solve(model)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return None  # infeasible (the relaxation has no cover, so neither has the problem), or out of time
    chosen = np.flatnonzero(np.array([solver.value(v) for v in x], dtype=bool)).astype(np.int64)
    if not _covers(values, rhs, chosen):
        return _mip(values, rhs, times, start, upper, time_limit)
    value = float(times[chosen].sum())
    bound = (solver.objective_value if status == cp_model.OPTIMAL else solver.best_objective_bound) / scale_t
    return chosen, value, min(float(bound), value)


def _mip_highs(
    values: FloatArray,
    rhs: FloatArray,
    times: FloatArray,
    start: IntArray,
    upper: float,
    time_limit: float | None,
) -> tuple[IntArray, float, float] | None:
    """The residual MIP with HiGHS (relative gap 0) from the incumbent ``start``."""
    active = rhs > 0
    h = _highs(time_limit)
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("mip_abs_gap", _tol(upper))
    h.passModel(_model(values[:, active], rhs[active], times, integer=True))
    guess = np.zeros(values.shape[0])
    guess[start] = 1.0
    sol = highspy.HighsSolution()
    sol.col_value = guess.tolist()
    sol.value_valid = True
    h.setSolution(sol)
    h.run()
    status = h.getModelStatus()
    if status not in (highspy.HighsModelStatus.kOptimal, highspy.HighsModelStatus.kTimeLimit):
        return None
    info = h.getInfo()
    if info.primal_solution_status < 1:  # no feasible point
        return None
    chosen = np.flatnonzero(np.asarray(h.getSolution().col_value) > 0.5).astype(np.int64)
    value = float(times[chosen].sum())
    bound = value if status == highspy.HighsModelStatus.kOptimal else float(info.mip_dual_bound)
    return chosen, value, bound


# The solvers a residue can go to (``solve_cover``'s ``mip``); CP-SAT measured fastest on the hard fleets.
MIPS: dict[str, Callable[..., tuple[IntArray, float, float] | None]] = {
    "cpsat": _mip_cpsat,
    "cbc": _mip,
    "highs": _mip_highs,
}


def _covers(values: FloatArray, rhs: FloatArray, chosen: IntArray) -> bool:
    return bool((values[chosen].sum(axis=0) >= rhs - 1e-12).all())


def _restricted(
    values: FloatArray,
    rhs: FloatArray,
    times: FloatArray,
    cols: IntArray,
    best: IntArray,
    upper: float,
    stats: CoverStats,
    deadline: float | None,
    ones: IntArray | None = None,
) -> tuple[IntArray, float, float] | None:
    """The MIP over columns ``cols`` (plus ``ones`` forced in), started from ``best``: (chosen, objective, bound).

    None when it finds nothing that covers (a HiGHS answer within its feasibility tolerance
    but not a true cover is not taken) or nothing better than ``upper``.
    """
    forced = np.zeros(0, dtype=np.int64) if ones is None else ones
    fixed = float(times[forced].sum())
    rest = rhs - values[forced].sum(axis=0)
    start = np.searchsorted(cols, np.intersect1d(best, cols)).astype(np.int64)
    left = None if deadline is None else max(0.01, deadline - time.perf_counter())
    stats.mips += 1
    if cols.size <= ENUMERATE:
        got = _enumerate(values[cols], rest, times[cols])
    else:
        got = MIPS[stats.mip](values[cols], rest, times[cols], start, upper - fixed, left)
    if got is None:
        return None
    local, _, bound = got
    chosen = np.sort(np.concatenate((cols[local], forced))).astype(np.int64)
    objective = float(times[chosen].sum())
    if not _covers(values, rhs, chosen) or objective > upper:
        return None
    return chosen, objective, bound + fixed


ENUMERATE = 14  # at most this many free columns: enumerate the 2^14 subsets instead of a MIP
SWAP_POOL = 512  # unchosen robots of least reduced cost tried in one-for-one swaps
NEIGHBOURHOOD = 32  # free columns of the neighbourhood MIP
NEIGHBOURHOOD_FROM = 200  # run it only when more columns than this survive the fixing (measured)


def _neighbourhood(
    values: FloatArray,
    rhs: FloatArray,
    times: FloatArray,
    d: FloatArray,
    best: IntArray,
    upper: float,
    lower: float,
    stats: CoverStats,
    deadline: float | None,
) -> tuple[IntArray, float]:
    """A better incumbent: the MIP over the robots of least |reduced cost|, the rest of the incumbent kept.

    Small (``NEIGHBOURHOOD`` free columns) and so fast. It pays only when many columns
    survive the fixing: on the 10-type fleet (4 rows, 220–320 free columns) it cut them to
    150–290 and the CPU of the MIPs by a third; below 200 it costs more than it saves.
    """
    slack = upper - lower + _tol(upper)
    free = np.flatnonzero(np.abs(d) <= slack)
    if free.size <= NEIGHBOURHOOD_FROM:  # the MIP on these is cheaper than the search for a better start
        return best, upper
    near = np.sort(free[np.argsort(np.abs(d[free]), kind="stable")[:NEIGHBOURHOOD]]).astype(np.int64)
    kept = np.setdiff1d(best, near).astype(np.int64)
    found = _restricted(values, rhs, times, near, best, upper, stats, deadline, kept)
    if found is not None and found[1] < upper:
        return found[0], found[1]
    return best, upper


@dataclass(frozen=True)
class Relaxation:
    """The root of one cover: the LP optimum over all columns, its duals, the bound, the first incumbent."""

    x: FloatArray  # LP solution
    y: FloatArray  # row duals, >= 0
    d: FloatArray  # reduced costs t - V y
    lower: float  # b·y + sum min(0, d): a lower bound on the optimum, recomputed in float64
    best: IntArray  # the first incumbent (the LP rounded up, unneeded robots dropped, one-for-one swaps)
    upper: float  # its cost; every answer of ``solve_cover`` costs at most this


def relax(values: FloatArray, rhs: FloatArray, times: FloatArray, stats: CoverStats | None = None) -> Relaxation | None:
    """LP by sifting and the first incumbent (steps 1–2 of the module docstring); None when infeasible."""
    stats = stats if stats is not None else CoverStats(columns=int(values.shape[0]))
    got = _sifted_lp(values, rhs, times, stats, None)
    if got is None:
        return None
    x, y = got
    best = _incumbent(values, rhs, times, x)
    d = times - values @ y
    lower = float(rhs @ y + np.minimum(d, 0.0).sum())
    upper = float(times[best].sum())
    if upper - lower > _tol(upper):
        # A better incumbent shrinks the columns that survive the fixing: swap robots, one for one.
        pool = np.flatnonzero(d <= upper - lower + _tol(upper))
        pool = pool[np.argsort(d[pool], kind="stable")[:SWAP_POOL]]  # bounded: pairs x rows are materialised
        best = _swaps(values, rhs, times, best, np.sort(pool))
        upper = float(times[best].sum())
    return Relaxation(x, y, d, lower, best, upper)


FORCED_MARGIN = 1e-7  # relative: a column is called surely chosen only this far inside the fixing rule


def surely_chosen(root: Relaxation) -> IntArray:
    """Columns in every cover that costs at most ``root.upper``, hence in every answer of ``solve_cover``.

    Reduced-cost fixing to 1 (step 3): a cover without column j costs at least
    ``lower + |d_j|``; when that exceeds ``upper``, j is in every cover no worse than the
    first incumbent, and ``solve_cover`` never returns a worse one. The margin keeps the
    statement true under float rounding of ``lower`` and ``d``.
    """
    return np.flatnonzero(root.d < -_fixing_slack(root)).astype(np.int64)


def settled(root: Relaxation) -> bool:
    """Is the root's incumbent proven optimal? Then ``solve_cover`` returns it as it is."""
    return root.upper - root.lower <= _tol(root.upper)


def possibly_chosen(root: Relaxation) -> IntArray:
    """Columns that some cover costing at most ``root.upper`` may hold: the rest are fixed to 0 (step 3).

    A cover holding column j costs at least ``lower + d_j``; above ``upper`` it is never an
    answer of ``solve_cover``. Every answer is a subset of these (and holds ``surely_chosen``).
    """
    return np.flatnonzero(root.d <= _fixing_slack(root)).astype(np.int64)


def _fixing_slack(root: Relaxation) -> float:
    """The gap the fixing rule allows, widened by ``FORCED_MARGIN`` against float rounding."""
    return root.upper - root.lower + FORCED_MARGIN * max(1.0, abs(root.upper))


def _solve_rows(
    values: FloatArray,
    rhs: FloatArray,
    times: FloatArray,
    stats: CoverStats,
    deadline: float | None,
    root: Relaxation | None = None,
) -> CoverSolution:
    """All rows at once: sifted LP, incumbent, reduced-cost fixing, MIP on the free columns."""
    stats.rows = int(rhs.size)
    root = root if root is not None else relax(values, rhs, times, stats)
    if root is None:
        return CoverSolution(False, np.zeros(0, dtype=np.int64), math.inf, math.inf, stats)
    best, upper, d, lower = root.best, root.upper, root.d, root.lower
    if settled(root) or _spent(deadline):
        # Out of time already (an anytime caller's deadline): the first incumbent, with its gap.
        return CoverSolution(True, best, upper, min(lower, upper), stats)
    if NEIGHBOURHOOD:
        best, upper = _neighbourhood(values, rhs, times, d, best, upper, lower, stats, deadline)
    gap = upper - lower
    if gap <= _tol(upper):
        return CoverSolution(True, best, upper, min(lower, upper), stats)
    slack = gap + _tol(upper)
    ones = np.flatnonzero(d < -slack)
    free = np.setdiff1d(np.flatnonzero(d <= slack), ones).astype(np.int64)
    stats.free = int(free.size)
    rest = rhs - values[ones].sum(axis=0)
    if (rest <= 0).all():  # the forced robots cover alone; times are >= 0, so nothing else helps
        forced = float(times[ones].sum())
        return CoverSolution(True, np.sort(ones), forced, forced, stats)
    if _spent(deadline):
        return CoverSolution(True, best, upper, min(lower, upper), stats)
    found = _restricted(values, rhs, times, free, best, upper, stats, deadline, ones)
    if found is not None:
        chosen, objective, bound = found
        return CoverSolution(True, chosen, objective, min(max(lower, bound), objective), stats)
    return CoverSolution(True, best, upper, min(lower, upper), stats)


def _spent(deadline: float | None) -> bool:
    return deadline is not None and time.perf_counter() >= deadline


def cover_rhs(needs: FloatArray) -> FloatArray:
    """The right-hand side the covers are solved against: each need less ``EPSILON``."""
    return np.asarray(needs, dtype=np.float64) - EPSILON


def solve_cover(
    values: FloatArray,
    needs: FloatArray,
    times: FloatArray,
    time_limit: float | None = None,
    mip: str = "cpsat",
    root: Relaxation | None = None,
) -> CoverSolution:
    """Exact ``min times·x  s.t.  values^T x >= needs - EPSILON`` over binary x (see the module docstring).

    ``mip`` picks the solver of the residue left after fixing, a key of ``MIPS``: ``"cpsat"``
    (measured fastest on the hard families), ``"cbc"`` or ``"highs"``. ``root`` is this problem's ``relax(values, rhs(needs), times)``
    when the caller already has it (with at most ``ROWS_AT_ONCE`` rows).
    """
    started = time.perf_counter()
    deadline = None if time_limit is None else started + time_limit
    values = np.asarray(values, dtype=np.float64)
    rhs = cover_rhs(needs)
    times = np.asarray(times, dtype=np.float64)
    stats = CoverStats(columns=int(values.shape[0]), mip=mip)
    if rhs.size <= ROWS_AT_ONCE:
        out = _solve_rows(values, rhs, times, stats, deadline, root)
        stats.seconds = time.perf_counter() - started
        return out
    # Row generation: the rows hardest to cover first (need against the best robots' values).
    top = np.sort(values, axis=0)[-3:].sum(axis=0)
    active = np.argsort(-(rhs / np.maximum(top, 1e-12)), kind="stable")[:ROWS_AT_ONCE]
    while True:
        out = _solve_rows(values[:, active], rhs[active], times, stats, deadline)
        if not out.feasible:
            stats.seconds = time.perf_counter() - started
            return out
        supply = values[out.chosen].sum(axis=0)
        short = np.flatnonzero(supply < rhs - 1e-12)
        if short.size == 0:
            stats.seconds = time.perf_counter() - started
            return out
        worst = short[np.argsort((supply[short] - rhs[short]) / np.maximum(rhs[short], 1e-12))][:ROWS_AT_ONCE]
        active = np.union1d(active, worst)
