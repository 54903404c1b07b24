"""Issue 28, item 3: optima wherever the MDP is known.

The finite-horizon optimum on an explicit MDP (:func:`verification.whitebox.optimal_reach_within`)
against the figures models/keydoor.yaml's comment gives, against every time-dependent
deterministic policy of small random MDPs, and against the gridworld table's own value
iteration; the infeasible advice built from the optima (it never asks a subsystem for more than
its optimum and names the subsystem whose shortfall binds); ``optimal_caps`` and the cap of a
subsystem at its optimum on the key-and-door example, from Python. About 25 s on one core.
"""

from __future__ import annotations

import importlib.util
import itertools
import re
from dataclasses import replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

from hlm.build import build_hlm
from hlm.io import load_model
from learning.adapters.worlds import get_world
from learning.core.config import ICRLConfig, PPOConfig
from learning.core.planning import ReachPlanner
from learning.core.tasks import SubsystemTask, subsystem_tasks
from learning.envs.gridworld import optimal_values
from learning.icrl.advice import OPTIMUM_TOL, Cap, infeasible_advice
from learning.icrl.loop import ICRLRun
from learning.runs.run_folder import RunError
from tests.conftest import MODELS, ROOT
from verification.reachability import max_reach_graph
from verification.rounding import upper_sig
from verification.whitebox import (
    ExplicitMDP,
    exact_subsystem_value,
    explicit_mdp,
    optimal_reach_within,
    optimal_subsystem_value,
)

KEYDOOR = MODELS / "keydoor.yaml"


def keydoor() -> ModuleType:
    """examples/keydoor.py, imported from its path."""
    spec = importlib.util.spec_from_file_location("keydoor_example", ROOT / "examples" / "keydoor.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def documented_optima() -> dict[str, tuple[int, float]]:
    """The horizon and optimum of each subsystem, as the model file's comment states them."""
    found = re.findall(r"^#\s+(\w+)\s+\w+ -> \w+\s+(\d+) steps\s+([\d.]+)", KEYDOOR.read_text(), re.M)
    return {name: (int(h), float(v)) for name, h, v in found}


def tasks() -> dict[str, SubsystemTask]:
    return {t.name: t for t in subsystem_tasks(load_model(str(KEYDOOR)))}


def optima(mdp: ExplicitMDP) -> dict[str, float]:
    return {n: optimal_subsystem_value(mdp, t.entry_states, t.exit_states, t.horizon).value
            for n, t in tasks().items()}


# -- the value iteration ------------------------------------------------------------------------


def test_keydoor_optima_are_the_model_files() -> None:
    documented = documented_optima()
    assert set(documented) == {"fetch_key", "to_door", "to_goal", "dead_end"}
    mdp = keydoor().adapter().explicit_mdp()
    for name, task in tasks().items():
        horizon, value = documented[name]
        assert task.horizon == horizon
        best = optimal_subsystem_value(mdp, task.entry_states, task.exit_states, task.horizon)
        assert round(best.value, 5) == value, name
        # one step less is worse: the horizon is the one the comment says the optimum needs
        shorter = optimal_reach_within(mdp, task.exit_states, task.horizon - 1)
        assert shorter[mdp.index[task.entry_states[0]]] < best.value


def brute_force(transitions: dict[int, dict[int, dict[int, float]]], exits: set[int], failure: set[int],
                n: int, horizon: int) -> np.ndarray:
    """The best value per state over every deterministic time-dependent policy, enumerated."""
    moving = [s for s in range(n) if s not in exits and s not in failure and transitions.get(s)]
    best = np.zeros(n)
    choices = [list(transitions[s]) for s in moving]
    for plan in itertools.product(*(choices * horizon)):
        v = np.array([1.0 if s in exits else 0.0 for s in range(n)])
        for t in range(horizon):  # step t of the backward recursion uses the plan's slice for it
            picks = plan[t * len(moving):(t + 1) * len(moving)]
            new = v.copy()
            for s, a in zip(moving, picks, strict=True):
                new[s] = sum(p * v[y] for y, p in transitions[s][a].items())
            v = new
        best = np.maximum(best, v)
    return best


@pytest.mark.parametrize("seed", range(6))
def test_optimum_is_the_best_time_dependent_policy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, horizon = 5, 3
    transitions: dict[int, dict[int, dict[int, float]]] = {}
    for s in range(3):  # states 0-2 act; 3 is the exit, 4 a failure
        acts = {}
        for a in range(2):
            p = rng.dirichlet(np.ones(n))
            acts[a] = {y: float(q) for y, q in enumerate(p)}
        transitions[s] = acts
    mdp = explicit_mdp(transitions, failure=[4])
    got = optimal_reach_within(mdp, [3], horizon)
    want = brute_force(transitions, {3}, {4}, n, horizon)
    np.testing.assert_allclose([got[mdp.index[s]] for s in range(n)], want, rtol=0, atol=1e-12)


def test_optimum_agrees_with_the_gridworld_table() -> None:
    world = get_world("small")
    mdp = world.explicit_mdp()
    for task in subsystem_tasks(load_model(str(MODELS / "small_labyrinth.yaml"))):
        table = optimal_values(world.table, [world.state_index(x) for x in task.exit_states], task.horizon,
                               world.slip_prob)
        want = min(float(table[world.state_index(x)]) for x in task.entry_states)
        got = optimal_subsystem_value(mdp, task.entry_states, task.exit_states, task.horizon).value
        assert got == pytest.approx(want, abs=1e-12), task.name


def test_optimum_bounds_every_policy() -> None:
    mdp = keydoor().adapter().explicit_mdp()
    rng = np.random.default_rng(3)
    best = optima(mdp)
    for name, task in tasks().items():
        for _ in range(20):
            policy = {x: {a: float(p) for a, p in zip(acts, rng.dirichlet(np.ones(len(acts))), strict=True)}
                      for x, acts in zip(mdp.states, mdp.actions, strict=True) if acts}
            value = exact_subsystem_value(mdp, policy, task.entry_states, task.exit_states, task.horizon)
            assert value.value <= best[name] + 1e-12


# -- the advice -----------------------------------------------------------------------------------


def asked(message: str) -> list[tuple[str, float]]:
    """Every (subsystem, value) the advice asks for: 'NAME needs >= V'."""
    return [(n, float(v)) for n, v in re.findall(r"(\w+) needs >= ([\d.]+)", message)]


def test_advice_names_the_binding_shortfall_and_never_asks_beyond_an_optimum() -> None:
    """Issue 28, why 6: fetch_key capped a hair below its optimum, to_door well below its own."""
    hlm = build_hlm(load_model(str(KEYDOOR)))
    best = optima(keydoor().adapter().explicit_mdp())
    caps = {"fetch_key": Cap(best["fetch_key"] - 4e-5, "n_max", 40_960, best["fetch_key"]),
            "to_door": Cap(0.931, "n_max", 40_960, best["to_door"])}
    message = infeasible_advice(ReachPlanner(hlm), 0.9, caps, best)
    # to_goal is uncapped: it counts at its optimum, not at 1
    under = best["fetch_key"] - 4e-5
    assert message.startswith("under the caps the best achievable probability is "
                              f"{upper_sig(under * 0.931 * best['to_goal'], 4)} < 0.9 (route "
                              "fetch_key -> to_door -> to_goal)")
    tries = message.split("to try (other caps as they are): ")[1].split("; ")
    need = 0.9 / (under * best["to_goal"])
    assert need < best["to_door"]  # to_door alone can lift the task: its shortfall binds
    assert tries[0].startswith(f"a larger n_max (--n-max): to_door needs >= {upper_sig(need, 4)} "
                               "(now 0.931")
    assert upper_sig(best["fetch_key"], 4) == "0.9632"
    assert tries[1] == "fetch_key (optimum 0.9632) is at its optimum already"
    # further below its optimum, fetch_key is told it cannot lift the task alone, not asked for more
    caps["fetch_key"] = replace(caps["fetch_key"], value=0.96)
    again = infeasible_advice(ReachPlanner(hlm), 0.9, caps, best)
    assert ("fetch_key alone cannot lift it: no policy of it reaches more than 0.9632 (now 0.96)"
            in again)
    assert [n for n, _ in asked(again)] == ["to_door"]
    for name, value in asked(message):
        assert value <= float(upper_sig(best[name], 4)), (name, value)
    assert [n for n, _ in asked(message)] == ["to_door"]


def test_advice_when_no_single_subsystem_can_lift_the_task() -> None:
    hlm = build_hlm(load_model(str(KEYDOOR)))
    best = optima(keydoor().adapter().explicit_mdp())
    caps = {"fetch_key": Cap(0.95, "n_max", 40_960), "to_door": Cap(0.94, "n_max", 40_960),
            "to_goal": Cap(0.98, "plateau", 8_192)}
    message = infeasible_advice(ReachPlanner(hlm), 0.9, caps, best)
    assert asked(message) == []
    at_optima = max_reach_graph(hlm, best).value
    assert at_optima >= 0.9
    assert "no single capped subsystem can lift the task to the threshold alone; at their optima they " \
           "could" in message
    shortfalls = re.search(r"the largest shortfalls first: (.*?); ", message)
    assert shortfalls is not None
    order = re.findall(r"(\w+) \(now", shortfalls.group(1))
    room = {n: best[n] - caps[n].value for n in caps}
    assert order == sorted(room, key=lambda n: -room[n])
    for name in caps:
        assert f"{name} alone cannot lift it: no policy of it reaches more than " \
               f"{upper_sig(best[name], 4)}" in message


def test_advice_when_no_policies_can_meet_the_threshold() -> None:
    hlm = build_hlm(load_model(str(KEYDOOR)))
    best = optima(keydoor().adapter().explicit_mdp())
    at_optima = max_reach_graph(hlm, best).value
    threshold = 0.91
    assert at_optima < threshold  # 0.90648: the optima's product
    caps = {"fetch_key": Cap(0.96, "n_max", 40_960)}
    message = infeasible_advice(ReachPlanner(hlm), threshold, caps, best)
    assert asked(message) == []
    assert ("no policies meet the threshold: with every subsystem at its optimum the best is "
            f"{upper_sig(at_optima, 4)}") in message


def test_advice_on_a_subsystem_capped_at_its_optimum() -> None:
    hlm = build_hlm(load_model(str(KEYDOOR)))
    best = optima(keydoor().adapter().explicit_mdp())
    at = best["to_door"] - OPTIMUM_TOL / 2
    caps = {"to_door": Cap(at, "optimal", 8_192, best["to_door"]),
            "fetch_key": Cap(best["fetch_key"], "optimal", 8_192, best["fetch_key"]),
            "to_goal": Cap(best["to_goal"], "optimal", 8_192, best["to_goal"])}
    threshold = best["fetch_key"] * best["to_goal"] * (at + best["to_door"]) / 2
    message = infeasible_advice(ReachPlanner(hlm), threshold, caps, best)
    (name, value), = asked(message)
    assert name == "to_door" and at < value <= float(upper_sig(best["to_door"], 4))
    assert f"within {OPTIMUM_TOL:g} of its optimum {upper_sig(best['to_door'], 4)}, so not trained further" \
        in message


# -- ICRL on the key-and-door example --------------------------------------------------------------


def config(**kw: Any) -> ICRLConfig:
    """The settings that meet 0.8 on the example in about 30 s (README), changed by ``kw``."""
    settings: dict[str, Any] = dict(threshold=0.8, n_train=4096, n_max=40960, confidence=0.95, seed=0,
                                    ppo=PPOConfig(learning_rate=1e-3, ent_coef=0.01, train_horizon=None))
    return ICRLConfig(**{**settings, **kw})


def test_optimal_caps_need_an_mdp_and_the_message_names_the_setting(tmp_path: Path) -> None:
    blind = replace(keydoor().adapter(), mdp=None)
    with pytest.raises(RunError, match=re.escape(
            "optimal_caps (--optimal-caps) needs the environment's explicit MDP, and 'keydoor' has none")):
        ICRLRun.start(tmp_path / "run", str(KEYDOOR), blind, config(optimal_caps=True, estimator="rollouts"))
    assert not (tmp_path / "run" / "state.json").exists()


def test_optimal_caps_on_keydoor_from_python(tmp_path: Path) -> None:
    adapter = keydoor().adapter()
    best = optima(adapter.explicit_mdp())
    run = ICRLRun.start(tmp_path / "run", str(KEYDOOR), adapter, config(optimal_caps=True, n_train=2048))
    first = run.history[0]
    assert {n: (c.cap, c.reason) for n, c in first.caps.items()} == {
        n: (v, "optimal") for n, v in best.items()}
    run.run(max_iterations=2)
    trained = [r.trained for r in run.history[1:]]
    assert len(trained) == 2 and None not in trained and "dead_end" not in trained
    for r in run.history:
        for name, value in r.estimates.items():
            assert value <= best[name] + 1e-12
            assert name not in r.caps or r.caps[name].cap <= best[name]
    # a subsystem at its optimum is capped at its value and never trained again
    for k, r in enumerate(run.history):
        for name, cap in r.caps.items():
            if r.estimates[name] >= best[name] - OPTIMUM_TOL:
                assert cap.reason == "optimal" and cap.cap == r.estimates[name]
                assert name not in [later.trained for later in run.history[k + 1:]]


def test_a_subsystem_at_its_optimum_is_not_trained_further(tmp_path: Path) -> None:
    """Issue 28, why 6: the run spent 5 iterations training fetch_key at its optimum."""
    adapter = keydoor().adapter()
    best = optima(adapter.explicit_mdp())
    run = ICRLRun.start(tmp_path / "run", str(KEYDOOR), adapter, config(n_train=512))
    assert run.history[0].caps == {}  # untrained: nowhere near an optimum
    assert {n: p.optimum for n, p in run.progress.items()} == best
    # pretend every route subsystem but to_goal has reached its optimum (within the tolerance)
    for name in ("fetch_key", "to_door"):
        progress = run.progress[name]
        progress.estimate = progress.measured = best[name] - OPTIMUM_TOL / 2
        run._apply_cap(progress)
        assert (progress.cap, progress.cap_reason) == (best[name] - OPTIMUM_TOL / 2, "optimal")
    short = run.progress["to_goal"]
    short.estimate = short.measured = best["to_goal"] - 2 * OPTIMUM_TOL
    run._apply_cap(short)
    assert short.cap is None  # not within the tolerance
    short.estimate = short.measured = 0.5  # the task needs more of it
    run._update_lower(0)
    record = run.iterate()
    assert record.trained == "to_goal"
    assert record.caps["fetch_key"].reason == "optimal"
