"""The settings of an ICRL run: :class:`ICRLConfig`, and :class:`PPOConfig` for every subsystem's trainer.

One frozen dataclass each, a docstring per field (CleanRL's style); ``hlm-train``
(:mod:`hlm_cli.train`) turns :class:`ICRLConfig` into flags and takes its defaults
from it. Both validate every field at once and report every problem together.
The run folder saves the settings as :meth:`ICRLConfig.to_dict` and reads them
back with :meth:`ICRLConfig.from_dict`. This module imports neither torch nor
Gymnasium.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any, Literal

from hlm.errors import ParameterError

if TYPE_CHECKING:  # verification.bounds imports scipy.stats
    from verification.bounds import BoundMethod

Estimator = Literal["exact", "rollouts"]
"""How a subsystem policy is estimated: exact values on the known MDP, or rollout counts."""
Observation = Literal["raw", "onehot", "multidiscrete", "view"]
"""An observation encoding of the gridworlds' states (x, y, dir)."""
OBSERVATIONS: tuple[str, ...] = ("raw", "onehot", "multidiscrete", "view")
"""Every :data:`Observation`, in order (the environments implement each)."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings for one subsystem; the defaults are the paper's (``docs/labyrinth.md``, "Training")."""

    learning_rate: float = 2.5e-4
    """Adam step size (constant)."""
    steps_per_update: int = 512
    """Transitions collected per PPO update, over all environments (the paper's n_steps with one
    environment); each of the ``n_envs`` environments runs ``steps_per_update // n_envs``."""
    batch_size: int = 64
    """Minibatch size."""
    n_epochs: int = 10
    """Passes over each update's transitions."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO's clipping parameter."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient norm clip."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    n_envs: int = 4
    """Environments in the ``DummyVecEnv`` (the paper's code used 1; 4 is faster here for the same
    transitions per update)."""
    observation: str = "raw"
    """Observation encoding of the gridworlds: ``raw`` (x, y, dir) as in the paper, ``onehot`` or
    ``multidiscrete`` (see :meth:`learning.envs.gridworld.GridLayout.observation_table`); other
    environments observe through their adapter and ignore it."""
    train_horizon: int | None = 1600
    """Steps per training episode; the paper trained with MiniGrid's 1,600-step limit and evaluates
    with the subsystem's horizon (100). None: the subsystem's horizon."""
    normalize_reward: bool = False
    """Scale the training rewards by a running estimate of the discounted return's standard deviation
    (Stable-Baselines3's ``VecNormalize``, rewards only; the policy's observations are left as they are).
    The continuous labyrinth's shaped reward (``docs/labyrinth.md``, "Continuous version") needs it."""
    normalize_observation: bool = False
    """Standardise the policy's observations by their running mean and variance during training
    (``VecNormalize``); every policy kept or saved carries the statistics of its time, frozen. The
    continuous labyrinth learns with it (``docs/labyrinth.md``) and hardly without."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy and of the value network (Stable-Baselines3's default)."""
    device: str = "cpu"
    """Torch device."""
    seed: int = 0
    """Seeds the networks, the action sampling, the entry draws and the slips."""

    def __post_init__(self) -> None:
        problems = []
        for name in ("steps_per_update", "batch_size", "n_epochs", "n_envs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                problems.append(f"{name} must be a positive integer, found {value!r}")
        if not problems and self.steps_per_update % self.n_envs:
            problems.append(f"steps_per_update ({self.steps_per_update}) must be a multiple of "
                            f"n_envs ({self.n_envs})")
        for name in ("learning_rate", "clip_range", "max_grad_norm"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                problems.append(f"{name} must be a positive number, found {value!r}")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 <= value <= 1):
                problems.append(f"{name} must be in [0, 1], found {value!r}")
        for name in ("vf_coef", "ent_coef"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                problems.append(f"{name} must be a number >= 0, found {value!r}")
        if self.observation not in OBSERVATIONS:
            problems.append(f"observation must be one of {', '.join(OBSERVATIONS)}, "
                            f"found {self.observation!r}")
        h = self.train_horizon
        if h is not None and (isinstance(h, bool) or not isinstance(h, int) or h < 1):
            problems.append(f"train_horizon must be a positive integer or None, found {h!r}")
        if not (isinstance(self.net_arch, tuple) and self.net_arch
                and all(isinstance(k, int) and not isinstance(k, bool) and k > 0 for k in self.net_arch)):
            problems.append(f"net_arch must be a non-empty tuple of positive integers, "
                            f"found {self.net_arch!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            problems.append(f"seed must be an integer >= 0, found {self.seed!r}")
        if problems:
            raise ParameterError("invalid PPOConfig:\n  " + "\n  ".join(problems))


PAPER_SETTINGS: Mapping[str, Any] = {
    "n_train": 50_000, "plateau_patience": None, "restart_patience": None, "plateau_restart": False,
    "confidence": None,
    "estimator": "rollouts", "keep_best": False, "composite_max_steps": 200}
"""The paper's settings where :class:`ICRLConfig`'s defaults differ (``hlm-train --paper``;
``docs/labyrinth.md``, "Training"): 50 k steps per iteration, caps only at N_max, no restarts, no
certificate, 300-rollout estimates, the last policy, composed rollouts of at most 200 steps."""
PAPER_PPO: Mapping[str, Any] = {"observation": "raw", "n_envs": 1}
"""The paper's PPO settings where this project's (``hlm-train``'s) differ: raw (x, y, dir)
observations, one environment per update."""


@dataclass(frozen=True)
class ICRLConfig:
    """Settings of an ICRL run (one dataclass; :mod:`hlm_cli.train` turns it into flags).

    The defaults are this project's, chosen on seeds that its reported benchmarks do not use
    (README, "hlm-train"); :data:`PAPER_SETTINGS` are the paper's where they differ.
    """

    threshold: float = 0.95
    """Required probability T of reaching the target."""
    n_train: int = 25_000
    """Training steps per iteration (the paper's N_train, which was 50,000; rounded up to whole PPO
    updates)."""
    n_max: int = 500_000
    """Training budget per subsystem (the paper's N_max); a subsystem that has spent it is capped."""
    n_rollouts: int = 300
    """Rollouts per entry state for a rollout estimate (and for a certificate's counts)."""
    composite_rollouts: int = 300
    """Meta-policy rollouts of the composed system per iteration."""
    estimator: Estimator = "exact"
    """``exact``: exact per-entry-state values on the environment's MDP; ``rollouts``: rollout counts."""
    confidence: float | None = 0.95
    """If set (the paper: not), also certify the task at this confidence; the run then stops when the
    certified bound (not the point prediction) meets T, and rollout-based lower bounds drive the
    synthesis. With exact estimates the certificate is exact (Theorem 1 at the exact values). With
    rollouts the confidence holds for the run as a whole: its repeated looks share the error budget
    (:func:`verification.certify.look_confidence`)."""
    end_to_end_confidence: float | None = None
    """If set, certify the composed system itself every iteration, from its measured rollouts from the
    initial state, at this confidence for all iterations together
    (:func:`learning.icrl.looks.end_to_end_certificate`).
    Default: ``confidence`` on models with region conditions (whose HLM certificate can only bound
    averaged successes; the run then stops on this certificate), else none."""
    end_to_end_threshold: float | None = None
    """If set, the run stops only once the end-to-end certificate also bounds the composed system's
    success by at least this (default: the end-to-end certificate is judged against ``threshold``)."""
    bound: BoundMethod = "clopper-pearson"
    """The certificate's one-sided bound (``clopper-pearson`` or ``hoeffding``)."""
    keep_best: bool = True
    """Use each subsystem's best-evaluated snapshot (its estimate and its policy), not the last one."""
    plateau_patience: int | None = 2
    """Cap a subsystem before N_max once its estimate has improved by at most ``plateau_tol`` over this
    many consecutive trainings, provided the task stays feasible under the caps (so a subsystem the
    task cannot do without trains on to N_max). Such a cap is provisional: before the run declares
    the task infeasible it lifts these caps where budget is left. None: cap only at N_max, as the
    paper does."""
    plateau_tol: float = 0.01
    """Improvement that counts as progress for ``plateau_patience``."""
    plateau_min: float = 0.5
    """A subsystem whose best value is below this has not learned (``restart_patience``)."""
    restart_patience: int | None = 4
    """Restart a subsystem's PPO from a fresh network (a new seed) once it has trained this many times
    since its last start without its best value reaching ``plateau_min``: PPO without an entropy bonus
    can collapse onto a policy that never reaches a far exit. The steps spent still count. None: never
    (the paper)."""
    plateau_restart: bool = True
    """Restart a subsystem's PPO from a fresh network (a new seed) when the run trains it although it
    has made no progress (``plateau_tol``) over its last ``plateau_patience`` trainings since its start:
    the task needs more from it and this network has stalled (PPO's outcome varies much more across
    seeds than with more steps; ``docs/labyrinth.md``, "Why PPO stalls"). Its best policy stays in use
    until the fresh network beats it; the steps spent still count. Needs ``plateau_patience``; False:
    keep training the stalled network (the paper)."""
    optimal_caps: bool = False
    """Cap every subsystem from the start at the best value any policy attains on the known MDP
    (white-box knowledge: :func:`learning.envs.gridworld.optimal_values`)."""
    deterministic: bool = True
    """Evaluate and run the policies' deterministic version (the mode); False: sample actions."""
    start_from_file: bool = False
    """Start from the model file's success figures (success_prob / rollouts, max_success_prob) instead
    of evaluating the untrained policies."""
    composite_max_steps: int | None = None
    """Step limit of a composed rollout in all (None: only each subsystem's horizon)."""
    max_total_steps: int | None = None
    """Stop (status ``budget``) once the subsystems together have trained this many steps."""
    progress_steps: int = 10_240
    """Training is run in chunks of about this many steps between progress reports."""
    seed: int = 0
    """Seeds everything: trainers, rollouts, composite measurements."""
    workers: int = 1
    """Subsystems trained per iteration (parallel ICRL, on Ray:
    :mod:`learning.distributed.ray_pool`): up to this many with the largest gaps the specification
    uses, each with its own seed. 1: Algorithm 1."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO settings of every subsystem (its ``seed`` is replaced by one derived from ``seed``)."""

    def __post_init__(self) -> None:
        problems = []
        if not 0.0 <= self.threshold <= 1.0:
            problems.append(f"threshold must be in [0, 1], found {self.threshold!r}")
        e = self.end_to_end_threshold
        if e is not None and not (isinstance(e, int | float) and 0.0 <= e <= 1.0):
            problems.append(f"end_to_end_threshold must be in [0, 1], found {e!r}")
        if e is not None and self.end_to_end_confidence is None and self.confidence is None:
            problems.append("end_to_end_threshold needs end_to_end_confidence (or confidence)")
        for name in ("n_train", "n_max", "n_rollouts", "composite_rollouts", "progress_steps", "workers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                problems.append(f"{name} must be a positive integer, found {v!r}")
        if self.estimator not in ("exact", "rollouts"):
            problems.append(f"estimator must be 'exact' or 'rollouts', found {self.estimator!r}")
        for name in ("confidence", "end_to_end_confidence"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int | float) and 0.0 < v < 1.0):
                problems.append(f"{name} must be in (0, 1), found {v!r}")
        if self.bound not in ("clopper-pearson", "hoeffding"):
            problems.append(f"bound must be 'clopper-pearson' or 'hoeffding', found {self.bound!r}")
        p = self.plateau_patience
        if p is not None and (isinstance(p, bool) or not isinstance(p, int) or p < 1):
            problems.append(f"plateau_patience must be a positive integer or None, found {p!r}")
        if not (isinstance(self.plateau_tol, int | float) and self.plateau_tol >= 0):
            problems.append(f"plateau_tol must be >= 0, found {self.plateau_tol!r}")
        r = self.restart_patience
        if r is not None and (isinstance(r, bool) or not isinstance(r, int) or r < 1):
            problems.append(f"restart_patience must be a positive integer or None, found {r!r}")
        if not (isinstance(self.plateau_min, int | float) and 0 <= self.plateau_min <= 1):
            problems.append(f"plateau_min must be in [0, 1], found {self.plateau_min!r}")
        for name in ("composite_max_steps", "max_total_steps"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                problems.append(f"{name} must be a positive integer or None, found {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            problems.append(f"seed must be an integer >= 0, found {self.seed!r}")
        if problems:
            raise ParameterError("invalid ICRLConfig:\n  " + "\n  ".join(problems))

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON-ready data."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ICRLConfig:
        """Settings from :meth:`to_dict`'s data (unknown keys are errors)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ParameterError(f"unknown ICRL settings: {', '.join(unknown)}")
        values = dict(data)
        ppo = dict(values.pop("ppo", {}))
        if "net_arch" in ppo:
            ppo["net_arch"] = tuple(ppo["net_arch"])
        return cls(**values, ppo=PPOConfig(**ppo))
