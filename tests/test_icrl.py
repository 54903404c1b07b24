"""learning.icrl.loop, learning.envs.gridworld, hlm_cli.train (hlm-train) and learning.plots.figures.

Reference facts: the labyrinth rebuilt as a generic gridworld is the labyrinth's table;
the finite-horizon optimum of a one-step corridor in closed form; the table simulation of the
composed system is the environment stepped one action at a time (same seeds, same
trajectories). The fast scenario (models/small_labyrinth.yaml) runs ICRL end to end: it must
try route A, switch to route B after capping a2 (whose optimum is below the threshold), meet
0.95, and its measured composed success must agree with the prediction; a run stopped after
some iterations and resumed must repeat the uninterrupted run's iterations.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("minigrid", reason="needs minigrid: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

import torch

from hlm.build import build_hlm
from hlm.errors import ParameterError
from hlm.io import load_model
from hlm_cli.train import main
from learning.adapters.worlds import get_world
from learning.core.config import ICRLConfig
from learning.core.planning import ReachPlanner
from learning.core.tasks import subsystem_tasks
from learning.envs import labyrinth as lab
from learning.envs.gridworld import SMALL_LAYOUT, GridLayout, GridWorldEnv, optimal_values
from learning.estimation.estimate import TabularPolicy, exact_values
from learning.estimation.evaluation import CompositeCounts, composite_rollouts, evaluate
from learning.icrl.loop import ICRLRun
from learning.runs.progress import SubsystemProgress
from learning.runs.run_folder import RunError, RunFolder, read_log
from learning.training.train import PPOConfig
from verification.certify import look_confidence
from verification.reachability import max_reach_graph

from .conftest import MODELS

torch.set_num_threads(1)
SMALL = str(MODELS / "small_labyrinth.yaml")
LABYRINTH = str(MODELS / "labyrinth.yaml")
FAST = ICRLConfig(n_train=5_000, n_max=30_000, seed=0, plateau_patience=None, restart_patience=None,
                  plateau_restart=False, confidence=None,
                  ppo=PPOConfig(observation="onehot", train_horizon=None))
"""The fast scenario's settings: 5 k steps per iteration, a 30 k cap, one-hot observations, best snapshots;
no plateau caps, restarts or certificate unless a test asks for them."""
VOLATILE = ("wall_time", "timings")


def labyrinth_as_layout() -> GridLayout:
    return GridLayout.from_rects("labyrinth", lab.WIDTH, lab.HEIGHT, lab.WALL_RECTS, lab.DOORS,
                                 lab.LAVA_CELLS, [lab.GOAL_CELL], lab.INITIAL_STATE)


def greedy_policy(world: Any, exit_states: Any, horizon: int) -> TabularPolicy:
    """A deterministic policy greedy for the horizon-``horizon`` optimum (no lava-ahead gambles)."""
    v = optimal_values(world.table, [world.state_index(x) for x in exit_states], horizon)
    q = v[world.table.next_state] @ lab.executed_action_probs().T
    actions = {x: int(np.argmax(q[world.state_index(x)])) for x in world.live_states}
    return TabularPolicy.from_actions(actions, lab.N_ACTIONS)


def small_with_greedy_policies() -> tuple[Any, Any, dict[str, Any], dict[str, TabularPolicy]]:
    """The small scenario's world, HLM, subsystems by name and a greedy policy for each."""
    world = get_world("small")
    spec = load_model(SMALL)
    subs = {s.name: s for s in subsystem_tasks(spec)}
    policies = {n: greedy_policy(world, s.exit_states, s.horizon) for n, s in subs.items()}
    return world, build_hlm(spec), subs, policies


def reference_composite(world: Any, hlm: Any, meta: Any, policies: Any, seed: int) -> tuple[bool, int]:
    """The composed system stepped one action at a time through the world's Gymnasium environment."""
    subs = subsystem_tasks(hlm.model)
    env = world.make_env("raw").unwrapped
    env.reset(seed=seed, options={"state": hlm.model.initial})
    h, runs, steps = hlm.initial, 0, 0
    while True:
        c = meta[h]
        runs += 1
        if c is None or runs > hlm.n_states:
            return False, steps
        sub = subs[c]
        for _ in range(sub.horizon):
            env.step(int(policies[sub.name].actions([env.get_state()])[0]))
            steps += 1
            state = env.get_state()
            if state in sub.exit_states:
                break
            if env.is_failure(state):
                return False, steps
        else:
            return False, steps
        h = hlm.succ[c]
        if h == hlm.goal:
            return True, steps
        if h == hlm.fail:
            return False, steps


def strip(record: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in VOLATILE}


def downgrade_to_format_1(out: Path) -> None:
    """Rewrite a run folder's checkpoint and log as the previous version wrote them: checkpoint
    format 1 without a look counter, records without a schema key, subsystems without ``measured``."""
    state = json.loads((out / "state.json").read_text())
    assert state["format"] == 2
    records = [{k: v for k, v in r.items() if k != "schema"} for r in state["records"]]
    state = {k: v for k, v in state.items() if k != "looks"}
    state.update(format=1, records=records,
                 subsystems={n: {k: v for k, v in s.items() if k != "measured"}
                             for n, s in state["subsystems"].items()})
    (out / "state.json").write_text(json.dumps(state))
    (out / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


# -- gridworlds -------------------------------------------------------------------------------


def test_the_labyrinth_as_a_generic_layout_is_the_labyrinth() -> None:
    layout = labyrinth_as_layout()
    table = lab.transition_table()
    assert (layout.width, layout.height) == (20, 20)
    np.testing.assert_array_equal(layout.table.next_state, table.next_state)
    for name in ("walkable", "failure", "goal"):
        np.testing.assert_array_equal(getattr(layout.table, name), getattr(table, name))
    for obs in ("raw", "onehot", "multidiscrete"):
        np.testing.assert_array_equal(layout.observation_table(obs)[1], lab.observation_table(obs)[1])
    mdp, ref = layout.mdp(), lab.labyrinth_mdp()
    assert mdp.states == ref.states
    assert abs(mdp.mdp.matrix - ref.mdp.matrix).max() == 0


def test_optimal_values_of_a_one_step_corridor_in_closed_form() -> None:
    corridor = GridLayout.from_text("corridor", "#####\n#...#\n#####", (1, 1, 0))
    exit_index = [corridor.state_index((2, 1, 0))]
    hit = 1 - 0.1 + 0.1 / 3  # the chosen action is executed
    v = [optimal_values(corridor.table, exit_index, h)[corridor.state_index((1, 1, 0))] for h in range(4)]
    # forward at once; after a slipped turn (facing a wall) one turn back and forward again
    assert v == pytest.approx([0.0, hit, hit, hit + (2 * 0.1 / 3) * hit * hit], abs=1e-12)


def test_optimal_values_bound_every_policy_and_the_small_nook_caps_route_a() -> None:
    world = get_world("labyrinth")
    for name in ("c0", "c4", "c8"):
        sub = lab.SUBSYSTEMS[name]
        best = optimal_values(world.table, [world.state_index(x) for x in sub.exit_states], sub.horizon)
        shortest = TabularPolicy.from_actions(lab.shortest_path_policy(sub.exit_states), 3)
        value = exact_values(shortest, sub, world.mdp()).values
        index = np.array([world.mdp().index[x] for x in world.live_states])
        assert np.all(value[index] <= best[[world.state_index(x) for x in world.live_states]] + 1e-12)
    small = get_world("small")
    a2 = next(s for s in subsystem_tasks(load_model(SMALL)) if s.name == "a2")
    v = optimal_values(small.table, [small.state_index(x) for x in a2.exit_states], a2.horizon)
    assert v[small.state_index(a2.entry_states[0])] == pytest.approx(0.8913, abs=1e-4)
    greedy = greedy_policy(small, a2.exit_states, a2.horizon)
    assert exact_values(greedy, a2, small.mdp()).value <= v[small.state_index(a2.entry_states[0])] + 1e-12


def test_layout_errors_name_the_problem() -> None:
    with pytest.raises(ParameterError, match=re.escape("row 1 has 3 cells, expected 4")):
        GridLayout.from_text("bad", "####\n#.#\n####", (1, 1, 0))
    with pytest.raises(ParameterError, match=re.escape("unknown cell characters 'x'")):
        GridLayout.from_text("bad", "####\n#.x#\n####", (1, 1, 0))
    with pytest.raises(ParameterError, match=re.escape("must be a floor or goal cell")):
        GridLayout.from_text("bad", "####\n#.L#\n####", (2, 1, 0))
    with pytest.raises(ParameterError, match=re.escape("(1, 6, 0) is in lava")):
        SMALL_LAYOUT.check_state((1, 6, 0))


def test_gridworld_env_steps_as_its_table() -> None:
    env = GridWorldEnv(SMALL_LAYOUT, observation="onehot")
    obs, _ = env.reset(seed=3, options={"state": (2, 5, 1)})
    assert obs.shape == (24,) and env.get_state() == (2, 5, 1)
    rng = np.random.default_rng(3)
    s = SMALL_LAYOUT.state_index((2, 5, 1))
    for a in [2, 0, 2, 1, 2, 2]:
        _, _, terminated, _, info = env.step(a)
        s = SMALL_LAYOUT.table.next_state[s, lab.slip_action(a, float(rng.random()), lab.SLIP_PROB)]
        assert env.get_state() == SMALL_LAYOUT.index_state(s)
        if terminated:
            assert info["failure"]
            break


# -- evaluation and the composed system ---------------------------------------------------------


@pytest.mark.parametrize("env_name", ["labyrinth", "small"])
def test_composite_rollouts_are_the_environment_stepped_by_hand(env_name: str) -> None:
    world = get_world(env_name)
    spec = load_model(LABYRINTH if env_name == "labyrinth" else SMALL)
    hlm = build_hlm(spec)
    subs = subsystem_tasks(spec)
    policies = {s.name: greedy_policy(world, s.exit_states, s.horizon) for s in subs}
    route = ("c1", "c3", "c8", "c10", "c11") if env_name == "labyrinth" else ("a1", "a2")
    meta = max_reach_graph(hlm, {n: 0.9 if n in route else 0.0 for n in hlm.subsystems}).policy
    outcomes = []
    for seed in range(25):
        one = composite_rollouts(world, hlm.model, ReachPlanner(hlm).walk(meta), policies, 1, seed)
        ok, steps = reference_composite(world, hlm, meta, policies, seed)
        assert (one.successes == 1, one.steps) == (ok, steps), seed
        outcomes.append(ok)
    assert one.route == route
    if env_name == "small":  # the nook kills some rollouts; both outcomes occur
        assert 0 < sum(outcomes) < len(outcomes)


def test_composite_success_is_the_product_of_the_exact_values() -> None:
    world, hlm, subs, policies = small_with_greedy_policies()
    values = {n: exact_values(policies[n], s, world.mdp()).value for n, s in subs.items()}
    meta = max_reach_graph(hlm, {**values, "b1": 0.0}).policy  # force route A through the nook
    predicted = values["a1"] * values["a2"]
    counts = composite_rollouts(world, hlm.model, ReachPlanner(hlm).walk(meta), policies, 20_000, seed=7)
    assert counts.route == ("a1", "a2")
    lo, hi = counts.interval(0.999)
    assert lo <= predicted <= hi
    assert 0.8 < predicted < 0.8914  # the optimum of a2 (a1 is safe)


def test_a_step_limit_truncates_the_same_composed_rollouts() -> None:
    """Same seed, same trajectories: a limit of m steps only turns successes after step m into
    failures, so successes grow with m up to the unlimited count; steps taken never exceed m."""
    world, hlm, subs, policies = small_with_greedy_policies()
    meta = max_reach_graph(hlm, {n: 1.0 if n.startswith("a") else 0.0 for n in subs}).policy

    def run(m: int | None) -> CompositeCounts:
        return composite_rollouts(world, hlm.model, ReachPlanner(hlm).walk(meta), policies, 2000, seed=3,
                                  max_steps=m)

    free = run(None)
    assert free.route == ("a1", "a2") and free.successes > 1600  # a2's exact value: 0.874
    assert run(10**6) == free
    assert run(1).successes == 0 and run(1).steps == 2000
    limits = (16, 20, 26, 30, 40, 60)  # no rollout finishes the route within 16 steps
    limited = [run(m) for m in limits]
    counts = [c.successes for c in limited]
    assert counts[0] == 0 and 0 < counts[1] < counts[2] < counts[3] < free.successes
    assert counts == sorted(counts) and limited[-1] == free
    assert all(c.steps <= 2000 * m for c, m in zip(limited, limits, strict=True))


def test_flags_take_their_defaults_from_the_config() -> None:
    from hlm_cli.train import build_parser, config_from_args

    parser = build_parser()
    args, default = parser.parse_args([LABYRINTH, "--out", "x"]), ICRLConfig()
    flags = {"seed": "seed", "n_train": "n_train", "n_max": "n_max", "rollouts": "n_rollouts",
             "bound": "bound", "plateau": "plateau_patience", "plateau_tol": "plateau_tol",
             "plateau_min": "plateau_min", "restart": "restart_patience", "optimal_caps": "optimal_caps",
             "start_from_file": "start_from_file", "max_steps": "max_total_steps",
             "composite_steps": "composite_max_steps", "confidence": "confidence"}
    resolved = config_from_args(args, get_world("labyrinth"))
    assert {f: getattr(resolved, k) for f, k in flags.items()} == {
        f: getattr(default, k) for f, k in flags.items()}
    assert args.stochastic is None  # the world decides: sampled actions on point-maze only
    assert config_from_args(args, get_world("labyrinth")).deterministic is default.deterministic
    maze = config_from_args(args, get_world("point-maze"))
    assert (maze.deterministic, maze.estimator, maze.ppo.train_horizon) == (False, "rollouts", None)
    assert maze.ppo.normalize_observation and maze.ppo.normalize_reward
    text = " ".join(parser.format_help().split())
    for shown in (f"(default {default.n_train}; --paper: 50000)", f"(default {default.n_max})",
                  f"(default {default.n_rollouts})", f"(default {default.bound})",
                  f"else {default.threshold:g})", f"default {default.plateau_min:g})"):
        assert shown in text


def test_flags_give_this_projects_defaults_or_the_papers_settings() -> None:
    from hlm_cli.train import build_parser, config_from_args

    world = get_world("labyrinth")
    ours = config_from_args(build_parser().parse_args([LABYRINTH, "--out", "x"]), world)
    assert (ours.estimator, ours.keep_best, ours.composite_max_steps) == ("exact", True, None)
    assert (ours.ppo.observation, ours.ppo.n_envs, ours.ppo.train_horizon) == ("view", 4, 1600)
    assert (ours.n_train, ours.n_max, ours.n_rollouts, ours.threshold) == (25_000, 500_000, 300, 0.95)
    assert (ours.plateau_patience, ours.restart_patience, ours.confidence) == (2, 4, 0.95)
    assert ours.plateau_restart
    paper = config_from_args(build_parser().parse_args([LABYRINTH, "--out", "x", "--paper"]), world)
    assert (paper.estimator, paper.keep_best, paper.composite_max_steps) == ("rollouts", False, 200)
    assert (paper.ppo.observation, paper.ppo.n_envs) == ("raw", 1)
    assert (paper.n_train, paper.plateau_patience, paper.restart_patience, paper.confidence) == (
        50_000, None, None, None)
    assert not paper.plateau_restart
    off = config_from_args(build_parser().parse_args(
        [LABYRINTH, "--out", "x", "--plateau", "off", "--restart", "off", "--confidence", "off"]), world)
    assert (off.plateau_patience, off.restart_patience, off.confidence) == (None, None, None)
    mixed = config_from_args(build_parser().parse_args(
        [LABYRINTH, "--out", "x", "--paper", "--composite-steps", "500", "--estimator", "exact"]), world)
    assert (mixed.estimator, mixed.composite_max_steps, mixed.ppo.observation) == ("exact", 500, "raw")


def test_rollout_estimates_agree_with_exact_values() -> None:
    world = get_world("small")
    sub = next(s for s in subsystem_tasks(load_model(SMALL)) if s.name == "a2")
    policy = greedy_policy(world, sub.exit_states, sub.horizon)
    exact = evaluate(world, policy, sub, "exact", 0, 0)
    rolled = evaluate(world, policy, sub, "rollouts", 4000, 1)
    assert exact.counts == () and rolled.counts[0].trials == 4000
    assert abs(rolled.value - exact.value) < 4 * np.sqrt(exact.value * (1 - exact.value) / 4000)


# -- settings ---------------------------------------------------------------------------------


def test_config_round_trips_and_rejects_bad_values() -> None:
    cfg = replace(FAST, confidence=0.9, plateau_patience=2)
    assert ICRLConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ParameterError, match=re.escape("n_train must be a positive integer, found 0")):
        ICRLConfig(n_train=0)
    with pytest.raises(ParameterError, match=re.escape("estimator must be 'exact' or 'rollouts'")):
        ICRLConfig(estimator="guess")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=re.escape("unknown ICRL settings: colour")):
        ICRLConfig.from_dict({"colour": 1})
    with pytest.raises(ParameterError, match=re.escape(
            "unknown environment 'labyrinht' (expected one of labyrinth, small, rooms, rooms:blocked, "
            "point-maze, a map file, or point-maze:MAP; or one's own: FILE.py:NAME, module.path:NAME or "
            "gym:ID); did you mean 'labyrinth'?")):
        get_world("labyrinht")


@pytest.mark.parametrize(("history", "capped"), [
    ([0.2, 0.6, 0.605, 0.607], True),  # two trainings without +0.01 after reaching 0.6
    ([0.6, 0.7, 0.705], False),  # +0.105 within the last two trainings
    ([0.0, 0.0, 0.0, 0.0], True),  # stuck at 0 (capped only if the task can do without it)
    ([0.0, 0.0, 0.3], False),
    ([0.9, 0.9], False),  # not enough trainings yet
])
def test_plateau_rule(history: list[float], capped: bool) -> None:
    run = ICRLRun.__new__(ICRLRun)
    run.config = replace(FAST, plateau_patience=2)
    st = SubsystemProgress("x", history=history, best=max(history))
    assert run._plateaued(st) is capped
    run.config = FAST  # no patience: never
    assert run._plateaued(st) is False


def test_plateau_caps_only_what_the_task_can_do_without(tmp_path: Path) -> None:
    run = ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), replace(FAST, plateau_patience=1))
    assert run._feasible_with_cap("a2", 0.0)  # route B remains
    run.progress["a2"].cap = 0.0
    assert not run._feasible_with_cap("b2", 0.5)  # then B is the only way: b2 must train on
    assert run._feasible_with_cap("b2", 0.96)


def test_plateau_caps_are_lifted_when_the_caps_make_the_task_infeasible(tmp_path: Path) -> None:
    """Route A plateau-capped (B remained), then B's b2 spent its budget untrained: A trains again."""
    run = ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), replace(FAST, plateau_patience=1))
    a2, b2 = run.progress["a2"], run.progress["b2"]
    a2.cap, a2.cap_reason = a2.estimate, "plateau"  # the untrained estimates: far below 0.95
    b2.cap, b2.cap_reason, b2.steps = b2.estimate, "n_max", FAST.n_max
    a2_cap = a2.cap
    record = run.iterate()
    assert record.status == "running" and record.trained in ("a1", "a2")
    assert record.lifted == {"a2": a2_cap}  # the log says what was lifted (and why: format_record)
    assert run.progress["a2"].cap_reason is None and run.progress["b2"].cap_reason == "n_max"
    assert not run._lift_plateau_caps()  # nothing left to lift: the next infeasibility ends the run
    a2 = run.progress["a2"]
    assert a2.lifted and SubsystemProgress.from_json(a2.to_json()).lifted
    run.progress["b2"].cap = run.progress["b2"].cap_reason = None  # route B could again do it all
    a2.history = [a2.estimate] * 5  # no progress at all, and the task could do without a2 ...
    twin = SubsystemProgress.from_json({**a2.to_json(), "lifted": False})
    run._apply_cap(twin)
    assert twin.cap_reason == "plateau"  # ... so a subsystem never lifted would be capped,
    run._apply_cap(a2)
    assert a2.cap is None  # a lifted one is not


def test_a_subsystem_that_never_learns_is_restarted(tmp_path: Path) -> None:
    cfg = replace(FAST, n_train=1024, n_max=8192, restart_patience=2)
    run = ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), cfg)
    run.run(max_iterations=3)
    assert [r["trained"] for r in run.records[1:]] == ["a2"] * 3  # route A first; a2 learns nothing
    assert [r["restarted"] for r in run.records[1:]] == [False, False, True]
    assert run.records[-1]["steps"]["a2"] == 3 * 1024  # the steps before the restart still count
    assert run.progress["a2"].restarts == 1 and run.progress["a2"].since_start == 1


def test_a_stalled_subsystem_the_run_still_trains_restarts_from_a_fresh_network(tmp_path: Path) -> None:
    cfg = replace(FAST, plateau_patience=2, plateau_restart=True)
    run = ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), cfg)
    b2 = run.progress["b2"]
    b2.history, b2.since_start, b2.best = [0.2, 0.95, 0.955, 0.951], 4, 0.955
    assert run._restart_if_due("b2")  # 0.955 and 0.951 are within 0.01 of 0.95: stalled
    assert (b2.restarts, b2.since_start, b2.trainer_file) == (1, 0, "")
    b2.history += [0.3, 0.5]  # the fresh network, two trainings: too soon to judge it
    b2.since_start = 2
    assert not run._restart_if_due("b2")
    b2.history.append(0.9)  # its third: still rising (the old 0.955 does not count against it)
    b2.since_start = 3
    assert not run._restart_if_due("b2")
    off = ICRLRun.start(tmp_path / "off", SMALL, get_world("small"), replace(cfg, plateau_restart=False))
    a1 = off.progress["a1"]
    a1.history, a1.since_start, a1.best = [0.95, 0.95, 0.95], 3, 0.95
    assert not off._restart_if_due("a1")


def test_a_model_that_does_not_fit_the_environment_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match=re.escape(
            "subsystem 'c0': exit state (3, 5, 0) is not a walkable, lava-free state of 'small'")) as info:
        ICRLRun.start(tmp_path / "run", LABYRINTH, get_world("small"), FAST)
    assert str(info.value).endswith("... and 17 more")


def capped_small(tmp_path: Path) -> Path:
    """The fast scenario with a2 and b1 capped at 0.5 by the model file: both routes held at 0.5."""
    text = Path(SMALL).read_text()
    text = text.replace("    horizon: 20\n", "    horizon: 20\n    max_success_prob: 0.5\n")
    text = text.replace("    exit: east_door\n    horizon: 50\n",
                        "    exit: east_door\n    horizon: 50\n    max_success_prob: 0.5\n")
    model = tmp_path / "capped.yaml"
    model.write_text(text)
    return model


def test_infeasible_caps_stop_the_run_and_say_so(tmp_path: Path) -> None:
    model = capped_small(tmp_path)
    run = ICRLRun.start(tmp_path / "run", str(model), get_world("small"), replace(FAST, start_from_file=True))
    assert run.run() == "infeasible"
    last = run.records[-1]
    assert last["trained"] is None and last["total_steps"] == 0
    # both routes are held at 0.5; a2 cannot be made good (its lava nook), b1 could
    message = last["message"]
    assert message.startswith("under the caps the best achievable probability is 0.5 < 0.95 (route ")
    # never asked for more than its optimum (issue 28, item 3)
    assert "a2 alone cannot lift it: no policy of it reaches more than 0.8914 (now 0.5)" in message
    # b2 and b3, uncapped, count at their optima (a hair below 1), so b1 needs a hair above 0.95
    assert "b1 needs >= 0.9501 (now 0.5, the model file's max_success_prob)" in message
    assert message.endswith("or a threshold of at most 0.4999 (the most these caps allow)")


def test_hlm_train_ends_an_infeasible_run_with_what_to_try(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.train import main

    model = capped_small(tmp_path)
    assert main([str(model), "--env", "small", "--out", str(tmp_path / "run"), "--start-from-file",
                 "--quiet"]) == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("infeasible: under the caps the best achievable probability is 0.5 < 0.95")
    assert "to try (other caps as they are): " in last and "b1 needs >= 0.95" in last


def test_optimal_caps_skip_the_route_no_policy_can_make_good(tmp_path: Path) -> None:
    run = ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), replace(FAST, optimal_caps=True))
    run.run(max_iterations=1)
    assert run.status == "stopped"
    first = run.records[1]
    assert first["synthesis"]["route"] == ["b1", "b2", "b3"]
    assert first["caps"]["a2"] == {"cap": pytest.approx(0.8913, abs=1e-4), "reason": "optimal"}


# -- the fast scenario, end to end --------------------------------------------------------------


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory: pytest.TempPathFactory) -> ICRLRun:
    run = ICRLRun.start(tmp_path_factory.mktemp("icrl") / "small", SMALL, get_world("small"), FAST)
    run.run()
    return run


def test_fast_scenario_switches_route_and_meets_the_threshold(fast_run: ICRLRun) -> None:
    records = fast_run.records
    assert fast_run.status == "met"
    routes = [tuple(r["synthesis"]["route"]) for r in records if r["synthesis"]]
    assert routes[0] == ("a1", "a2") and routes[-1] == ("b1", "b2", "b3")
    switch = routes.index(("b1", "b2", "b3"))
    before = records[switch]  # the last record before the first synthesis of route B
    assert before["caps"]["a2"]["reason"] == "n_max"
    assert before["steps"]["a2"] >= FAST.n_max
    last = records[-1]
    assert last["predicted"] >= FAST.threshold
    assert last["route"] == ["b1", "b2", "b3"]
    assert last["total_steps"] <= 150_000
    assert all(s <= FAST.n_max + 512 for s in last["steps"].values())


def test_fast_scenario_measurement_agrees_with_the_prediction(fast_run: ICRLRun) -> None:
    records = fast_run.records
    level = 1 - 0.01 / len(records)  # exact estimates: each prediction is the composed system's true
    for r in records:  # value; all records' intervals hold together with probability >= 0.99
        m = r["measured"]
        lo, hi = CompositeCounts(m["successes"], m["trials"], 0, ()).interval(level)
        assert lo <= r["predicted"] <= hi, r["iteration"]
    last = fast_run.records[-1]
    planner = fast_run.planner
    meta = planner.best(last["estimates"]).policy
    big = composite_rollouts(fast_run.world, fast_run.model_spec, planner.walk(meta), fast_run.policies, 3000,
                             seed=99)
    lo, hi = big.interval(0.99)
    assert lo <= last["predicted"] <= hi


def test_rollout_certificates_look_with_spent_confidence_and_bound_the_true_value(tmp_path: Path) -> None:
    """Rollout estimates, Hoeffding bounds, sampled actions: the run stops on a look's certificate,
    each look at its share of alpha (look k: alpha / (k (k + 1))), and the certified value is below
    the composed system's true success probability (from the final policies' exact values)."""
    cfg = replace(FAST, estimator="rollouts", confidence=0.9, bound="hoeffding", deterministic=False,
                  threshold=0.5, seed=1)
    run = ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), cfg)
    assert run.run(max_iterations=25) == "met"
    certs = [r["certificate"] for r in run.records]
    looks = [c["look"] for c in certs if c["look"] is not None]
    assert [lk["index"] for lk in looks] == list(range(1, len(looks) + 1))
    for lk in looks:
        assert lk["confidence"] == pytest.approx(look_confidence(0.9, lk["index"]))
        assert lk["guide_value"] >= cfg.threshold  # a look is taken only when the guide meets T
    assert all(not c["holds"] for c in certs[:-1]) and certs[-1]["holds"]
    last = certs[-1]
    assert last["confidence"] == 0.9 and last["value"] >= cfg.threshold
    assert f"(look {len(looks)} of the run" in last["statement"]
    assert all(c["value"] < cfg.threshold for c in certs[:-1] if c["look"] is None)
    subs = {s.name: s for s in run.subsystems}
    true = {n: exact_values(run.policies[n], subs[n], run.world.mdp(), deterministic=False).value
            for n in last["route"]}
    assert last["value"] <= math.prod(true.values())
    for n in last["route"]:
        assert last["lower"][n] <= true[n]
    assert all(c["kind"] == "rollouts" for c in certs)
    assert run.looks.taken == len(looks)  # the look counter is state, saved in the checkpoint
    assert RunFolder(run.out).load().looks == len(looks)
    old = tmp_path / "format-1"
    shutil.copytree(run.out, old)
    downgrade_to_format_1(old)  # the previous version's checkpoint: the looks are recounted once
    assert RunFolder(old).load().looks == len(looks)
    from learning.plots.figures import plot_run

    assert all(p.stat().st_size > 1000 for p in plot_run(run.out, out=tmp_path / "plots")
               if p.suffix == ".png")


def cap_route_b(run: ICRLRun) -> ICRLRun:
    """Route B's subsystems at estimate 1.0 and capped there (budgets spent), as if trained."""
    for n in ("b1", "b2", "b3"):
        run.progress[n].cap, run.progress[n].cap_reason = 1.0, "n_max"
        run.progress[n].estimate = 1.0
    run._update_lower(0)
    return run


def test_caps_that_meet_the_task_without_a_certificate_end_the_run(tmp_path: Path) -> None:
    """Route B capped at 1.0 (budgets spent) lifts the synthesis' lower bounds to T, but the untrained
    policies' rollouts certify nothing: no training can help, so the run ends and says why."""
    cfg = replace(FAST, estimator="rollouts", confidence=0.9, n_rollouts=20)
    run = cap_route_b(ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), cfg))
    record = run.iterate()
    assert run.status == "infeasible" and record.status == "infeasible"
    assert record.trained is None and record.certificate is not None and not record.certificate.holds
    assert record.message is not None
    assert "only with capped subsystems at their caps (b1: certified >= 0, cap 1; b2:" in record.message
    assert "more rollouts per entry state (--rollouts)" in record.message


def test_a_short_end_to_end_certificate_trains_the_route_on(tmp_path: Path) -> None:
    """The estimates of route B meet T, so no gap is positive; the run stops only on an end-to-end
    certificate of 0.99, which 20 composed rollouts cannot give: it trains the route's subsystem
    with the most room (first in HLM order on a tie), and, once every subsystem of the route is at
    its cap, ends infeasible and says why, instead of reporting the task met."""
    cfg = replace(FAST, composite_rollouts=20, end_to_end_confidence=0.95, end_to_end_threshold=0.99)
    run = ICRLRun.start(tmp_path / "run", SMALL, get_world("small"), cfg)
    assert run.history[0].end_to_end is not None and not run.history[0].end_to_end.holds
    for n in ("b1", "b2", "b3"):
        run.progress[n].estimate = 0.999
    run._update_lower(0)
    record = run.iterate()
    assert record.route == ("b1", "b2", "b3") and record.trained == "b1"
    assert record.for_end_to_end == ("b1",) and record.to_json()["for_end_to_end"] == ["b1"]
    assert record.status == "running"

    capped = cap_route_b(ICRLRun.start(tmp_path / "capped", SMALL, get_world("small"), cfg))
    record = capped.iterate()
    assert capped.status == "infeasible" and record.trained is None and record.message is not None
    assert "the composed system's end-to-end certificate does not" in record.message
    assert "every subsystem of the route is at its cap" in record.message
    # untrained policies: the composed system itself is far below 0.99, so more rollouts cannot help
    assert f"succeeded in {record.measured.successes}/20 rollouts, below 0.99" in record.message


def test_log_and_checkpoint_hold_every_iteration(fast_run: ICRLRun) -> None:
    log = read_log(fast_run.out)
    assert [strip(r) for r in log] == [strip(r) for r in fast_run.records]
    assert [r["iteration"] for r in log] == list(range(len(log)))
    state = json.loads((fast_run.out / "state.json").read_text())
    assert state["status"] == "met" and len(state["records"]) == len(log)
    trainers = sorted(p.name for p in (fast_run.out / "trainers").iterdir())
    assert len(trainers) == 5 and all(p.endswith(".zip") for p in trainers)
    first = log[1]
    assert set(first) >= {"iteration", "total_steps", "trained", "steps", "estimates", "caps", "synthesis",
                          "route", "predicted", "measured", "certificate", "wall_time"}


@pytest.mark.parametrize("checkpoint_format", [2, 1])
def test_resume_repeats_the_uninterrupted_iterations(fast_run: ICRLRun, tmp_path: Path,
                                                     checkpoint_format: int) -> None:
    """Also from a checkpoint of the previous version (format 1, records of schema 1)."""
    out = tmp_path / "resumed"
    run = ICRLRun.start(out, SMALL, get_world("small"), FAST)
    assert run.run(max_iterations=3) == "stopped"
    if checkpoint_format == 1:
        downgrade_to_format_1(out)
    (out / "trainers" / "a2.0099.tmp.zip").write_bytes(b"a torn write")  # a killed iteration's leftovers
    with open(out / "log.jsonl", "a") as f:
        f.write('{"iteration": 4, "tot')
    again = ICRLRun.resume(out)
    assert len(read_log(out)) == 4  # the torn line is gone
    again.run(max_iterations=2)
    n = len(again.records)
    assert n == 6
    assert [strip(r) for r in again.records] == [strip(r) for r in fast_run.records[:n]]
    assert not (out / "trainers" / "a2.0099.tmp.zip").exists()


def test_resume_and_start_errors(tmp_path: Path, fast_run: ICRLRun) -> None:
    with pytest.raises(RunError, match=re.escape("no checkpoint (state.json) to resume")):
        ICRLRun.resume(tmp_path)
    with pytest.raises(RunError, match=re.escape("already holds a run; resume it with --resume")):
        ICRLRun.start(fast_run.out, SMALL, get_world("small"), FAST)
    with pytest.raises(RunError, match=re.escape("the run has ended (status met)")):
        fast_run.iterate()
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "state.json").write_text(json.dumps({"format": 7}))
    with pytest.raises(RunError, match=re.escape(
            "checkpoint format 7, this version resumes formats 1, 2; resume it with the hlm-toolkit "
            "version that wrote it, or start a new run in another --out")):
        ICRLRun.resume(foreign)


# -- hlm-train and its plots ----------------------------------------------------------------------


def test_cli_runs_stops_resumes_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    args = [SMALL, "--env", "small", "--out", str(out), "--n-train", "512", "--n-max", "1024",
            "--rollouts", "50", "--seed", "3", "--confidence", "0.9"]
    assert main([*args, "--max-iterations", "2"]) == 1
    captured = capsys.readouterr()
    assert "stopped after --max-iterations" in captured.out
    assert "iteration   1" in captured.err and "iteration   2" in captured.err
    assert main([*args, "--resume", "--max-iterations", "1", "--quiet"]) == 1
    assert "stopped after --max-iterations" in capsys.readouterr().out
    log = read_log(out)
    assert [r["iteration"] for r in log] == [0, 1, 2, 3]
    assert all(r["certificate"]["confidence"] == 0.9 for r in log)
    assert main(["plot", str(out)]) == 0
    written = capsys.readouterr().out.split()
    assert [Path(p).name for p in written] == ["task_success.png", "schedule.png", "specifications.png",
                                               "specifications.md", "hlm.png"]
    for p in written:
        assert Path(p).stat().st_size > 1000 or p.endswith(".md")
    assert (out / "task_success.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| subsystem |" in (out / "specifications.md").read_text()


def test_a_map_file_of_your_own_trains_like_the_built_in_world(tmp_path: Path) -> None:
    """--env MAP: the small scenario's map drawn in a file gives the run --env small gives, record for
    record; the run keeps a copy of the map and resumes without the original."""
    bundled = MODELS / "small_labyrinth_map.txt"
    assert GridLayout.from_file(bundled, SMALL_LAYOUT.initial_state).rows == SMALL_LAYOUT.rows
    drawn = tmp_path / "my_map.txt"
    drawn.write_text(bundled.read_text())
    args = ["--n-train", "512", "--n-max", "1024", "--rollouts", "20", "--seed", "5", "--quiet"]
    assert main([SMALL, "--env", "small", "--out", str(tmp_path / "builtin"), *args,
                 "--max-iterations", "2"]) == 1
    assert main([SMALL, "--env", str(drawn), "--out", str(tmp_path / "mine"), *args,
                 "--max-iterations", "1"]) == 1
    drawn.unlink()
    assert (tmp_path / "mine" / "map.txt").read_text().splitlines() == list(SMALL_LAYOUT.rows)
    assert main([SMALL, "--out", str(tmp_path / "mine"), "--resume", "--max-iterations", "1",
                 "--quiet"]) == 1
    mine, builtin = read_log(tmp_path / "mine"), read_log(tmp_path / "builtin")
    assert len(mine) == 3 and [strip(r) for r in mine] == [strip(r) for r in builtin]
    state = json.loads((tmp_path / "mine" / "state.json").read_text())
    assert state["world"] == "map:my_map" and state["map"] == "map.txt"


def test_a_bad_map_file_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("#####\n#.X.#\n#####\n")
    assert main([SMALL, "--env", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hlm-train: error: layout 'bad':") and "unknown cell characters 'X'" in err
    fine = tmp_path / "fine.txt"
    fine.write_text("#####\n#...#\n#####\n")
    assert main([SMALL, "--env", str(fine), "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert "the model does not fit the environment" in err
    assert "subsystem 'a1': exit state (2, 5, 1) is not a walkable, lava-free state of 'map:fine'" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([SMALL, "--env", "smal", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hlm-train: error: unknown environment 'smal'") and err.count("\n") == 1
    assert main([SMALL, "--out", str(tmp_path / "y"), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main([SMALL, "--out", str(tmp_path / "z"), "--n-train", "0"]) == 2
    assert "expected a positive integer, found 0" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "nothing")]) == 2
    assert "no log.jsonl" in capsys.readouterr().err


def test_plots_of_the_fast_run(fast_run: ICRLRun, tmp_path: Path) -> None:
    from learning.plots.figures import plot_run, specifications_markdown

    paths = plot_run(fast_run.out, out=tmp_path)
    assert all(p.stat().st_size > 0 for p in paths)
    md = specifications_markdown(fast_run.records)
    assert "route at" in md and "**" in md and "b3" in md
    at = specifications_markdown(fast_run.records, at=[0, 10**9])
    assert at.count("route at") == 2


@pytest.mark.slow
def test_labyrinth_run_meets_the_threshold_faster_than_the_paper(tmp_path: Path) -> None:
    """The full labyrinth (5 to 10 minutes on 2 cores) with bench/icrl.py's best settings: exact
    estimates, one-hot observations, best snapshots, 25 k steps per iteration, plateau capping and
    restarts meet 0.95, certified by the exact values, in half the paper's median (1.4 M steps);
    seed 0 took 551,936 steps here."""
    cfg = ICRLConfig(n_train=25_000, plateau_patience=2, restart_patience=4, confidence=0.95,
                     ppo=PPOConfig(observation="onehot"))
    run = ICRLRun.start(tmp_path / "labyrinth", LABYRINTH, get_world("labyrinth"), cfg)
    assert run.run() == "met"
    last = run.records[-1]
    assert last["certificate"]["holds"] and last["certificate"]["value"] == pytest.approx(last["predicted"])
    assert last["total_steps"] < 700_000
    assert last["route"] == ["c1", "c3", "c8", "c10", "c11"]
    lo, hi = last["measured"]["ci99"]
    assert lo <= last["predicted"] <= hi
