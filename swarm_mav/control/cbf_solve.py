"""The safety filter's solving of its rows, for the whole fleet at once. Pure numpy (and the solvers).

`safety_filter.build_constraints` gives every vehicle its rows a . x <= b (`Constraints`). Here each
vehicle's own QP (the split form) is solved: in closed form where one row binds (`_one_active`), or two
or three (`cbf_closed_form`), else by DAQP (`cbf_qp.solve_qps`); then the vehicles whose own QPs are
infeasible (a jam) are solved together under the whole pair constraints (`cbf_qp.solve_group`), and
their neighbours take what is left (`solve_rows`). A tick of the nominal split solves its rows in
rounds that add a few rows each (`safety_filter._fleet_nominal`): each vehicle's split QP is its own,
so a round re-solves only the vehicles whose rows changed (`split_pass`), bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from swarm_mav.control.cbf_closed_form import few_active, no_command, one_active, rank_rows
from swarm_mav.control.cbf_qp import FEAS_TOL, Memo, Problem, evade, saturate_rows, solve_group, solve_qps
from swarm_mav.control.cbf_rows import dot_rows, pair_columns
from swarm_mav.control.norms import row_norms

if TYPE_CHECKING:
    from swarm_mav.control.safety_filter import FilterParams

__all__ = ["FLAG_BRAKED", "FLAG_DEADLOCK", "FLAG_YIELD", "KIND_CEILING", "KIND_FENCE", "KIND_PAIR", "KIND_SPEED",
           "Constraints", "Jam", "Kept", "Pass", "binding", "kept_pass", "solve_pass", "solve_rows"]

KIND_PAIR, KIND_FENCE, KIND_CEILING, KIND_SPEED = 1, 2, 4, 32  # bits of FilterResult.kinds
FLAG_BRAKED, FLAG_DEADLOCK, FLAG_YIELD = 8, 16, 64  # FLAG_YIELD: the right-hand rule turned the nominal


@dataclass(frozen=True, eq=False)
class Constraints:
    """Rows a . x_owner <= b, each row's a of unit norm. owner, other : (M,) vehicle indices
    (other = -1 for the fence and ceiling); kind : (M,) KIND_*. sort : where the rows were built
    symmetric (`safety_filter.build_constraints`), (the order they were sorted in, the pair rows'
    count P): before the sort, pair row t < P and row P + t are the two rows of one pair (`rev`)."""

    owner: np.ndarray
    other: np.ndarray
    kind: np.ndarray
    a: np.ndarray
    b: np.ndarray
    sort: tuple[np.ndarray, int] | None = None

    def rev(self) -> np.ndarray | None:
        """(M,) for each pair row (i, j) the index of the row (j, i) (the others': their own), from the
        build's sort where it is known (a jam's tick asks; None: look it up, `_reverse_rows`)."""
        if self.sort is None:
            return None
        order, half = self.sort
        at = np.empty(len(order), dtype=np.intp)
        at[order] = np.arange(len(order))
        partner = np.arange(len(order))
        partner[:half], partner[half:2 * half] = partner[half:2 * half].copy(), partner[:half].copy()
        return at.take(partner.take(order))

    def __len__(self) -> int:
        return len(self.b)

    def select(self, rows: np.ndarray, b: np.ndarray | None = None) -> Constraints:
        """The rows `rows` (bool (M,)), with b (M,) in place of self.b where given (sort not kept)."""
        at = rows.nonzero()[0]  # (take: a mask's rows cost 2-5x as much)
        return Constraints(self.owner.take(at), self.other.take(at), self.kind.take(at), self.a.take(at, axis=0),
                           (self.b if b is None else b).take(at))



def _row_max(owner: np.ndarray, value: np.ndarray) -> np.ndarray:
    """For each owner of the owner-sorted rows, the index of its row of largest value (the first
    such row on a tie)."""
    if not len(owner):
        return np.empty(0, dtype=np.intp)
    start = np.concatenate([[True], owner[1:] != owner[:-1]]).nonzero()[0]
    peak = np.maximum.reduceat(value, start)
    is_peak = value == np.repeat(peak, np.diff(np.append(start, len(owner))))
    return np.minimum.reduceat(np.where(is_peak, np.arange(len(owner)), len(owner)), start)


def _one_active(xn: np.ndarray, cons: Constraints, slack: np.ndarray,
                limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closed form where one constraint is active at the solution: project the nominal onto
    the vehicle's most violated row. The projection is the nearest point of that half-space, which
    holds the whole feasible set, so if it also meets every other row and the norm it is the QP's
    answer. Returns (rows broken per vehicle (N,), candidate x (N, k), ok (N,))."""
    N = len(xn)
    viol = slack > 0
    n_viol = np.bincount(cons.owner[viol], minlength=N)
    top = _row_max(cons.owner, slack)  # each owner's most violated row
    top = top[slack[top] > 0]
    cand = xn.copy()
    cand[cons.owner.take(top)] -= slack.take(top)[:, None] * cons.a.take(top, axis=0)
    hit = n_viol > 0
    miss = (dot_rows(cons.a, cand.take(cons.owner, axis=0)) - cons.b > FEAS_TOL) & hit.take(cons.owner)
    bad = np.bincount(cons.owner[miss], minlength=N) > 0
    ok = hit & ~bad & (row_norms(cand) <= limit)
    return n_viol, cand, ok


def _problems(xn: np.ndarray, cons: Constraints, idx: np.ndarray) -> list[Problem]:
    """The vehicles idx's own QPs: (nominal, rows a, b) each (cons is owner-sorted)."""
    start = np.searchsorted(cons.owner, idx, side="left")
    stop = np.searchsorted(cons.owner, idx, side="right")
    a_rows = np.ascontiguousarray(cons.a)
    return [(xn[i], a_rows[s:e], cons.b[s:e]) for i, s, e in zip(idx, start, stop, strict=True)]


def solve_pass(xn: np.ndarray, v: np.ndarray, cons: Constraints, params: FilterParams,
                brake: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x (N, k), changed (N,), braked (N,)). Rows of vehicles that break nothing are xn's rows;
    braked vehicles get their evasive brake (with brake=False: xn's rows, for the caller to fill).
    Where the rows are of a few vehicles (a later round's, a jam's neighbours'), those are solved as a
    fleet of their own (`_held_pass`): each one's answer is a function of its rows, nominal and
    velocity only, and they keep their order (so do the QPs handed to the solver), so every bit is
    the same, without a small pass's many whole-fleet (N,) arrays."""
    N = len(xn)
    held = np.zeros(N, dtype=bool)
    held[cons.owner] = True
    at = held.nonzero()[0]
    if 2 * len(at) > N:  # (most of the fleet: the pass as it is)
        return _held_pass(xn, v, cons, params, brake)
    pos = np.full(N, -1, dtype=np.intp)
    pos[at] = np.arange(len(at))
    mine = Constraints(pos.take(cons.owner), cons.other, cons.kind, cons.a, cons.b)
    x_at, changed_at, braked_at = _held_pass(xn.take(at, axis=0), v.take(at, axis=0), mine, params, brake)
    x, changed, braked = xn.copy(), np.zeros(N, dtype=bool), np.zeros(N, dtype=bool)
    x[at], changed[at], braked[at] = x_at, changed_at, braked_at
    return x, changed, braked


def _rank_first(params: FilterParams) -> bool:
    """Rank every violating vehicle's rows before the one-row closed form (velocity mode: the closing
    circle's passes leave 59 % of them to the two- and three-row forms, so the ranking is needed anyway),
    or only the ones `_one_active` leaves (acceleration mode: it serves most, and the ranking of the
    rest is smaller). Either gives every bit of the other; only the cost differs."""
    return params.mode == "velocity"


def _held_pass(xn: np.ndarray, v: np.ndarray, cons: Constraints, params: FilterParams,
               brake: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`solve_pass` of the vehicles xn (N, k), v (N, k) under their rows cons (owner-sorted). With the
    closed forms, the rows of the vehicles that break one are ranked (`rank_rows`) for one binding row
    (`one_active`: rank 0), two or three (`few_active`) and none within the limit (`no_command`): where
    `_rank_first`, once for all of them, else after `_one_active` for the vehicles it left (the same bits)."""
    slack = dot_rows(cons.a, xn.take(cons.owner, axis=0)) - cons.b
    x = xn.copy()
    ranked = None  # the closed forms' ranking of each vehicle's rows
    if params.closed_form and _rank_first(params):
        changed = np.bincount(cons.owner[slack > 0], minlength=len(xn)) > 0
        ok = np.zeros(len(xn), dtype=bool)
        if changed.any():
            ranked = rank_rows(xn, cons.owner, cons.a, cons.b, changed, slack=slack)
            cand, ok_one = one_active(xn, cons.a, cons.b, slack, ranked, params.limit)
            x[ranked[0][ok_one]], ok[ranked[0][ok_one]] = cand[ok_one], True
            if not ok_one.all():  # two or three binding rows, in closed form for all at once
                x2, ok2 = few_active(xn, cons.owner, cons.a, cons.b, changed & ~ok, params.limit, ranked=ranked,
                                     skip=ok_one)
                _put_rows(x, x2, ok2)
                ok |= ok2
    else:
        n_viol, cand, ok = _one_active(xn, cons, slack, params.limit)
        _put_rows(x, cand, ok)
        changed = n_viol > 0
        if params.closed_form and (changed & ~ok).any():
            ranked = rank_rows(xn, cons.owner, cons.a, cons.b, changed & ~ok, slack=slack)
            x2, ok2 = few_active(xn, cons.owner, cons.a, cons.b, changed & ~ok, params.limit, ranked=ranked)
            _put_rows(x, x2, ok2)
            ok |= ok2
    need = (changed & ~ok).nonzero()[0]
    braked = np.zeros(len(xn), dtype=bool)
    if need.size:
        problems = _problems(xn, cons, need)
        hopeless = np.zeros(len(need), dtype=bool)  # infeasible in closed form (`no_command`): no QP to solve
        if params.closed_form:
            hopeless = no_command(xn, cons.owner, cons.a, cons.b, changed & ~ok, params.limit, ranked=ranked).take(need)
        tried = (~hopeless).nonzero()[0]
        for r, sol in zip(tried, solve_qps([problems[r] for r in tried], params), strict=True):
            hopeless[r] = sol is None
            if sol is not None:
                x[need[r]] = sol
        failed = hopeless.nonzero()[0]
        braked[need[failed]] = True
        if failed.size and brake:
            x[need[failed]] = evade([problems[r] for r in failed], v[need[failed]], params)
    at = changed.nonzero()[0]
    if at.size:  # never over the limit, not even by rounding
        x[at] = saturate_rows(x.take(at, axis=0), params.limit)
    return x, changed, braked


def _put_rows(x: np.ndarray, y: np.ndarray, rows: np.ndarray) -> None:
    """x[rows] = y[rows] for a bool (N,) mask, through its indices (a mask's rows cost 2-5x as much)."""
    at = rows.nonzero()[0]
    x[at] = y.take(at, axis=0)


def _group_rows(x: np.ndarray, cons: Constraints, group: np.ndarray,
                rev: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The group's rows for `solve_group` (own, oth, a, h over group positions): the whole pair
    constraint a . (x_i - x_j) <= b_ij + b_ji once per pair inside the group; for a pair with an
    outsider j (command fixed) a . x_i <= b_ij + (b_ji - a_ji . x_j), what j's half leaves;
    one-vehicle rows as they are."""
    pos = np.full(len(x), -1)
    pos[group] = np.arange(len(group))
    rows = (pos[cons.owner] >= 0).nonzero()[0]
    pair = cons.kind[rows] == KIND_PAIR
    other = np.where(pair, cons.other[rows], cons.owner[rows])
    inside = pair & (pos[other] >= 0)
    keep = ~inside | (cons.owner[rows] < other)
    rows, pair, inside, other = rows[keep], pair[keep], inside[keep], other[keep]
    h = cons.b[rows].copy()
    h[pair] += cons.b[rev[rows[pair]]]
    out = pair & ~inside
    h[out] -= dot_rows(cons.a[rev[rows[out]]], x[other[out]])
    return pos[cons.owner[rows]], np.where(inside, pos[other], -1), cons.a[rows], h


def _reverse_rows(cons: Constraints, n: int) -> np.ndarray:
    """(M,) for each pair row (i, j) the index of the row (j, i) of the same pair (others: itself)."""
    rev = np.arange(len(cons))
    rows = (cons.kind == KIND_PAIR).nonzero()[0]
    key = cons.owner[rows] * n + cons.other[rows]
    order = np.argsort(key)
    at = np.searchsorted(key[order], cons.other[rows] * n + cons.owner[rows])
    rev[rows] = rows[order[np.minimum(at, len(rows) - 1)]]
    return rev


def solve_rows(xn: np.ndarray, v: np.ndarray, cons: Constraints, params: FilterParams,
               before: Kept | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Kept]:
    """The split QPs (`solve_pass`). The split form trusts each neighbour to meet its half; a
    vehicle pressed from several sides (a jam) cannot, and its neighbours, keeping to their halves,
    would close in on it. So the vehicles whose split QPs are infeasible are solved together, one
    QP with whole pair constraints (`solve_group`); then each of their neighbours takes what the
    group's fixed commands leave of the whole pair constraint (its row's b less what the group
    member missed its half by) and solves again. braked : the vehicles still infeasible (their
    least violation is sent, reported). first : (N, k) the split pass's commands (it decides who is
    jammed: `filter_fleet` checks its bounds on both). before : the passes of an earlier round of
    the tick (the same nominals), whose answers are kept where a vehicle's rows are the same
    (`kept_pass`), and its jam's answer where its arguments are the same (`_solved_group`); this
    round's are returned for the next."""
    split = kept_pass(xn, v, cons, params, None if before is None else before[0], brake=False)
    x, changed, braked, first = split.x.copy(), split.changed.copy(), split.braked.copy(), split.x.copy()
    if not braked.any():
        return x, changed, braked, first, (split, None if before is None else before[1],
                                           None if before is None else before[2])
    N = len(xn)
    built = cons.rev()
    rev = _reverse_rows(cons, N) if built is None else built
    group = braked.nonzero()[0]
    jam = _solved_group((xn[group], v[group], *_group_rows(x, cons, group, rev)), params,
                        None if before is None else before[2])
    xg, ok, big = jam.out
    x[group], braked[group] = saturate_rows(xg, params.limit), ~ok  # never over, not even by rounding
    if big.any():  # components too large for one QP: each vehicle its own evasive brake
        x[group[big]] = evade(_problems(xn, cons, group[big]), v[group[big]], params)
    fixed = np.zeros(N, dtype=bool)
    fixed[group] = True
    facing = ((cons.kind == KIND_PAIR) & fixed[cons.other] & ~fixed[cons.owner]).nonzero()[0]  # rows to the group
    back = rev.take(facing)  # the group members' rows of those pairs: what each missed its half by
    miss = dot_rows(cons.a.take(back, axis=0), x.take(cons.owner.take(back), axis=0)) - cons.b.take(back)
    over = miss > FEAS_TOL
    take = np.zeros(len(cons), dtype=bool)
    take[facing[over]] = True
    if take.any():
        b = cons.b.copy()
        b[facing[over]] = cons.b.take(facing[over]) - miss[over]
        redo = np.zeros(N, dtype=bool)
        redo[cons.owner[take]] = True
        sel = redo[cons.owner]
        sub = cons.select(sel, b)
        around = kept_pass(xn, v, sub, params, None if before is None else before[1])
        x2, ch2, br2 = around.x, around.changed, around.braked
        at = redo.nonzero()[0]
        x[at], changed[at], braked[at] = x2.take(at, axis=0), changed.take(at) | ch2.take(at), br2.take(at)
        return x, changed, braked, first, (split, around, jam)
    return x, changed, braked, first, (split, None if before is None else before[1], jam)


JamArgs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # solve_group's (xn ... h)


@dataclass(frozen=True, eq=False)
class Jam:
    """A jam's joint QP (`cbf_qp.solve_group`): its arguments (less the params), its answer, and the
    answers of its components so far this tick (`cbf_qp.Memo`, shared by the rounds' jams)."""

    args: JamArgs
    out: tuple[np.ndarray, np.ndarray, np.ndarray]
    memo: Memo


def _solved_group(args: JamArgs, params: FilterParams, before: Jam | None) -> Jam:
    """solve_group(*args, params), or before's answer where before's arguments are these, every bit
    (a later round of a tick often leaves the jam's rows as they were: its answer is the same); else
    its components' answers where before's jams had them, every bit (`cbf_qp.solve_group`'s memo)."""
    if before is not None and all(np.array_equal(u, w) for u, w in zip(before.args, args, strict=True)):
        return before
    memo: Memo = {} if before is None else before.memo
    return Jam(args, solve_group(*args, params, memo=memo), memo)


@dataclass(frozen=True, eq=False)
class Pass:
    """A pass of `solve_pass`: its rows, whether it braked, and x (N, k), changed (N,), braked (N,)."""

    cons: Constraints
    brake: bool
    x: np.ndarray
    changed: np.ndarray
    braked: np.ndarray


Kept = tuple[Pass, "Pass | None", "Jam | None"]  # a round's split pass, its jam's neighbours' pass, its jam's QP


def kept_pass(xn: np.ndarray, v: np.ndarray, cons: Constraints, params: FilterParams, before: Pass | None = None,
              brake: bool = True) -> Pass:
    """`solve_pass`, re-solving only the vehicles whose rows differ from before's (a pass of the same
    nominals xn and velocities v): each vehicle's split QP (and brake) is its own, from its rows, its
    nominal and its velocity, so the others' answers are before's, bit for bit. A round of the nominal
    split adds rows about a few vehicles only."""
    if before is None or before.brake != brake or len(before.x) != len(xn):
        return Pass(cons, brake, *solve_pass(xn, v, cons, params, brake))
    redo = _rows_differ(before.cons, cons, len(xn))
    x, changed, braked = before.x.copy(), before.changed.copy(), before.braked.copy()
    if redo.any():
        sel = redo.take(cons.owner)
        sub = cons.select(sel)
        x2, ch2, br2 = solve_pass(xn, v, sub, params, brake)
        at = redo.nonzero()[0]
        x[at], changed[at], braked[at] = x2.take(at, axis=0), ch2.take(at), br2.take(at)
    return Pass(cons, brake, x, changed, braked)


def _rows_differ(old: Constraints, new: Constraints, n: int) -> np.ndarray:
    """(n,) the vehicles whose rows (owner-sorted: their count, and each row's other, kind, a and b in
    order) are not the same in new as in old."""
    count_old, count_new = np.bincount(old.owner, minlength=n), np.bincount(new.owner, minlength=n)
    differ = count_old != count_new
    rows = (~differ.take(new.owner)).nonzero()[0]
    own = new.owner.take(rows)
    at = (np.cumsum(count_old) - count_old).take(own) + rows - (np.cumsum(count_new) - count_new).take(own)
    bad = (new.other.take(rows) != old.other.take(at)) | (new.kind.take(rows) != old.kind.take(at))
    bad |= (new.b.take(rows) != old.b.take(at)) | (new.a.take(rows, axis=0) != old.a.take(at, axis=0)).any(axis=1)
    differ[own[bad]] = True
    return differ


def binding(x: np.ndarray, cons: Constraints, changed: np.ndarray,
             braked: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n_active (N,), kinds (N,) uint8, pairs (M, 2)) of the rows that bind at x."""
    N = len(x)
    tight = dot_rows(cons.a, x.take(cons.owner, axis=0)) - cons.b >= -1e-6
    tight &= changed.take(cons.owner)
    n_active = np.bincount(cons.owner[tight], minlength=N)
    kinds = np.zeros(N, dtype=np.uint8)
    np.bitwise_or.at(kinds, cons.owner[tight], cons.kind[tight])
    kinds[braked] |= FLAG_BRAKED
    pair_rows = tight & (cons.kind == KIND_PAIR)
    return n_active, kinds, pair_columns(cons.owner[pair_rows], cons.other[pair_rows])
