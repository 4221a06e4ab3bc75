"""The nominal split's neighbour list kept from tick to tick (velocity mode, `cbf_split_list`): while
it holds it has every pair the search must find, and a flight with it is bit for bit a flight that
searches from scratch every tick."""

from __future__ import annotations

import numpy as np

import swarm_mav.control.cbf_split_list as cbf_split_list
import swarm_mav.control.filter_stage as filter_stage
from swarm_mav.control.cbf_neighbours import _terms, vehicle_spreads
from swarm_mav.control.filter_stage import FilterState, filter_step
from swarm_mav.control.safety_filter import FilterParams, _lazy_tree
from swarm_mav.safety import saturate_norm

DT = 0.02
PRM = FilterParams("velocity", 1.0, 5.0, 2.0, dt_s=DT, split="nominal", right_hand_deg=10.0)


def _ring(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A ring closing in on itself (the swarm1000 circle's kind of motion) with a jitter, in 3D."""
    rng = np.random.default_rng(seed)
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([np.cos(th), np.sin(th), np.zeros(n)])
    p = 1.6 * n / (2 * np.pi) * ring + rng.normal(size=(n, 3)) * [0.2, 0.2, 0.0]
    return p, ring


def test_a_flight_with_the_kept_list_is_the_flight_that_searches_every_tick(monkeypatch):
    """120 ticks of a ring closing to inside its barriers (jams, deviation rounds, vehicles leaving
    their terms): every tick's filter (as filter_step calls it, with the list kept) is bit for bit the
    filter searching its neighbours from scratch on the same inputs, while the list was kept across
    most ticks and had vehicles over their terms searched with balls."""
    n = 90
    p, ring = _ring(n, 1)
    v = np.zeros_like(p)
    count = {"build": 0, "outgrown": 0, "ticks": 0, "held": 0}
    build, out, fleet = cbf_split_list._build, cbf_split_list._outgrown, filter_stage.filter_fleet

    def counted_build(*args):
        count["build"] += 1
        return build(*args)

    def counted_out(*args):
        r = out(*args)
        count["outgrown"] += 0 if r is None else int(r.any())
        return r

    def both(p, v, x, params, mask, deviation, found, kept, keep):
        r = fleet(p, v, x, params, mask, deviation, found, kept, keep=keep)
        scratch = fleet(p, v, x, params, mask, deviation, found)
        assert keep and r.listed is not None and scratch.listed is None
        assert np.array_equal(r.command, scratch.command) and np.array_equal(r.braked, scratch.braked)
        assert np.array_equal(r.kinds, scratch.kinds) and np.array_equal(r.pairs, scratch.pairs)
        assert r.min_separation_m == scratch.min_separation_m
        count["ticks"] += 1
        count["held"] += int(r.active.sum())
        return r

    monkeypatch.setattr(cbf_split_list, "_build", counted_build)
    monkeypatch.setattr(cbf_split_list, "_outgrown", counted_out)
    monkeypatch.setattr(filter_stage, "filter_fleet", both)
    state = FilterState.start(n)
    for k in range(120):
        x_nom, _ = saturate_norm(-1.2 * ring + 0.8 * np.roll(ring, 3, axis=0) * (k % 40 < 5), PRM.limit)
        r, state = filter_step(state, k * DT, p, v, x_nom, PRM)
        p, v = p + DT * r.command, r.command.copy()
    assert count["ticks"] == 120 and count["held"] > 1000
    assert count["build"] < 40 and count["outgrown"] > 0


def test_while_the_list_holds_it_has_every_pair_within_the_terms_radius(monkeypatch):
    """Built on one fleet, then the fleet moved (an affine map and residuals up to the skin), its
    velocities and nominals changed and its deviation bounds grown: where `_outgrown` says the list
    holds, every pair of two vehicles within their terms that is closer than radius(s_i + s_j,
    join(q_i, q_j)) (the search's criterion, checked on all pairs) is in the list, where a list built
    without skins misses some."""
    rng = np.random.default_rng(2)
    n = 150
    p0 = np.column_stack([rng.uniform(-12, 12, size=(n, 2)), np.zeros(n)])
    v0 = 0.2 * p0 + rng.normal(size=(n, 3)) * [0.5, 0.5, 0.0]
    xn0, _ = saturate_norm(v0 + rng.normal(size=(n, 3)) * [0.3, 0.3, 0.0], PRM.limit)
    idx, reach = np.arange(n), np.full(n, PRM.limit)
    dev0 = np.abs(rng.normal(size=n)) * 0.3
    s0, q0, *_ = _terms(p0, v0, idx, reach, PRM, xn0, dev0, vehicle_spreads(p0, v0, idx, PRM, xn0))
    kept = cbf_split_list._build(_lazy_tree(p0)(), p0, v0, xn0, idx, PRM, s0, q0)
    listed = {tuple(pair) for pair in kept.pairs}
    for name in ("SKIN_P_M", "SKIN_S_MPS", "SKIN_Q_MPS"):
        monkeypatch.setattr(cbf_split_list, name, 0.0)
    bare = {tuple(pair) for pair in cbf_split_list._build(_lazy_tree(p0)(), p0, v0, xn0, idx, PRM, s0, q0).pairs}
    monkeypatch.undo()
    checked = missed = 0
    for _ in range(8):
        H = np.eye(3) + rng.normal(size=(3, 3)) * 0.01 * [[1, 1, 0], [1, 1, 0], [0, 0, 0]]
        p = p0 @ H + rng.normal(size=3) * [3, 3, 0] + rng.uniform(-1, 1, size=(n, 3)) * [0.35, 0.35, 0.0]
        v = v0 + rng.normal(size=(n, 3)) * [0.1, 0.1, 0.0]
        xn, _ = saturate_norm(xn0 + rng.normal(size=(n, 3)) * [0.1, 0.1, 0.0], PRM.limit)
        dev = dev0 + np.abs(rng.normal(size=n)) * 0.1
        s, q, join, radius, _ = _terms(p, v, idx, reach, PRM, xn, dev, vehicle_spreads(p, v, idx, PRM, xn))
        over = cbf_split_list._outgrown(kept, p, xn, idx, PRM, s, q)
        if over is None:
            continue
        i, j = np.triu_indices(n, 1)
        d = np.linalg.norm(p[i] - p[j], axis=1)
        need = (d < radius(s[i] + s[j], join(q[i], q[j]))) & ~over[i] & ~over[j]
        assert {(a, b) for a, b in zip(i[need], j[need], strict=True)} <= listed
        checked += int(need.sum())
        missed += len({(a, b) for a, b in zip(i[need], j[need], strict=True)} - bare)
    assert checked > 500 and missed > 0  # (a list built with no skins misses some)


def test_a_rounds_pairs_are_the_kept_ones_with_the_new_put_in_their_places():
    """grown_pairs puts the grown vehicles' new pairs into the sorted kept ones (`_merged`) instead of
    sorting them all again: the same array as `_canonical` of both, for kept lists of any size, new
    pairs before, between and after the kept ones; a kept list out of order is sorted whole."""
    from swarm_mav.control.cbf_neighbours import _canonical, _merged

    rng = np.random.default_rng(8)
    n = 400
    for size in (0, 1, 7, 300):
        every = _canonical(rng.integers(0, n, size=(3 * size + 40, 2)), n)
        every = every[every[:, 0] < every[:, 1]]
        key = every[:, 0] * n + every[:, 1]
        every = every[np.flatnonzero(np.r_[True, key[1:] != key[:-1]])]  # unique pairs
        new = rng.random(len(every)) < 0.3
        kept, fresh = every[~new][:size], every[new]
        flipped = fresh[:, ::-1]  # as a search finds them, then made canonical
        merged = _merged(kept, _canonical(flipped, n), n)
        assert np.array_equal(merged, _canonical(np.vstack([kept, fresh]), n))
    shuffled = kept[rng.permutation(len(kept))]
    assert np.array_equal(_merged(shuffled, fresh, n), _canonical(np.vstack([kept, fresh]), n))


def test_the_two_spreads_share_the_positions_fit():
    """vehicle_spreads fits the velocities and the nominals over the same positions: one fit basis
    (`_fit_basis`) for both gives every bit of two fits made apart; and the list's pairs stay canonical."""
    from swarm_mav.control.cbf_neighbours import _canonical, closing_spread

    p, ring = _ring(70, 3)
    rng = np.random.default_rng(3)
    v = -0.5 * ring + rng.normal(size=p.shape) * 0.1
    x_nom, _ = saturate_norm(1.5 * ring + rng.normal(size=p.shape) * 0.2, PRM.limit)  # opening: residuals
    idx = np.arange(2, 70)
    s_v, s_x = vehicle_spreads(p, v, idx, PRM, x_nom)
    assert np.array_equal(s_v, closing_spread(p[idx], v[idx]))
    assert np.array_equal(s_x, closing_spread(p[idx], x_nom[idx]))
    reach, dev = np.full(70, PRM.limit), np.zeros(70)
    pairs, _, kept = cbf_split_list.split_pairs(None, _lazy_tree(p[idx]), p, v, x_nom, idx, reach, PRM, dev, (s_v, s_x))
    assert len(pairs) and np.array_equal(pairs, _canonical(pairs, 70))


def test_a_rounds_search_with_the_ticks_rows_computed_once_finds_what_it_finds_alone():
    """The rounds of a tick share `alike` (the [p, v, nominal] rows and join's cap) instead of computing
    them in each search: `_terms`, grown_pairs and split_pairs give every bit they give without it."""
    from swarm_mav.control.cbf_neighbours import alike, grown_pairs

    p, ring = _ring(90, 5)
    rng = np.random.default_rng(5)
    v = -0.5 * ring + rng.normal(size=p.shape) * 0.1
    x_nom, _ = saturate_norm(1.5 * ring + rng.normal(size=p.shape) * 0.4, PRM.limit)
    idx = np.arange(3, 90)
    reach, dev = np.full(90, PRM.limit), rng.uniform(0.0, 1.0, size=90)
    spreads, tick = vehicle_spreads(p, v, idx, PRM, x_nom), alike(p, v, x_nom, idx, PRM)
    with_cap = _terms(p, v, idx, reach, PRM, x_nom, dev, spreads, tick.cap)
    alone = _terms(p, v, idx, reach, PRM, x_nom, dev, spreads)
    assert all(np.array_equal(u, w) for u, w in zip(with_cap[:2], alone[:2], strict=True))
    for top in (float(alone[1].max()), 2.0 * PRM.limit):
        assert with_cap[2](top, top) == alone[2](top, top)
    assert with_cap[2](top, top) < 2 * top  # (where the cap binds too)
    tree = _lazy_tree(p[idx])
    listed, _, kept = cbf_split_list.split_pairs(None, tree, p, v, x_nom, idx, reach, PRM, dev, spreads, tick)
    bare, _, _ = cbf_split_list.split_pairs(None, tree, p, v, x_nom, idx, reach, PRM, dev, spreads)
    assert np.array_equal(listed, bare) and len(listed) > 20
    grown, dev2 = idx[::7], dev.copy()
    dev2[grown] = 2.0 * PRM.limit
    got = grown_pairs(tree(), p, v, idx, reach, PRM, x_nom, dev2, grown, listed, spreads, tick)
    assert np.array_equal(got, grown_pairs(tree(), p, v, idx, reach, PRM, x_nom, dev2, grown, listed, spreads))
    assert len(got) > len(listed)


def test_the_lists_search_radius_test_is_the_one_step_test_bit_for_bit():
    """split_pairs keeps a list's pairs within the search's radius of their terms (`_in_search`) by a
    first test against each vehicle's radius with the fleet's largest terms, then the pair's own: the
    same pairs, in the same order, as the one test d < radius(s_a + s_b, join(q_a, q_b)) on every pair,
    for terms with outliers (the first test then drops little) and without (it drops most), pairs at
    exactly their radius, and no pairs."""
    rng = np.random.default_rng(11)
    p, ring = _ring(200, 11)
    v = -0.5 * ring + rng.normal(size=p.shape) * 0.1
    x_nom, _ = saturate_norm(1.5 * ring + rng.normal(size=p.shape) * 0.3, PRM.limit)
    idx = np.arange(200)
    reach = np.full(200, PRM.limit)
    dropped = kept_total = 0
    for outliers in (0, 3):
        dev = rng.uniform(0.0, 0.3, size=200)
        dev[rng.choice(200, outliers, replace=False)] = 2.0 * PRM.limit
        s, q, join, radius, _ = _terms(p, v, idx, reach, PRM, x_nom, dev, vehicle_spreads(p, v, idx, PRM, x_nom))
        ends = np.array(np.triu_indices(200, 1))
        d = rng.uniform(0.0, 2.0 * float(radius(2 * s.max(), join(q.max(), q.max()))), size=ends.shape[1])
        one = radius(s.take(ends[0]) + s.take(ends[1]), join(q.take(ends[0]), q.take(ends[1])))
        d[::97] = one[::97]  # at exactly the radius: out (d < radius)
        want = (d < one).nonzero()[0]
        got = cbf_split_list._in_search(ends, d, s, q, join, radius)
        assert got.dtype == want.dtype and np.array_equal(got, want)
        top = radius(s + s.max(), join(q, q.max()))
        first = d < np.minimum(top.take(ends[0]), top.take(ends[1]))
        dropped, kept_total = dropped + int((~first).sum()), kept_total + len(want)
        assert first[want].all() and 0 < len(want) < first.sum()
    assert dropped > 1000 and kept_total > 1000
    assert len(cbf_split_list._in_search(np.empty((2, 0), dtype=np.intp), np.empty(0), s, q, join, radius)) == 0


def test_a_lists_build_without_the_differences_finds_the_same_pairs():
    """A list's build asks the search for its pairs and distances only (`_tree_pairs(differences=False)`:
    the distances from the positions, not from the [p, v, nominal] differences): the same pairs, the
    same distances and the same closest one as with the differences."""
    from swarm_mav.control.cbf_neighbours import _tree_pairs

    p, ring = _ring(150, 4)
    rng = np.random.default_rng(4)
    v = -0.5 * ring + rng.normal(size=p.shape) * 0.1
    x_nom, _ = saturate_norm(1.5 * ring + rng.normal(size=p.shape) * 0.3, PRM.limit)
    idx = np.arange(5, 150)
    dev = rng.uniform(0.0, 0.3, size=150)
    dev[[9, 40]] = 2.0 * PRM.limit  # two far-reaching vehicles: balls of their own
    s, q, join, radius, _ = _terms(p, v, idx, np.full(150, PRM.limit), PRM, x_nom, dev,
                                   vehicle_spreads(p, v, idx, PRM, x_nom))
    tree = _lazy_tree(p[idx])()
    with_diff = _tree_pairs(tree, p, v, x_nom, idx, s, q, join, radius)
    bare = _tree_pairs(tree, p, v, x_nom, idx, s, q, join, radius, differences=False)
    assert with_diff[1] is not None and bare[1] is None and len(with_diff[0]) > 100
    assert np.array_equal(bare[0], with_diff[0]) and np.array_equal(bare[2], with_diff[2])
    assert bare[3] == with_diff[3]
