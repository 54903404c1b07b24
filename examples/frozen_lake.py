from typing import Any

import gymnasium as gym
import numpy as np

from learning.core.adapter import GymAdapter
from learning.core.config import ICRLConfig, PPOConfig
from learning.icrl.loop import ICRLRun
from learning.icrl.report import LiveDisplay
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
                    max_total_steps=200_000,  # the step limit (hlm-train --max-steps): status budget
                    ppo=PPOConfig(learning_rate=1e-3, ent_coef=0.01, train_horizon=None))
display = LiveDisplay()  # hlm-train's progress on stderr: a bar while training, a line per iteration
run = ICRLRun.start("runs/frozen_lake", "models/frozen_lake.yaml", lake, config, reporter=display)
run.run(display)
print("\n".join(run.summary()))  # hlm-train's closing lines; an infeasible end says why, last
