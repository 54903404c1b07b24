from typing import Any

import gymnasium as gym
import numpy as np

from learning.adapter import GymAdapter
from learning.config import ICRLConfig, PPOConfig
from learning.icrl import ICRLRun
from verification.whitebox import explicit_mdp

HOLES = [5, 7, 11, 12]  # map SFFF/FHFH/FFFH/HFFG; states 0..15, row by row; the goal is 15


def make() -> Any:
    return gym.make("FrozenLake-v1", map_name="4x4", is_slippery=True)


def start(env: Any, state: Any, seed: int | None) -> int:  # an episode at `state`; its observation
    env.reset(seed=seed)
    env.unwrapped.s = int(state)
    return int(state)  # FrozenLake observes its state (SB3 one-hot encodes it)


P = make().unwrapped.P  # {state: {action: [(probability, next state, reward, done), ...]}}
mdp = explicit_mdp({s: {a: {y: sum(p for p, z, *_ in P[s][a] if z == y) for _, y, *_ in P[s][a]}
                        for a in P[s]} for s in P if s not in HOLES}, failure=HOLES)  # holes absorb
lake = GymAdapter(name="frozen-lake", make=make, start=start, read_state=lambda env: int(env.unwrapped.s),
                  observe_states=lambda states: np.asarray(states, dtype=np.int64),
                  failure=lambda states: np.isin(np.asarray(states), HOLES), mdp=lambda: mdp)
config = ICRLConfig(threshold=0.6, n_train=4096, n_max=24576, confidence=0.95, seed=11,
                    ppo=PPOConfig(learning_rate=1e-3, ent_coef=0.01, train_horizon=None))
run = ICRLRun.start("runs/frozen_lake", "models/frozen_lake.yaml", lake, config)
run.run()
last = run.history[-1]
lo, hi = last.measured.ci99
print(f"{run.status} after {last.iteration} iterations ({last.total_steps:,} steps): predicted "
      f"{last.predicted:.4f}, measured {last.measured.rate:.4f} (99% interval {lo:.4f}-{hi:.4f})")
assert last.certificate is not None  # with a confidence, every iteration has one
print(f"certificate: {last.certificate.statement}; route {' -> '.join(last.certificate.route)}")
