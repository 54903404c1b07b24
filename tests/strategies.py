"""Hypothesis strategies for random composable models."""

from __future__ import annotations

from hypothesis import strategies as st

from hlm.model import Condition, Model, Subsystem


@st.composite
def random_specs(draw: st.DrawFn, max_locations: int = 7, max_subsystems: int = 14) -> Model:
    """Random composable models: cycles, p in {0, 1}, entry sets shared between subsystems.

    Locations L0..Ln-1 and the goal G are single-state conditions; an entry is
    one or two locations (so one subsystem can be available in two HLM
    states), an exit is one location or G, which keeps every collection
    composable. The initial state is L0.
    """
    n_loc = draw(st.integers(1, max_locations))
    locs = [f"L{i}" for i in range(n_loc)]
    prob = st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0, allow_nan=False, allow_subnormal=False))
    n_sub = draw(st.integers(1, max_subsystems))
    subs: list[Subsystem] = []
    for k in range(n_sub):
        entry = draw(st.lists(st.sampled_from(locs), min_size=1, max_size=2, unique=True))
        exit_ = draw(st.sampled_from([*locs, "G"]))
        subs.append(Subsystem(f"c{k}", tuple(entry), exit_, horizon=10, success_prob=draw(prob)))
    # The paper's assumptions: something starts at L0 and something ends in G.
    subs[0] = Subsystem("c0", ("L0",), subs[0].exit, 10, subs[0].success_prob)
    last = subs[-1]
    if not any(s.exit == "G" for s in subs):
        subs[-1] = Subsystem(last.name, last.entry, "G", 10, last.success_prob)
    conditions = {name: Condition(name, (name,)) for name in [*locs, "G"]}
    return Model(name="random", initial="L0", target="G", conditions=conditions,
                     subsystems=tuple(subs))
