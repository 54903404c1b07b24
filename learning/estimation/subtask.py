"""A subsystem's training environment: start at an entry state, succeed at an exit state.

:class:`SubtaskEnv` turns an environment whose state can be chosen at reset
(both labyrinth implementations of :mod:`learning.envs.labyrinth`) and a
subsystem (entry states, exit states, horizon) into the episodic task the
subsystem's policy learns, as in the paper's experiments (Neary et al.,
ICAPS 2022, Sec. 6): reset draws an entry state uniformly at random; the
reward is 1.0 on first reaching an exit state and 0 otherwise; an episode
terminates at an exit state (``info["is_success"]``), a failure state
(lava, ``info["failure"]``) or a state of the subsystem's avoid set (the model
file's ``avoid:``; ``info["failure"]`` and ``info["avoided"]``) and is
truncated after ``horizon`` steps. The
base environment's own rewards, terminations (its goal) and time limit do
not apply; only its dynamics, its observations and its failure states do.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable
from typing import Any, Protocol, SupportsFloat, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from hlm.errors import ParameterError
from learning.core.adapter import EnvAdapter, ShapedReward
from learning.core.tasks import SubsystemTask


@runtime_checkable
class StatefulEnv(Protocol):
    """What :class:`SubtaskEnv` needs from the unwrapped environment.

    Besides these methods, ``reset(options={"state": s})`` must start the
    episode at state ``s``.
    """

    def get_state(self) -> Any:
        """The current state (hashable)."""

    def is_valid_state(self, state: Any) -> bool:
        """Whether ``state`` is a state of the environment."""

    def is_failure(self, state: Any) -> bool:
        """Whether ``state`` is a failure state (absorbing; the episode ends there)."""


class SubtaskEnv(gym.Wrapper[Any, Any, Any, Any]):
    """Train one subsystem: uniform entry states, reward 1.0 at the exit, episodes of ``horizon`` steps.

    Args:
        env: The environment; ``env.unwrapped`` must be a :class:`StatefulEnv`.
        entry_states: Where episodes start (drawn uniformly; repeats are dropped).
        exit_states: Where the subsystem succeeds.
        horizon: Steps after which an episode is truncated.
        seed: Seeds the entry-state draws and, at the first reset without a
            seed, the environment; ``reset(seed=...)`` reseeds both.
        avoid_states: Where the subsystem fails: an episode that enters one ends there,
            unsuccessful, as in a failure state.

    Raises:
        ParameterError: An environment without the needed methods, no entry
            or exit states, unknown states, entry or exit states that are
            failure states, entry states that are exit states, entry or exit
            states that are avoid states, or a horizon that is not a positive
            integer (every problem, together).
    """

    def __init__(self, env: gym.Env[Any, Any], entry_states: Iterable[Hashable],
                 exit_states: Iterable[Hashable], horizon: int, seed: int | None = None,
                 avoid_states: Iterable[Hashable] = ()) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, StatefulEnv):
            raise ParameterError(f"SubtaskEnv needs an environment with get_state, is_valid_state and "
                                 f"is_failure; {type(base).__name__} has not all of them")
        self._base: StatefulEnv = base
        self.entry_states = tuple(dict.fromkeys(_as_state(s) for s in entry_states))
        self.exit_states = tuple(dict.fromkeys(_as_state(s) for s in exit_states))
        self._exit_set = frozenset(self.exit_states)
        self.avoid_states = tuple(dict.fromkeys(_as_state(s) for s in avoid_states))
        self._avoid_set = frozenset(self.avoid_states)
        self.horizon = horizon
        problems = self._problems()
        if problems:
            raise ParameterError("invalid subtask:\n  " + "\n  ".join(problems))
        self._seed = seed
        self._entry_rng = _entry_generator(seed)
        self._seeded = False
        self._steps: int | None = None
        self._done = False
        self._adapter: EnvAdapter | None = None
        self._task: SubsystemTask | None = None
        self._state: Any = None  # with an adapter: the state before the next step (for its reward)

    @classmethod
    def from_subsystem(cls, env: gym.Env[Any, Any], subsystem: SubsystemTask,
                       seed: int | None = None) -> SubtaskEnv:
        """The training environment of a subsystem's task (its entry, exit and avoid states, horizon)."""
        return cls(env, subsystem.entry_states, subsystem.exit_states, subsystem.horizon, seed,
                   subsystem.avoid_states)

    @classmethod
    def for_adapter(cls, adapter: EnvAdapter, task: SubsystemTask, horizon: int | None = None,
                    seed: int | None = None) -> SubtaskEnv:
        """A subsystem's training environment on any :class:`~learning.core.adapter.EnvAdapter`.

        Episodes start at a state drawn from the task's entry conditions (a condition uniformly,
        then :meth:`~learning.core.adapter.EnvAdapter.sample_states`), succeed when the state enters
        its exit condition and fail at the adapter's failure states and in its avoid condition
        (``task.avoid_condition``, a failure for the reward too). The reward is the adapter's
        :meth:`~learning.core.adapter.ShapedReward.subtask_reward` if it has one, else 1.0 at the exit.

        Raises:
            ParameterError: The task has no conditions or a bad horizon.
        """
        if not task.entry_conditions or task.exit_condition is None:
            raise ParameterError(f"subsystem '{task.name}' needs its conditions (use subsystem_tasks)")
        h = task.horizon if horizon is None else horizon
        if isinstance(h, bool) or not isinstance(h, int | np.integer) or h < 1:
            raise ParameterError(f"horizon must be a positive integer, found {h!r}")
        env = cls.__new__(cls)
        gym.Wrapper.__init__(env, adapter.make_env())
        env.entry_states = task.entry_states
        env.exit_states = task.exit_states
        env._exit_set = frozenset(task.exit_states)
        env.avoid_states = task.avoid_states
        env._avoid_set = frozenset(task.avoid_states)
        env.horizon = int(h)
        env._seed = seed
        env._entry_rng = _entry_generator(seed)
        env._seeded = False
        env._steps = None
        env._done = False
        env._adapter = adapter
        env._task = task
        env._state = None
        return env

    def _draw_entry(self) -> Any:
        if self._adapter is None:
            return self.entry_states[int(self._entry_rng.integers(len(self.entry_states)))]
        assert self._task is not None  # set with the adapter
        conditions = self._task.entry_conditions
        condition = conditions[int(self._entry_rng.integers(len(conditions)))]
        drawn = self._adapter.sample_states(condition, 1, self._entry_rng)
        first = drawn[0]
        return tuple(float(v) for v in first) if isinstance(drawn, np.ndarray) else first

    def _outcome(self) -> tuple[Any, bool, bool, bool, float]:
        """The state after a step, whether it is an exit, a failure or an avoid state, and the reward.

        An avoid state is a failure (the model file keeps avoid and exit sets disjoint).
        """
        if self._adapter is None:
            state = self._base.get_state()
            success = state in self._exit_set
            avoided = not success and state in self._avoid_set
            failure = avoided or (not success and self._base.is_failure(state))
            return state, success, failure, avoided, (1.0 if success else 0.0)
        assert self._task is not None and self._task.exit_condition is not None
        adapter = self._adapter
        state = adapter.state_of(self.env)
        success = bool(adapter.contains(self._task.exit_condition, [state])[0])
        avoid = self._task.avoid_condition
        avoided = not success and avoid is not None and bool(adapter.contains(avoid, [state])[0])
        failure = avoided or (not success and bool(adapter.is_failure([state])[0]))
        if isinstance(adapter, ShapedReward):
            reward = float(adapter.subtask_reward(self._state, state, self._task.exit_condition, success,
                                                  failure))
        else:
            reward = 1.0 if success else 0.0
        self._state = state
        return state, success, failure, avoided, reward

    def _problems(self) -> list[str]:
        problems = []
        if not self.entry_states:
            problems.append("no entry states")
        if not self.exit_states:
            problems.append("no exit states")
        horizon = self.horizon
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            problems.append(f"horizon must be a positive integer, found {self.horizon!r}")
        for what, states in (("entry", self.entry_states), ("exit", self.exit_states)):
            for s in states:
                if not self._base.is_valid_state(s):
                    problems.append(f"{what} state {s!r} is not a state of the environment")
                elif self._base.is_failure(s):
                    problems.append(f"{what} state {s!r} is a failure state")
        overlap = [s for s in self.entry_states if s in self._exit_set]
        if overlap:
            problems.append(f"entry states that are exit states: {', '.join(map(repr, overlap))}")
        for s in self.avoid_states:
            if not self._base.is_valid_state(s):
                problems.append(f"avoid state {s!r} is not a state of the environment")
        for what, states in (("entry", self.entry_states), ("exit", self.exit_states)):
            inside = [s for s in states if s in self._avoid_set]
            if inside:
                problems.append(f"{what} states that are avoid states: {', '.join(map(repr, inside))}")
        return problems

    @property
    def steps(self) -> int:
        """Steps taken in the current episode (0 before the first reset)."""
        return self._steps or 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        """Start an episode at an entry state drawn uniformly.

        Args:
            seed: Reseeds the entry-state draws and the environment.
            options: Passed on to the environment, with ``state`` set to the entry state.

        Returns:
            The observation and info with ``entry_state``.
        """
        if seed is None and not self._seeded:
            seed = self._seed
        if seed is not None:
            self._entry_rng = _entry_generator(seed)
        self._seeded = True
        entry = self._draw_entry()
        if self._adapter is not None:
            obs = self._adapter.reset_to(self.env, entry, seed)
            self._state = self._adapter.state_of(self.env)
            self._steps = 0
            self._done = False
            return obs, {"entry_state": entry}
        obs, info = self.env.reset(seed=seed, options={**(options or {}), "state": entry})
        if self._base.get_state() != entry:
            raise ParameterError(f"the environment ignored options['state']: asked for {entry!r}, "
                                 f"started at {self._base.get_state()!r}")
        self._steps = 0
        self._done = False
        return obs, {**info, "entry_state": entry}

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the environment; reward 1.0 and termination at an exit state, termination at failure
        (a failure state or an avoid state).

        Returns:
            Observation, reward, terminated, truncated and info with
            ``is_success`` (an exit state reached), ``failure``, ``avoided`` (an avoid state
            entered; a failure too), ``state`` and ``steps``.

        Raises:
            ResetNeeded: Before the first reset or after the episode ended.
        """
        if self._steps is None or self._done:
            raise ResetNeeded("call reset before step (the episode has not started or has ended)")
        obs, _, _, _, info = self.env.step(action)
        state, success, failure, avoided, reward = self._outcome()
        self._steps += 1
        terminated = success or failure
        truncated = not terminated and self._steps >= self.horizon
        self._done = terminated or truncated
        info = {**info, "is_success": success, "failure": failure, "avoided": avoided, "state": state,
                "steps": self._steps}
        return obs, reward, terminated, truncated, info


def _as_state(state: Hashable) -> Hashable:
    """Lists (from YAML or JSON) and arrays become tuples of Python scalars."""
    if isinstance(state, list | np.ndarray):
        return tuple(np.asarray(state).tolist())
    return state


def _entry_generator(seed: int | None) -> np.random.Generator:
    """The entry-state generator: a child of ``seed`` independent of the environment's own stream."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
