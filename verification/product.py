"""The product of a labelled HLM with its task's automaton, and the task's maximum probability.

The product (:func:`build_product`) pairs an HLM state with an automaton state. It starts in
``(initial, step(q0, L(initial)))``: the automaton reads the initial state's labels first. From
``(s, q)`` with ``q`` not accepting, every subsystem ``c`` available in ``s`` is a choice that moves
to ``(succ(c), step(q, L(succ(c))))`` with probability ``p_c`` and to ``(fail, step(q, {}))``
otherwise; an absorbing state (``end`` or ``fail``) has one choice, reading its own labels again.
States whose automaton state is accepting are the target: every continuation satisfies the
formula there. The task's maximum probability is the maximum probability of reaching the target,
Storm's ``Pmax=? [ FORMULA ]`` on the labelled HLM (:mod:`hlm.labelled`), and an optimal
meta-policy has memory: the automaton state.

The product is a *parametric* MDP in which subsystem ``c``'s parameter ``p_c`` is shared by every
product state where ``c`` may start (its low-level behaviour does not depend on the automaton
state): :class:`Product` keeps the rows' subsystems, and :meth:`Product.mdp` instantiates them.

:func:`check_task` computes sound lower and upper bounds by interval iteration
(:func:`verification.mdp.max_reach_interval_iteration`); a verdict against a threshold within
:data:`verification.decide.NEAR` of the value is decided in exact rational arithmetic
(:meth:`TaskResult.holds`): the optimal value is that of a deterministic policy whose exact value
is a fixed point of the Bellman operator (a fixed point is at least the least one, which is the
optimum), found by exact policy improvement from the iteration's policy.

Size is bounded: a product of more than :data:`MAX_PRODUCT_STATES` states is refused.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, dijkstra

from hlm.build import ParamValues, _blocks
from hlm.errors import ConvergenceError, ParameterError
from hlm.labelled import LabelledHLM
from verification.decide import Number, at_least
from verification.mdp import SparseMDP, max_reach_interval_iteration

MAX_PRODUCT_STATES = 20_000_000
"""Most product states built."""
DENSE_PAIRS = 20_000_000
"""Most (HLM state, automaton state) pairs for which the product is made with arrays."""
DENSE_STEPS = 1_000_000
"""Most (automaton state, letter) pairs whose steps are tabled for it."""
EXACT_ROUNDS = 100
"""Most rounds of exact policy improvement at a threshold's edge."""


@dataclass(frozen=True)
class Product:
    """The product MDP of a labelled HLM and its task's automaton (module docstring).

    Attributes:
        hlm: The labelled HLM.
        hlm_state: Per product state, its HLM state; the initial product state first.
        aut_state: Per product state, its automaton state.
        accepting: Per product state, whether its automaton state is accepting (the target).
        row_group: The rows of product state x are ``row_group[x]`` to ``row_group[x + 1] - 1``.
        row_subsystem: Per row, its subsystem, or -1 for an absorbing state's row.
        row_succ: Per row, where success (or the absorbing state's step) leads.
        row_fail: Per row, where failure leads, or -1 for an absorbing state's row.
    """

    hlm: LabelledHLM
    hlm_state: np.ndarray
    aut_state: np.ndarray
    accepting: np.ndarray
    row_group: np.ndarray
    row_subsystem: np.ndarray
    row_succ: np.ndarray
    row_fail: np.ndarray

    @property
    def n_states(self) -> int:
        """Number of product states."""
        return int(self.hlm_state.size)

    @property
    def initial(self) -> int:
        """The initial product state (always 0)."""
        return 0

    @cached_property
    def known(self) -> np.ndarray:
        """:func:`absorbing_values` of the product (made once)."""
        out = absorbing_values(self)
        out.setflags(write=False)
        return out

    @cached_property
    def failure_satisfies(self) -> bool:
        """Whether some failure leads where the task is satisfied (then success is not always
        better than failure: the value is not monotone in the subsystems' probabilities)."""
        fails = self.row_fail[self.row_subsystem >= 0]
        return bool(fails.size and (self.known[fails] == 1).any())

    def mdp(self, p: np.ndarray) -> SparseMDP:
        """The product instantiated at the success probabilities ``p`` (subsystem order)."""
        rows = np.arange(self.row_subsystem.size)
        stutter = self.row_subsystem < 0
        prob = np.where(stutter, 1.0, p[np.maximum(self.row_subsystem, 0)])
        r = np.concatenate([rows, rows[~stutter]])
        c = np.concatenate([self.row_succ, self.row_fail[~stutter]])
        v = np.concatenate([prob, 1.0 - prob[~stutter]])
        nz = v > 0
        matrix = sp.csr_matrix((v[nz], (r[nz], c[nz])), shape=(rows.size, self.n_states))
        return SparseMDP(matrix=matrix, row_group=self.row_group)


def build_product(hlm: LabelledHLM) -> Product:
    """The product of a labelled HLM with its task's automaton, its reachable states in
    breadth-first order from the initial one.

    With at most :data:`DENSE_PAIRS` (HLM state, automaton state) pairs and
    :data:`DENSE_STEPS` (automaton state, letter) pairs, every pair's rows are made with arrays
    and the reachable ones kept (:func:`_build_dense`); otherwise the reachable pairs are
    explored one by one (:func:`_build_explored`). Both give the same product up to the order of
    states.

    Raises:
        ParameterError: The product would have more than :data:`MAX_PRODUCT_STATES` states.
    """
    n_aut = hlm.task.automaton.n_states
    if hlm.n_states * n_aut <= DENSE_PAIRS and n_aut * len(hlm.letters) <= DENSE_STEPS:
        return _build_dense(hlm)
    return _build_explored(hlm)


def _frozen(hlm: LabelledHLM, s_of: np.ndarray, q_of: np.ndarray, accepting: np.ndarray,
            arrays: Sequence[np.ndarray]) -> Product:
    for a in (*arrays, accepting, s_of, q_of):
        a.setflags(write=False)
    if s_of.size > MAX_PRODUCT_STATES:
        raise ParameterError(f"the product of the HLM with the task's automaton has more than "
                             f"{MAX_PRODUCT_STATES:,} states")
    return Product(hlm=hlm, hlm_state=s_of, aut_state=q_of, accepting=accepting, row_group=arrays[0],
                   row_subsystem=arrays[1], row_succ=arrays[2], row_fail=arrays[3])


def _build_dense(hlm: LabelledHLM) -> Product:
    """:func:`build_product` with arrays: rows of every pair, then the reachable pairs.

    The rows are made pair by pair, ``(s, q)`` in ascending order (the inner HLM states come
    first), each pair's subsystems in file order (an absorbing state's one row), so they are
    the forward graph's adjacency lists as they stand; each pair's failure edge comes first,
    then its rows' successes, the order in which :func:`_build_explored` meets them, so
    breadth-first search numbers the states as it does. The reachable pairs' rows are then
    gathered in that order: no sort.
    """
    aut = hlm.task.automaton
    nq, ns = aut.n_states, hlm.n_states
    lab = hlm.state_letter
    step = np.array([[aut.step(q, lt) for lt in hlm.letters] for q in range(nq)],
                    dtype=np.int64).reshape(nq, -1)
    acc_q = np.zeros(nq, dtype=bool)
    acc_q[list(aut.accepting)] = True
    open_q = np.flatnonzero(~acc_q)
    n_open = open_q.size
    choice_s, choice_c = hlm.choice_state, hlm.choice_subsystem
    n_choices = np.bincount(choice_s, minlength=ns)
    n_inner = int(np.count_nonzero(n_choices))
    if n_choices[:n_inner].min(initial=1) == 0:  # pragma: no cover - the labelled HLM lists inner ones first
        return _build_explored(hlm)
    # Inner rows, pair by pair: row (s, q, k) is choice first[s] + k; per choice and open q, its success.
    first = np.zeros(n_inner + 1, dtype=np.int64)
    np.cumsum(n_choices[:n_inner], out=first[1:])
    t = hlm.succ_array[choice_c]
    to = t[:, None] * nq + step[open_q][:, lab[t]].T  # (choice, open q) -> success pair code
    blk_len = np.repeat(n_choices[:n_inner], n_open)  # blocks (s, q): s, then q ascending
    blk_start = np.zeros(blk_len.size + 1, dtype=np.int64)
    np.cumsum(blk_len, out=blk_start[1:])
    n_rows = int(blk_start[-1])
    within = np.arange(n_rows, dtype=np.int64)
    qi = np.tile(np.arange(n_open, dtype=np.int64), n_inner)
    choice = np.repeat(np.repeat(first[:-1], n_open) - blk_start[:-1], blk_len) + within
    dst_inner = to.reshape(-1)[choice * n_open + np.repeat(qi, blk_len)]
    # Absorbing rows: (s, q) -> (s, step(q, L(s))), after the inner ones (s ascending).
    ab = np.arange(n_inner, ns, dtype=np.int64)
    ab_s = np.repeat(ab, n_open)
    ab_q = np.tile(open_q, ab.size)
    sub = np.concatenate([choice_c[choice], np.full(ab_s.size, -1, dtype=np.int64)])
    dst = np.concatenate([dst_inner, ab_s * nq + step[ab_q, lab[ab_s]]])
    inner_fail = hlm.fail * nq + step[open_q, lab[hlm.fail]]
    # The forward graph, pair by pair: the failure edge (inner pairs), then the successes.
    size = ns * nq
    n_blk = blk_len.size
    edges = np.empty(dst.size + n_blk, dtype=np.int64)
    edge_start = blk_start[:-1] + np.arange(n_blk, dtype=np.int64)
    edges[edge_start] = np.tile(inner_fail, n_inner)
    edges[within + np.repeat(np.arange(1, n_blk + 1, dtype=np.int64), blk_len)] = dst_inner
    edges[n_rows + n_blk:] = dst[n_rows:]
    inner_codes = np.repeat(np.arange(n_inner, dtype=np.int64) * nq, n_open) + np.tile(open_q, n_inner)
    codes = np.concatenate([inner_codes, ab_s * nq + ab_q])  # ascending
    lengths_by_blk = np.concatenate([blk_len, np.ones(ab_s.size, dtype=np.int64)])
    indptr = np.zeros(size + 1, dtype=np.int64)
    indptr[codes + 1] = lengths_by_blk + (np.arange(codes.size) < n_blk)
    np.cumsum(indptr, out=indptr)
    # float64 weights: csgraph takes them as they are (other types it converts, sorting each list).
    graph = sp.csr_matrix((np.ones(edges.size), edges, indptr), shape=(size, size))
    start = hlm.initial * nq + int(step[aut.initial, lab[hlm.initial]])
    order = breadth_first_order(graph, start, directed=True, return_predecessors=False)
    new = np.full(size, -1, dtype=np.int64)
    new[order] = np.arange(order.size)
    # The reachable pairs' rows, in the states' new order (a pair of an accepting q has none).
    code_start = np.zeros(size, dtype=np.int64)
    code_len = np.zeros(size, dtype=np.int64)
    code_start[codes] = np.concatenate([blk_start[:-1], n_rows + np.arange(ab_s.size, dtype=np.int64)])
    code_len[codes] = lengths_by_blk
    rows = _blocks(code_start, code_len, order)
    group = np.zeros(order.size + 1, dtype=np.int64)
    np.cumsum(code_len[order], out=group[1:])
    s_of, q_of = np.divmod(order, nq)
    fail_of = np.where(s_of < n_inner, new[hlm.fail * nq + step[q_of, lab[hlm.fail]]], -1)
    row_fail = np.repeat(fail_of, code_len[order])
    return _frozen(hlm, s_of, q_of, acc_q[q_of], (group, sub[rows], new[dst[rows]], row_fail))


def _build_explored(hlm: LabelledHLM) -> Product:
    """:func:`build_product` one reachable pair at a time (breadth-first, rows as they are met)."""
    aut = hlm.task.automaton
    states = hlm.states
    labels = [s.labels for s in states]
    fail_label = labels[hlm.fail]
    start = (hlm.initial, aut.step(aut.initial, labels[hlm.initial]))
    index: dict[tuple[int, int], int] = {start: 0}
    pairs: list[tuple[int, int]] = [start]
    queue = deque([start])
    group = [0]
    row_sub: list[int] = []
    row_succ: list[int] = []
    row_fail: list[int] = []
    accepting = aut.accepting
    succ = hlm.succ

    def visit(pair: tuple[int, int]) -> int:
        k = index.get(pair)
        if k is None:
            k = index[pair] = len(pairs)
            if k >= MAX_PRODUCT_STATES:
                raise ParameterError(f"the product of the HLM with the task's automaton has more than "
                                     f"{MAX_PRODUCT_STATES:,} states")
            pairs.append(pair)
            queue.append(pair)
        return k

    while queue:
        s, q = queue.popleft()
        if q not in accepting:
            st = states[s]
            if st.kind == "inner":
                on_fail = visit((hlm.fail, aut.step(q, fail_label)))
                for c in st.available:
                    t = succ[c]
                    row_sub.append(c)
                    row_succ.append(visit((t, aut.step(q, labels[t]))))
                    row_fail.append(on_fail)
            else:
                row_sub.append(-1)
                row_succ.append(visit((s, aut.step(q, labels[s]))))
                row_fail.append(-1)
        group.append(len(row_sub))
    arrays = [np.array(a, dtype=np.int64) for a in (group, row_sub, row_succ, row_fail)]
    acc = np.fromiter((q in accepting for _, q in pairs), dtype=bool, count=len(pairs))
    both = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return _frozen(hlm, both[:, 0].copy(), both[:, 1].copy(), acc, arrays)


@dataclass(frozen=True)
class TaskResult:
    """The task's maximum probability on the product and an optimal meta-policy with memory.

    Attributes:
        product: The product.
        params: The success probabilities used, in subsystem order.
        given: The success probabilities as given (numbers as written, for exact verdicts).
        lower: Sound lower bounds per product state.
        upper: Sound upper bounds per product state.
        choice: Per product state, the row an optimal policy takes (-1 where none is needed).
        iterations: Interval-iteration sweeps (0 for the graph method).
        method: ``graph`` (Dijkstra on the product: values are exact floating-point products
            along the chosen paths) or ``interval`` (sound interval iteration).
    """

    product: Product
    params: np.ndarray
    given: ParamValues
    lower: np.ndarray
    upper: np.ndarray
    choice: np.ndarray
    iterations: int
    method: str = "interval"

    @property
    def value(self) -> float:
        """The maximum probability of the task from the initial state (for ``interval``, the
        bounds' midpoint; they are at most 1e-12 apart)."""
        return float((self.lower[0] + self.upper[0]) / 2)

    def subsystem_at(self, x: int) -> int | None:
        """The subsystem the policy runs in product state ``x`` (None: no choice needed there)."""
        r = int(self.choice[x])
        if r < 0:
            return None
        c = int(self.product.row_subsystem[r])
        return c if c >= 0 else None

    def route(self) -> tuple[int, ...]:
        """The subsystems the policy runs from the initial state while every one succeeds."""
        out: list[int] = []
        seen: set[int] = set()
        x = 0
        while x not in seen:
            seen.add(x)
            c = self.subsystem_at(x)
            if c is None:
                break
            out.append(c)
            x = int(self.product.row_succ[self.choice[x]])
        return tuple(out)

    def policy_table(self) -> list[tuple[int, int, int]]:
        """(HLM state, automaton state, subsystem) for each product state the policy can visit from
        the initial one (after successes and failures alike), in visiting order."""
        out: list[tuple[int, int, int]] = []
        seen = {0}
        queue = deque([0])
        prod = self.product
        while queue:
            x = queue.popleft()
            r = int(self.choice[x])
            if r < 0:
                continue
            c = int(prod.row_subsystem[r])
            if c >= 0:
                out.append((int(prod.hlm_state[x]), int(prod.aut_state[x]), c))
            for y in (int(prod.row_succ[r]), int(prod.row_fail[r])):
                if y >= 0 and y not in seen:
                    seen.add(y)
                    queue.append(y)
        return out

    def holds(self, threshold: Number) -> bool:
        """Whether the maximum probability is at least ``threshold``, decided exactly at the edge."""
        return at_least(self.value, threshold, lambda: exact_optimum(self))


def absorbing_values(prod: Product) -> np.ndarray:
    """Per product state: 1 where it is accepting or an absorbing state whose own letter, read
    for ever, reaches an accepting one; 0 at other absorbing states; -1 at inner ones."""
    out = np.full(prod.n_states, -1, dtype=np.int8)
    out[prod.accepting] = 1
    rows = prod.row_group
    has_row = rows[1:] > rows[:-1]
    stutter = np.zeros(prod.n_states, dtype=bool)
    stutter[has_row] = prod.row_subsystem[rows[:-1][has_row]] < 0
    for x in np.flatnonzero(stutter & (out < 0)).tolist():
        if out[x] >= 0:
            continue
        chain: list[int] = []
        on_chain: set[int] = set()
        y = x
        while out[y] < 0 and y not in on_chain:
            chain.append(y)
            on_chain.add(y)
            y = int(prod.row_succ[rows[y]])
        v = 1 if out[y] == 1 else 0
        out[chain] = v
    return out


def _graph_check(prod: Product, p: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values and choices by Dijkstra on -log p_c, where no failure can satisfy the task.

    Then a deterministic policy's value is the product of p_c along its path of successes to a
    state of value 1 (:func:`verification.reachability.max_reach_graph`'s argument, on the
    product): the values are the exact floating-point products along a shortest-path tree.

    The rows are grouped by state, so the success edges are the product's forward graph as it
    stands; its transpose (a counting sort) is the reversed graph, each state's predecessors in
    ascending order. Of the rows between one pair of states, the one of the largest p (the first
    on ties) is kept: such rows come from two subsystems of one HLM state with one successor, so
    only those subsystems' rows are sorted. The values are made parents before children, one
    level of the tree at a time, in its breadth-first order. Complexity: O((S + R) log S) for S
    states and R rows.
    """
    n = prod.n_states
    hlm = prod.hlm
    sub_all = prod.row_subsystem
    row_state = np.repeat(np.arange(n, dtype=np.int64), np.diff(prod.row_group))
    positive = np.append(p > 0, False)  # at -1, an absorbing state's row: none
    keep = positive[sub_all]
    keep &= known[prod.row_succ] != 0
    rows = np.flatnonzero(keep)
    src, dst, sub = row_state[rows], prod.row_succ[rows], sub_all[rows]
    # Subsystems that share an HLM state and a successor with another: only their rows can repeat a pair.
    cs, cc = hlm.choice_state, hlm.choice_subsystem
    code = np.sort(cs * hlm.n_states + hlm.succ_array[cc])
    repeated = np.zeros(len(hlm.subsystems), dtype=bool)
    if code.size > 1 and bool(np.any(code[1:] == code[:-1])):
        pair = cs * hlm.n_states + hlm.succ_array[cc]
        twice = np.isin(pair, code[1:][code[1:] == code[:-1]])
        repeated[cc[twice]] = True
        cand = np.flatnonzero(repeated[sub])
        if cand.size:
            order = cand[np.lexsort((rows[cand], -p[sub[cand]], dst[cand], src[cand]))]
            dup = np.append(False, (src[order[1:]] == src[order[:-1]]) & (dst[order[1:]] == dst[order[:-1]]))
            if dup.any():
                keep_row = np.ones(rows.size, dtype=bool)
                keep_row[order[dup]] = False
                rows, src, dst, sub = rows[keep_row], src[keep_row], dst[keep_row], sub[keep_row]
    with np.errstate(divide="ignore"):
        weight = (-np.log(p))[sub]
    good = np.flatnonzero(known == 1)
    values = np.where(known == 1, 1.0, 0.0)
    choice = np.full(n, -1, dtype=np.int64)
    # Absorbing states of value 1 keep their own row (they need no choice, as accepting ones).
    if good.size and rows.size:
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
        rev = sp.csr_matrix((weight, dst, indptr), shape=(n, n)).T.tocsr()
        _, pred, _ = dijkstra(rev, directed=True, indices=good, return_predecessors=True, min_only=True)
        pred = pred.astype(np.int64)
        # The tree edge of each reached state: its one row to its predecessor.
        on_tree = pred[src] == dst  # (a state of value 1 is a source: no predecessor)
        choice[src[on_tree]] = rows[on_tree]
        reached = np.flatnonzero(choice >= 0)
        # Breadth-first order of the tree from a root above the states of value 1: each level
        # follows the one before, and holds its children.
        root = n
        heads = np.concatenate([np.full(good.size, root), pred[reached]])
        tails = np.concatenate([good, reached])
        tree = sp.csr_matrix((np.ones(heads.size, dtype=np.int8), (heads, tails)), shape=(n + 1, n + 1))
        order = breadth_first_order(tree, root, directed=True, return_predecessors=False)[1:]
        children = np.zeros(order.size + 1, dtype=np.int64)
        np.cumsum(np.diff(tree.indptr)[order], out=children[1:])
        step = p[prod.row_subsystem[np.maximum(choice, 0)]]
        lo, hi = good.size, good.size + int(children[good.size])
        while lo < hi:
            level = order[lo:hi]
            values[level] = step[level] * values[pred[level]]
            lo, hi = hi, hi + int(children[hi] - children[lo])
    absorbing_good = np.flatnonzero((known == 1) & ~prod.accepting)
    choice[absorbing_good] = prod.row_group[absorbing_good]
    return values, choice


def check_task(product: Product, params: ParamValues, *, tol: float = 1e-12) -> TaskResult:
    """The task's maximum probability on the product at the success probabilities ``params``.

    Where no failure satisfies the task (the failure state's empty letter, read for ever from
    where a failure leads, reaches no accepting state: the usual case), Dijkstra on -log p_c
    over the product gives it as in the plain check (``method`` ``graph``); otherwise sound
    interval iteration does (``interval``).
    """
    p = product.hlm.params(params)
    if not product.failure_satisfies:
        values, choice = _graph_check(product, p, product.known)
        for a in (values, choice):
            a.setflags(write=False)
        return TaskResult(product=product, params=p, given=params, lower=values, upper=values,
                          choice=choice, iterations=0, method="graph")
    res = max_reach_interval_iteration(product.mdp(p), product.accepting, tol=tol)
    for a in (res.lower, res.upper, res.choice):
        a.setflags(write=False)
    return TaskResult(product=product, params=p, given=params, lower=res.lower, upper=res.upper,
                      choice=res.choice, iterations=res.iterations, method="interval")


def _exact_values(prod: Product, p: Sequence[Fraction], rows: np.ndarray) -> list[Fraction]:
    """The exact probability of reaching the target under the deterministic policy ``rows``
    (a row per product state, -1 where there is none; a state without a row that is not
    accepting has value 0).

    Under the policy every state has one success successor, so the states form a functional
    graph; a chain is followed to a known value or a cycle, whose values solve
    ``V = A V + B`` (``A`` the product of the cycle's probabilities; 0 where ``A = 1``: the
    cycle is never left, and the target is not on it).
    """
    n = prod.n_states
    value: list[Fraction | None] = [None] * n
    one, zero = Fraction(1), Fraction(0)
    for x in range(n):
        if prod.accepting[x]:
            value[x] = one
        elif rows[x] < 0:
            value[x] = zero

    def coeffs(x: int) -> tuple[Fraction, Fraction, int]:
        """V(x) = a V(next) + b, with b from the failure successor (whose value is known first)."""
        r = int(rows[x])
        c = int(prod.row_subsystem[r])
        nxt = int(prod.row_succ[r])
        if c < 0:
            return one, zero, nxt
        f = int(prod.row_fail[r])
        vf = resolve(f)
        return p[c], (one - p[c]) * vf, nxt

    def resolve(x0: int) -> Fraction:
        """The value of x0, following its chain of successes."""
        path: list[int] = []
        on_path: dict[int, int] = {}
        x = x0
        while value[x] is None and x not in on_path:
            on_path[x] = len(path)
            path.append(x)
            x = int(prod.row_succ[rows[x]])
        if value[x] is None:  # a cycle path[k:] back to x
            k = on_path[x]
            a_tot, b_tot = one, zero
            for y in path[k:]:
                a, b, _ = coeffs(y)
                b_tot += a_tot * b
                a_tot *= a
            value[x] = zero if a_tot == one else b_tot / (one - a_tot)
        for y in reversed(path):
            if value[y] is None:
                a, b, nxt = coeffs(y)
                value[y] = a * value[nxt] + b  # type: ignore[operator]
        out = value[x0]
        assert out is not None
        return out

    for x in range(n):
        if value[x] is None:
            resolve(x)
    return [v if v is not None else zero for v in value]


def exact_optimum(result: TaskResult) -> Fraction:
    """The task's exact maximum probability from the initial state at the given numbers.

    Raises:
        ConvergenceError: Exact policy improvement did not settle in :data:`EXACT_ROUNDS` rounds.
    """
    prod = result.product
    p = prod.hlm.exact_params(result.given)
    rows = np.array(result.choice, dtype=np.int64)
    one = Fraction(1)
    for _ in range(EXACT_ROUNDS):
        v = _exact_values(prod, p, rows)
        changed = False
        for x in range(prod.n_states):
            if prod.accepting[x]:
                continue
            best, best_row = v[x], -1
            for r in range(int(prod.row_group[x]), int(prod.row_group[x + 1])):
                c = int(prod.row_subsystem[r])
                q = v[int(prod.row_succ[r])] if c < 0 else \
                    p[c] * v[int(prod.row_succ[r])] + (one - p[c]) * v[int(prod.row_fail[r])]
                if q > best:
                    best, best_row = q, r
            if best_row >= 0:
                rows[x] = best_row
                changed = True
        if not changed:
            return v[0]
    raise ConvergenceError(f"exact policy improvement on the product did not settle in {EXACT_ROUNDS} rounds")
