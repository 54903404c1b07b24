"""One subsystem trained alone with PPO: its success after every chunk of training.

Usage::

    python bench/subsystem.py --subsystems c1 c3 c10 --seeds 20 21 --steps 150000 --chunk 25000
        [--ent-coef 0.01] [--train-horizon N|horizon] [--lr 2.5e-4] [--lr-end X] [--n-envs 4]
        [--observation onehot] [--n-epochs 10] [--steps-per-update 512] [--json OUT.json]
    python bench/subsystem.py --env point-maze --model models/continuous_labyrinth.yaml \
        --subsystems c8 --seeds 50 --steps 301056 --chunk 25088 --reward progress [--rollouts 200]
        [--horizon 300]

For each (subsystem, seed) a fresh PPO trainer (the settings ``hlm-train`` uses,
changed only by the flags given) trains ``--chunk`` steps at a time; after each
chunk the policy is frozen and its exact probability of reaching the exit
within the horizon is computed on the known MDP, for the policy's mode (what
ICRL evaluates and runs) and for its sampled actions. Prints one line per
(subsystem, seed) with the mode's values chunk by chunk, then per subsystem
and overall the mean and minimum of the final and best values, and the
chunks needed to reach 0.99. With ``--explain``, after the last chunk, where the mode
policy's runs are at the horizon: at the exit, in lava, or still going, and in which
states most of the still-going probability sits (a loop, or a region the policy
never learned).

On ``point-maze`` (no MDP is known) the success after each chunk is instead the rate of
``--rollouts`` rollouts from entry states drawn uniformly from the entry regions, for the
policy's sampled actions (what ICRL evaluates and runs there) and for its mode; the PPO
settings are ``hlm-train``'s for point-maze (observations and rewards normalised, training
episodes of the subsystem's horizon) and ``--reward`` picks the subsystem reward.

This is how the ideas of issue 13 (why PPO stalls below 0.97-0.99 on the
single-room subsystems) and the continuous rewards were measured, on seeds not used for
anything else.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from hlm.io import load_model
from learning.adapters.worlds import CONTINUOUS_REWARDS, ContinuousWorld, World, get_world
from learning.core.config import OBSERVATIONS, ICRLConfig
from learning.core.tasks import SubsystemTask, subsystem_tasks
from learning.estimation.estimate import exact_values
from learning.estimation.rollouts import estimate_counts
from learning.training.jobs import freeze, make_trainer
from verification.whitebox import ExplicitMDP, policy_chain


def _horizon(text: str) -> int | None:
    return None if text == "horizon" else int(text)


def explain(mdp: ExplicitMDP, policy: Any, task: SubsystemTask, shown: int = 8) -> None:
    """Where the mode policy's runs are after the horizon, from the entry states (uniform): at the
    exit, in lava, or still going; and the states holding most of the still-going probability,
    with the mode's action there (0 left, 1 right, 2 forward). The chain is
    :func:`verification.whitebox.policy_chain`'s (exit and lava absorbing)."""
    acting = [x for x, acts in zip(mdp.states, mdp.actions, strict=True) if acts]
    modes = dict(zip(acting, policy.actions(acting).tolist(), strict=True))
    chain, exits = policy_chain(mdp, modes, task.exit_states)
    d = np.zeros(mdp.n_states)
    d[mdp.indices(task.entry_states, "entry states")] = 1.0 / len(task.entry_states)
    for _ in range(task.horizon):
        d = chain.T @ d
    lava = np.zeros(mdp.n_states, dtype=bool)
    lava[list(mdp.failure)] = True
    going = np.where(exits | lava, 0.0, d)
    print(f"    after {task.horizon} steps: exit {d[exits].sum():.4f}, lava {d[lava].sum():.4f}, still "
          f"going {going.sum():.4f}; most of the still going at: " + ", ".join(
              f"{mdp.states[i]} {going[i]:.4f} (mode {modes.get(mdp.states[i])})"
              for i in np.argsort(-going)[:shown] if going[i] > 0))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="models/labyrinth.yaml")
    p.add_argument("--env", default="labyrinth")
    p.add_argument("--subsystems", nargs="+", default=["c1", "c3", "c10"])
    p.add_argument("--seeds", nargs="+", type=int, default=[20, 21])
    p.add_argument("--steps", type=int, default=150_000)
    p.add_argument("--chunk", type=int, default=25_000)
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--train-horizon", type=_horizon, default=None,
                   help="training episode length (default: 1600 on gridworlds, the horizon on point-maze)")
    p.add_argument("--lr", type=float, default=2.5e-4)
    p.add_argument("--n-envs", type=int, default=4)
    p.add_argument("--n-epochs", type=int, default=10)
    p.add_argument("--steps-per-update", type=int, default=512)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--observation", choices=OBSERVATIONS, default="onehot")
    p.add_argument("--reward", choices=CONTINUOUS_REWARDS, default="progress",
                   help="point-maze's reward (default progress, hlm-train's)")
    p.add_argument("--rollouts", type=int, default=200, help="point-maze: rollouts per evaluation")
    p.add_argument("--horizon", type=int, default=None,
                   help="the subsystems' horizon, for training and evaluation (default: the model's)")
    p.add_argument("--explain", action="store_true",
                   help="after the last chunk, say where the mode policy's missing probability is")
    p.add_argument("--json", default=None, help="write the curves here")
    args = p.parse_args()
    torch.set_num_threads(1)

    world = get_world(args.env)
    continuous = isinstance(world, ContinuousWorld)
    if isinstance(world, ContinuousWorld):
        world = replace(world, reward=args.reward)
        mdp = None
    else:
        assert isinstance(world, World)
        mdp = world.explicit_mdp()
        assert mdp is not None
    tasks = {t.name: t for t in subsystem_tasks(load_model(args.model))}
    base = ICRLConfig()
    horizon = args.train_horizon if args.train_horizon is not None or continuous else 1600
    ppo = replace(base.ppo, ent_coef=args.ent_coef, train_horizon=horizon,
                  learning_rate=args.lr, n_envs=args.n_envs, n_epochs=args.n_epochs,
                  steps_per_update=args.steps_per_update, gamma=args.gamma,
                  observation=args.observation, normalize_reward=continuous,
                  normalize_observation=continuous)
    config = replace(base, ppo=ppo)
    print(f"settings: {ppo}")
    results: dict[str, Any] = {"settings": vars(args), "runs": []}
    for name in args.subsystems:
        task = tasks[name] if args.horizon is None else replace(tasks[name], horizon=args.horizon)
        for seed in args.seeds:
            t0 = time.perf_counter()
            trainer = make_trainer(world, config, task, seed, None)
            modes: list[float] = []
            sampled: list[float] = []
            done = 0
            while done < args.steps:
                trainer.train(args.chunk)
                done = trainer.steps_done
                policy, _ = freeze(world, trainer)
                if mdp is None:  # rollouts from the entry regions, seeded by the steps so far
                    for out, det in ((sampled, False), (modes, True)):
                        (c,) = estimate_counts(world, policy, task, args.rollouts, seed + done,
                                               deterministic=det)
                        out.append(c.successes / c.trials)
                else:
                    modes.append(exact_values(policy, task, mdp).value)  # type: ignore[arg-type]
                    sampled.append(exact_values(policy, task, mdp, deterministic=False).value)  # type: ignore[arg-type]
            wall = time.perf_counter() - t0
            curve = sampled if mdp is None else modes  # what ICRL evaluates
            reach = next((i + 1 for i, v in enumerate(curve) if v >= 0.99), None)
            if mdp is None:
                print(f"{name} seed {seed}: sampled " + " ".join(f"{v:.3f}" for v in sampled)
                      + " | mode " + " ".join(f"{v:.3f}" for v in modes) + " | >=0.99 after "
                      + (f"{reach} chunks" if reach else "never") + f" | {wall:.0f} s", flush=True)
            else:
                print(f"{name} seed {seed}: mode " + " ".join(f"{v:.3f}" for v in modes)
                      + f" | sampled final {sampled[-1]:.3f} | >=0.99 after "
                      + (f"{reach} chunks" if reach else "never") + f" | {wall:.0f} s", flush=True)
            if args.explain and mdp is not None:
                explain(mdp, policy, task)
            results["runs"].append({"subsystem": name, "seed": seed, "mode": modes, "sampled": sampled,
                                    "curve": curve, "wall": wall, "chunks_to_099": reach})
    runs = results["runs"]
    for name in [*args.subsystems, None]:
        rs = [r for r in runs if name is None or r["subsystem"] == name]
        final = [r["curve"][-1] for r in rs]
        best = [max(r["curve"]) for r in rs]
        hit = [r["chunks_to_099"] for r in rs if r["chunks_to_099"]]
        print(f"{name or 'all'}: final mean {statistics.mean(final):.4f} min {min(final):.4f}; "
              f"best mean {statistics.mean(best):.4f} min {min(best):.4f}; reached 0.99 in "
              f"{len(hit)}/{len(rs)}" + (f", median {statistics.median(hit)} chunks" if hit else ""))
    results["final_mean"] = float(np.mean([r["curve"][-1] for r in runs]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
