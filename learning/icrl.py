"""Iterative compositional RL (ICRL): Algorithm 1 of Neary et al. (ICAPS 2022, Sec. 5).

The loop, one *iteration* at a time:

1. synthesize subtask specifications p_c for the task threshold T
   (:func:`verification.synthesis.synthesize`): lower bounds are the current
   estimates (with ``confidence``, the certified lower bounds), upper bounds
   the caps of subsystems whose budget is spent; infeasible: stop and say so;
2. pick the subsystem with the largest gap p_c - est_c (the paper's rule,
   :meth:`~verification.synthesis.SynthesisResult.largest_gap`);
3. train it ``n_train`` more steps with PPO (:class:`learning.train.SB3PPOTrainer`);
4. re-estimate it: exact per-entry-state values on the environment's MDP
   (``estimator="exact"``, :func:`learning.estimate.exact_values`) or rollout
   counts (``"rollouts"``, :func:`learning.estimate.rollout_counts`), the
   minimum over entry states (Theorem 1); with ``keep_best`` the estimate is
   that of the best-evaluated snapshot so far, and that snapshot is the
   subsystem's policy;
5. cap it once it has trained ``n_max`` steps (or, with ``plateau_patience``,
   once its estimate has stopped improving and the task can do without
   more from it); the cap is its estimate; with ``restart_patience``, a
   subsystem that has not learned restarts from a fresh network;
6. re-plan the meta-policy on the estimates
   (:func:`verification.reachability.max_reach_graph`) and predict the task's
   success probability;
7. measure the composed system: meta-policy rollouts from the initial state,
   each subsystem run until its exit set, lava or its horizon
   (:func:`composite_rollouts`); with ``confidence``, certify the task
   (:func:`verification.certify.certify`);
8. stop when the prediction meets T (with ``confidence``: when the certified
   bound does; with rollouts, the run certifies with fresh counts only when
   its bounds meet T, and look k spends alpha / (k (k + 1)) of the error,
   so the certificate it stops on holds at the stated confidence however
   many looks it took), else go on.

Every iteration appends a record to ``log.jsonl`` in the run folder and
writes a checkpoint: ``state.json`` (settings, per-subsystem state, every
record), each trainer's Stable-Baselines3 zip and each evaluated policy as a
table (``.npz``). Files are written under new names and ``state.json`` is
replaced atomically last, so a run killed at any moment resumes
(:meth:`ICRLRun.resume`) from its last completed iteration. Randomness is
derived from ``(seed, iteration, purpose)`` and every trainer is reloaded
from its zip before it trains, so a resumed run repeats the iterations an
uninterrupted run would have done, record for record (wall times aside).

Environments are :class:`~learning.worlds.World` adapters
(:mod:`learning.worlds`: the 20 x 20 labyrinth, gridworlds of any layout or
map file); estimates and the composed system's measurement are in
:mod:`learning.evaluation`.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from hlm.build import build_hlm
from hlm.errors import HLMError, ParameterError
from hlm.io import load_model
from hlm.model import RolloutCounts
from learning.envs.gridworld import optimal_values
from learning.estimate import TabularPolicy
from learning.evaluation import CompositeCounts, Estimator, Evaluation, composite_rollouts, evaluate
from learning.train import PPOConfig, SB3PPOTrainer
from learning.worlds import (
    WORLDS,
    World,
    check_world,
    get_world,
    labyrinth_world,
    layout_world,
    map_world,
    model_subsystems,
    without_success_figures,
)
from verification.certify import Certificate, certify, look_confidence
from verification.reachability import max_reach_graph, policy_value
from verification.rounding import lower_sig
from verification.synthesis import SynthesisProblem, synthesize

__all__ = [  # the worlds and evaluations live in learning.worlds and learning.evaluation
    "WORLDS", "CompositeCounts", "Estimator", "Evaluation", "ICRLConfig", "ICRLRun", "Reporter",
    "RunError", "Status", "SubsystemState", "World", "check_world", "composite_rollouts",
    "derive_seed", "evaluate", "get_world", "labyrinth_world", "layout_world", "map_world",
    "model_subsystems", "read_log", "without_success_figures",
]

Status = Literal["running", "met", "infeasible", "budget", "stopped"]
STATE_FILE = "state.json"
LOG_FILE = "log.jsonl"
MODEL_FILE = "model.yaml"
MAP_FILE = "map.txt"
FORMAT_VERSION = 1


class RunError(HLMError):
    """Raised when a run folder cannot be started or resumed (missing, foreign or corrupt)."""


# ---------------------------------------------------------------------------
# Settings and records
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ICRLConfig:
    """Settings of an ICRL run (one dataclass; :mod:`hlm_cli.train` turns it into flags)."""

    threshold: float = 0.95
    """Required probability T of reaching the target."""
    n_train: int = 50_000
    """Training steps per iteration (the paper's N_train; rounded up to whole PPO updates)."""
    n_max: int = 500_000
    """Training budget per subsystem (the paper's N_max); a subsystem that has spent it is capped."""
    n_rollouts: int = 300
    """Rollouts per entry state for a rollout estimate (and for a certificate's counts)."""
    composite_rollouts: int = 300
    """Meta-policy rollouts of the composed system per iteration."""
    estimator: Estimator = "exact"
    """``exact``: exact per-entry-state values on the environment's MDP; ``rollouts``: rollout counts."""
    confidence: float | None = None
    """If set, also certify the task at this confidence; the run then stops when the certified bound
    (not the point prediction) meets T, and rollout-based lower bounds drive the synthesis. With
    rollouts the confidence holds for the run as a whole: its repeated looks share the error budget
    (:func:`verification.certify.look_confidence`)."""
    bound: str = "clopper-pearson"
    """The certificate's one-sided bound (``clopper-pearson`` or ``hoeffding``)."""
    keep_best: bool = True
    """Use each subsystem's best-evaluated snapshot (its estimate and its policy), not the last one."""
    plateau_patience: int | None = None
    """Cap a subsystem before N_max once its estimate has improved by at most ``plateau_tol`` over this
    many consecutive trainings, provided the task stays feasible under the caps (so a subsystem the
    task cannot do without trains on to N_max). None: cap only at N_max, as the paper does."""
    plateau_tol: float = 0.01
    """Improvement that counts as progress for ``plateau_patience``."""
    plateau_min: float = 0.5
    """A subsystem whose best value is below this has not learned (``restart_patience``)."""
    restart_patience: int | None = None
    """Restart a subsystem's PPO from a fresh network (a new seed) once it has trained this many times
    since its last start without its best value reaching ``plateau_min``: PPO without an entropy bonus
    can collapse onto a policy that never reaches a far exit. The steps spent still count. None: never."""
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
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO settings of every subsystem (its ``seed`` is replaced by one derived from ``seed``)."""

    def __post_init__(self) -> None:
        problems = []
        if not 0.0 <= self.threshold <= 1.0:
            problems.append(f"threshold must be in [0, 1], found {self.threshold!r}")
        for name in ("n_train", "n_max", "n_rollouts", "composite_rollouts", "progress_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                problems.append(f"{name} must be a positive integer, found {v!r}")
        if self.estimator not in ("exact", "rollouts"):
            problems.append(f"estimator must be 'exact' or 'rollouts', found {self.estimator!r}")
        if self.confidence is not None and not 0.0 < self.confidence < 1.0:
            problems.append(f"confidence must be in (0, 1), found {self.confidence!r}")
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


def derive_seed(seed: int, *keys: int) -> int:
    """A 31-bit seed for one purpose, from the run's seed and integer keys (iteration, subsystem, ...)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0] >> 1)


_TRAIN, _EVAL, _COMPOSITE, _CERT, _INIT, _LOOK = 1, 2, 3, 4, 5, 6
"""Purposes of :func:`derive_seed`."""


@dataclass
class SubsystemState:
    """What the run keeps per subsystem (mutable; saved in ``state.json``).

    Attributes:
        name: The subsystem.
        steps: Training steps spent on it.
        estimate: Its current estimate (of the policy in use): what the run
            measured, or the model file's guess with ``start_from_file`` until
            the run has measured something better.
        measured: The value the run itself measured for the policy in use (exact
            or a rollout rate); certificates use only such values.
        entry_values: Per entry state, the estimate's value there.
        counts: Rollout counts behind the estimate (rollout estimator).
        best: The best value evaluated so far.
        history: The value evaluated after each training (for plateau capping).
        cap: Its cap, once capped (its budget is spent or it stopped improving).
        cap_reason: ``n_max``, ``plateau``, ``optimal`` or ``file``.
        optimum: The best value any policy attains (white-box), if computed.
        restarts: How often its trainer was restarted from a fresh network.
        since_start: Trainings since its trainer was (re)started.
        trainer_file: Its trainer's zip, relative to the run folder.
        policy_file: The table of the policy in use (``.npz``), relative to the run folder.
    """

    name: str
    steps: int = 0
    estimate: float = 0.0
    measured: float | None = None
    entry_values: list[tuple[Any, float]] = field(default_factory=list)
    counts: list[tuple[int, int]] = field(default_factory=list)
    best: float | None = None
    history: list[float] = field(default_factory=list)
    cap: float | None = None
    cap_reason: str | None = None
    optimum: float | None = None
    restarts: int = 0
    since_start: int = 0
    trainer_file: str = ""
    policy_file: str = ""


def _jsonable(x: Any) -> Any:
    """Tuples become lists, numpy scalars Python scalars (for JSON)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _tupled(x: Any) -> Any:
    if isinstance(x, list):
        return tuple(_tupled(v) for v in x)
    return x


def _cert_fields(cert: Certificate) -> dict[str, Any]:
    """A certificate's value, meta-policy, route and per-subsystem lower bounds, for a record."""
    return {"value": cert.value, "route": list(cert.route), "policy": list(cert.policy),
            "lower": {b.name: b.lower for b in cert.subsystems}}


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class Reporter(Protocol):
    """Receives progress from :meth:`ICRLRun.run` (the CLI's live display)."""

    def training(self, iteration: int, name: str, done: int, target: int) -> None:
        """``done`` of ``target`` steps of this iteration's training of ``name`` are finished."""

    def iteration(self, record: Mapping[str, Any]) -> None:
        """An iteration (or the initial evaluation, iteration 0) has been recorded."""


# ---------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------


class ICRLRun:
    """One ICRL run in a run folder: start it, run iterations, resume it after a kill.

    Use :meth:`start` or :meth:`resume`, then :meth:`run`.

    Attributes:
        out: The run folder.
        model_path: The model file.
        world: The environment.
        config: The settings.
        hlm: The HLM (without the file's success figures unless ``start_from_file``).
        subsystems: Each subsystem's entry and exit states and horizon.
        state: Per-subsystem state, by name.
        records: Every iteration's record so far (iteration 0 is the initial evaluation).
        status: ``running``, ``met``, ``infeasible``, ``budget`` or ``stopped``.
    """

    def __init__(self, out: Path, model_path: str, world: World, config: ICRLConfig) -> None:
        self.out = Path(out)
        self.model_path = str(model_path)
        self.world = world
        self.config = config
        spec = load_model(self.model_path)
        self.file_spec = spec
        self.hlm = build_hlm(without_success_figures(spec))
        self.subsystems = model_subsystems(spec)
        check_world(world, self.subsystems)
        self.state: dict[str, SubsystemState] = {s.name: SubsystemState(s.name) for s in self.subsystems}
        self.policies: dict[str, TabularPolicy] = {}
        self.records: list[dict[str, Any]] = []
        self.status: Status = "running"
        self.lower: dict[str, float] = {}
        self.elapsed = 0.0

    # -- construction ----------------------------------------------------------------------

    @classmethod
    def start(cls, out: str | Path, model_path: str, world: World, config: ICRLConfig,
              reporter: Reporter | None = None) -> ICRLRun:
        """Create the run folder, the untrained trainers and the initial evaluation (iteration 0).

        Raises:
            RunError: The folder already holds a run (resume it, or choose another).
        """
        out = Path(out)
        if (out / STATE_FILE).exists():
            raise RunError(f"{out} already holds a run; resume it with --resume or choose another --out")
        # a bad model file, or one that does not fit the world, fails before anything is written
        check_world(world, model_subsystems(load_model(model_path)))
        for sub in ("trainers", "policies"):
            (out / sub).mkdir(parents=True, exist_ok=True)
        copy = out / MODEL_FILE  # the run keeps its own copy: a resume does not depend on the original
        shutil.copyfile(model_path, copy)
        if world.map_text is not None:
            _write_atomic(out / MAP_FILE, world.map_text)
        run = cls(out, str(copy), world, config)
        t0 = time.perf_counter()
        run._initialise()
        run._commit(run._record(0, None, None, {}, t0))
        if reporter is not None:
            reporter.iteration(run.records[-1])
        return run

    @classmethod
    def resume(cls, out: str | Path, *, world: World | None = None,
               max_total_steps: int | None = None) -> ICRLRun:
        """Reopen a run from its last checkpoint; its log is cut back to the checkpoint's records.

        Args:
            out: The run folder.
            world: The environment (default: the one named in the checkpoint).
            max_total_steps: Replaces the saved step budget (the only setting a resume may change).

        Raises:
            RunError: No checkpoint, or one this version cannot read.
        """
        out = Path(out)
        path = out / STATE_FILE
        if not path.exists():
            raise RunError(f"{out}: no checkpoint ({STATE_FILE}) to resume; start the run without --resume")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise RunError(f"{path}: unreadable checkpoint ({exc})") from None
        if data.get("format") != FORMAT_VERSION:
            raise RunError(f"{path}: checkpoint format {data.get('format')!r}, expected {FORMAT_VERSION}")
        config = ICRLConfig.from_dict(data["config"])
        if max_total_steps is not None:
            config = replace(config, max_total_steps=max_total_steps)
        if world is None and data.get("map") is not None:
            world = map_world(out / data["map"], load_model(str(out / MODEL_FILE)).initial)
            world = replace(world, name=data["world"])
        run = cls(out, str(out / MODEL_FILE), world or get_world(data["world"]), config)
        for name, s in data["subsystems"].items():
            if "measured" not in s:  # checkpoints before the field: the estimate is what was measured,
                # except where it came from the model file
                s = {**s, "measured": None if config.start_from_file else s["estimate"]}
            st = SubsystemState(**{**s, "entry_values": [(_tupled(x), v) for x, v in s["entry_values"]],
                                   "counts": [tuple(c) for c in s["counts"]]})
            run.state[name] = st
            run.policies[name] = run._load_policy(out / st.policy_file)
        run.records = data["records"]
        run.status = data["status"]
        if run.status == "stopped" or (run.status == "budget" and max_total_steps is not None):
            run.status = "running"
        run.lower = dict(data["lower"])
        run.elapsed = float(data["elapsed"])
        _write_atomic(out / LOG_FILE, "".join(json.dumps(r) + "\n" for r in run.records))
        return run

    # -- files -----------------------------------------------------------------------------

    def _trainer(self, name: str) -> SB3PPOTrainer:
        obs = self.config.ppo.observation
        sub = self.subsystems[self.hlm.index[name]]
        factory = lambda: self.world.make_env(obs)  # noqa: E731
        st = self.state[name]
        if st.trainer_file:
            return SB3PPOTrainer.load(self.out / st.trainer_file, env_factory=factory,
                                      observe=self.world.observer(obs))
        keys = (self.hlm.index[name],) + ((st.restarts,) if st.restarts else ())
        ppo = replace(self.config.ppo, seed=derive_seed(self.config.seed, _INIT, *keys))
        return SB3PPOTrainer(sub, ppo, env_factory=factory, observe=self.world.observer(obs))

    def _save_trainer(self, name: str, trainer: SB3PPOTrainer, iteration: int) -> str:
        rel = f"trainers/{name}.{iteration:04d}.zip"
        tmp = self.out / f"trainers/{name}.{iteration:04d}.tmp.zip"
        trainer.save(tmp)
        os.replace(tmp, self.out / rel)
        return rel

    def _save_policy(self, name: str, policy: TabularPolicy, iteration: int) -> str:
        rel = f"policies/{name}.{iteration:04d}.npz"
        tmp = self.out / f"policies/{name}.{iteration:04d}.tmp.npz"
        np.savez(tmp, probs=policy.probs, modes=np.asarray(policy.modes))
        os.replace(tmp, self.out / rel)
        return rel

    def _load_policy(self, path: Path) -> TabularPolicy:
        try:
            with np.load(path) as f:
                return TabularPolicy(self.world.live_states, f["probs"], f["modes"])
        except (OSError, KeyError, ValueError) as exc:
            raise RunError(f"{path}: unreadable policy table ({exc})") from None

    def _commit(self, record: dict[str, Any]) -> None:
        """Write the checkpoint (state last, atomically), append the record, delete stale files."""
        self.records.append(record)
        data = {
            "format": FORMAT_VERSION, "model": MODEL_FILE, "world": self.world.name,
            "map": None if self.world.map_text is None else MAP_FILE,
            "config": self.config.to_dict(), "status": self.status, "elapsed": self.elapsed,
            "lower": self.lower, "records": self.records,
            "subsystems": {n: _jsonable(asdict(s)) for n, s in self.state.items()},
        }
        _write_atomic(self.out / STATE_FILE, json.dumps(data))
        with open(self.out / LOG_FILE, "a", encoding="utf-8") as f:
            f.write(json.dumps(record) + "\n")
        keep = {s.trainer_file for s in self.state.values()} | {s.policy_file for s in self.state.values()}
        for sub in ("trainers", "policies"):
            for p in (self.out / sub).iterdir():
                if f"{sub}/{p.name}" not in keep:
                    p.unlink()

    # -- the algorithm ---------------------------------------------------------------------

    def _initialise(self) -> None:
        cfg = self.config
        file_subs = {s.name: s for s in self.file_spec.subsystems}
        for c, sub in enumerate(self.subsystems):
            st = self.state[sub.name]
            trainer = self._trainer(sub.name)
            policy = TabularPolicy.of(trainer.policy, self.world.live_states)
            ev = evaluate(self.world, policy, sub, cfg.estimator, cfg.n_rollouts,
                          derive_seed(cfg.seed, _EVAL, 0, c), cfg.deterministic)
            self._set_estimate(st, ev)
            st.best = ev.value
            st.trainer_file = self._save_trainer(sub.name, trainer, 0)
            st.policy_file = self._save_policy(sub.name, policy, 0)
            self.policies[sub.name] = policy
            if cfg.optimal_caps:
                opt = optimal_values(self.world.table, [self.world.state_index(x) for x in sub.exit_states],
                                     sub.horizon, self.world.slip_prob)
                st.optimum = float(min(opt[self.world.state_index(x)] for x in sub.entry_states))
                st.cap, st.cap_reason = st.optimum, "optimal"
            if cfg.start_from_file:
                fs = file_subs[sub.name]
                if fs.estimate is not None:
                    st.estimate = float(fs.estimate)
                if fs.max_success_prob is not None:
                    st.cap, st.cap_reason = float(fs.max_success_prob), "file"

    @staticmethod
    def _set_estimate(st: SubsystemState, ev: Evaluation) -> None:
        st.estimate = ev.value
        st.measured = ev.value
        st.entry_values = [(x, v) for x, v in ev.entry_values]
        st.counts = [(k.successes, k.trials) for k in ev.counts]

    def _estimates(self) -> dict[str, float]:
        return {n: s.estimate for n, s in self.state.items()}

    def _caps(self) -> dict[str, float]:
        return {n: s.cap for n, s in self.state.items() if s.cap is not None}

    def _update_lower(self, iteration: int) -> dict[str, Any] | None:
        """Synthesis lower bounds for the next iteration; the certificate if ``confidence`` is set.

        With exact values the certificate is Theorem 1 at those values: no
        statistics, so checking it every iteration costs no confidence. With
        rollouts every iteration draws fresh counts and bounds each subsystem
        at the confidence of the run's next *look*
        (:func:`verification.certify.look_confidence`: look k gets
        alpha / (k (k + 1))); these bounds drive the synthesis. Only when they
        meet T does the run look: it draws fresh counts again, certifies at that
        level, and stops if the certificate holds. However many looks a run
        makes, the one it stops on is false with probability <= alpha.
        """
        cfg = self.config
        est = self._estimates()
        self.lower = {n: v if (cap := self.state[n].cap) is None else min(v, cap) for n, v in est.items()}
        if cfg.confidence is None:
            return None
        if cfg.estimator == "exact":
            # Theorem 1 at the exact values the run measured for the policies in use; never the
            # model file's guesses (start_from_file), which no policy was measured to attain.
            measured = {n: 0.0 if s.measured is None else s.measured for n, s in self.state.items()}
            cert = certify(self.hlm, {}, cfg.confidence, cfg.bound, exact=measured)  # type: ignore[arg-type]
            return {**_cert_fields(cert), "confidence": cert.confidence, "statement": cert.statement,
                    "holds": cert.holds(cfg.threshold), "look": None, "kind": "exact"}
        look = 1 + sum(1 for r in self.records if (r.get("certificate") or {}).get("look"))
        level = look_confidence(cfg.confidence, look)
        guide = certify(self.hlm, self._fresh_counts(_CERT, iteration), level, cfg.bound)  # type: ignore[arg-type]
        record: dict[str, Any] = {
            **_cert_fields(guide), "confidence": cfg.confidence, "holds": False,
            "statement": f"not certified: bounds at the next look's level {level:.6g} give "
                         f"P(task) >= {lower_sig(guide.value)} < {cfg.threshold:g}",
            "look": None, "kind": "rollouts"}
        used = guide
        if guide.holds(cfg.threshold):
            cert = certify(self.hlm, self._fresh_counts(_LOOK, iteration), level, cfg.bound)  # type: ignore[arg-type]
            holds = cert.holds(cfg.threshold)
            record.update({
                **_cert_fields(cert), "holds": holds,
                "look": {"index": look, "confidence": level, "guide_value": guide.value},
                "statement": (f"P(task) >= {lower_sig(cert.value)} with confidence >= "
                              f"{cfg.confidence:.6g} (look {look} of the run, at {level:.6g})" if holds else
                              f"not certified: look {look} at {level:.6g} gave P(task) >= "
                              f"{lower_sig(cert.value)} < {cfg.threshold:g}")})
            used = cert
        for b in used.subsystems:
            cap = self.state[b.name].cap
            self.lower[b.name] = cap if cap is not None else min(b.lower, est[b.name])
        return record

    def _fresh_counts(self, purpose: int, iteration: int) -> dict[str, tuple[RolloutCounts, ...]]:
        """New rollout counts of every subsystem's current policy (not those its estimate selected)."""
        cfg = self.config
        counts = {}
        for c, sub in enumerate(self.subsystems):
            ev = evaluate(self.world, self.policies[sub.name], sub, "rollouts", cfg.n_rollouts,
                          derive_seed(cfg.seed, purpose, iteration, c), cfg.deterministic)
            counts[sub.name] = tuple(ev.counts)
        return counts

    def total_steps(self) -> int:
        """Training steps of all subsystems together."""
        return sum(s.steps for s in self.state.values())

    def _record(self, iteration: int, trained: str | None, synthesis: Any, timings: dict[str, float],
                t0: float) -> dict[str, Any]:
        cfg = self.config
        cert = self._update_lower(iteration)
        plan = max_reach_graph(self.hlm, self._estimates())
        # The composed system measured (and its prediction) is the certified meta-policy when a
        # certificate is asked for and has a route; else the plan at the estimates, or the
        # specification's route while the estimates reach nothing.
        meta: tuple[int | None, ...]
        if cert is not None and cert["route"]:
            meta, which = tuple(cert["policy"]), "certificate"
            predicted = policy_value(self.hlm, meta, self._estimates())
        elif plan.route or synthesis is None or synthesis.spec is None:
            meta, which, predicted = plan.policy, "estimates", plan.value
        else:
            meta, which, predicted = synthesis.policy, "specification", plan.value
        t1 = time.perf_counter()
        comp = composite_rollouts(self.world, self.hlm, meta, self.policies, cfg.composite_rollouts,
                                  derive_seed(cfg.seed, _COMPOSITE, iteration),
                                  deterministic=cfg.deterministic, max_steps=cfg.composite_max_steps)
        timings = {**timings, "composite": time.perf_counter() - t1}
        lo, hi = comp.interval(0.99)
        met = cert["holds"] if cert is not None else plan.meets(cfg.threshold)
        if met:
            self.status = "met"
        elif cfg.max_total_steps is not None and self.total_steps() >= cfg.max_total_steps:
            self.status = "budget"
        spec = None
        if synthesis is not None and synthesis.spec is not None:
            spec = {n: float(v) for n, v in zip(self.hlm.subsystems, synthesis.spec.tolist(), strict=True)}
        self.elapsed += time.perf_counter() - t0
        record: dict[str, Any] = _jsonable({
            "iteration": iteration, "total_steps": self.total_steps(), "trained": trained,
            "steps": {n: s.steps for n, s in self.state.items()},
            "estimates": self._estimates(),
            "entry_values": {n: [[x, v] for x, v in s.entry_values] for n, s in self.state.items()},
            "counts": {n: s.counts for n, s in self.state.items() if s.counts},
            "caps": {n: {"cap": s.cap, "reason": s.cap_reason} for n, s in self.state.items()
                     if s.cap is not None},
            "lower": self.lower,
            "synthesis": None if synthesis is None else {
                "status": synthesis.status, "spec": spec, "route": list(synthesis.route),
                "predicted_at_spec": synthesis.predicted},
            "route": list(comp.route), "predicted": predicted, "measured_policy": which,
            "plan": {"route": list(plan.route), "predicted": plan.value},
            "measured": {"successes": comp.successes, "trials": comp.trials, "rate": comp.rate,
                         "ci99": [lo, hi], "steps": comp.steps, "max_steps": cfg.composite_max_steps,
                         "route_horizon": sum(self.subsystems[self.hlm.index[n]].horizon
                                              for n in comp.route)},
            "certificate": cert, "status": self.status, "timings": timings,
            "wall_time": self.elapsed,
        })
        return record

    def iterate(self, reporter: Reporter | None = None) -> dict[str, Any]:
        """Run one iteration and checkpoint it; returns its record.

        Raises:
            RunError: The run has already ended.
        """
        if self.status != "running":
            raise RunError(f"the run has ended (status {self.status}); nothing to do")
        cfg = self.config
        t0 = time.perf_counter()
        iteration = len(self.records)
        problem = SynthesisProblem.from_model(self.hlm, cfg.threshold, estimates=self.lower,
                                              caps=self._caps())
        synthesis = synthesize(self.hlm, cfg.threshold, problem=problem)
        timings = {"synthesis": time.perf_counter() - t0}
        if synthesis.status == "infeasible":
            self.status = "infeasible"
            record = self._record(iteration, None, synthesis, timings, t0)
            record["message"] = synthesis.describe()
            self._commit(record)
            return record
        pick = synthesis.largest_gap()
        if pick is None:  # the lower bounds already meet T: nothing to train
            record = self._record(iteration, None, synthesis, timings, t0)
            if cfg.confidence is None or record["certificate"]["holds"]:
                self.status = "met"
            else:  # only the caps (spent budgets) lift the lower bounds to T; no training can help
                lower = record["certificate"]["lower"]
                capped = [n for n, s in self.state.items() if s.cap is not None and lower[n] < s.cap]
                self.status = "infeasible"
                which = "; ".join(f"{n}: certified >= {lower[n]:.4g}, cap {self.state[n].cap:.4g}"
                                  for n in capped)
                record["message"] = (
                    f"the bounds meet {cfg.threshold:g} only with capped subsystems at their caps "
                    f"({which}), "
                    "and their budgets are spent; "
                    f"{record['certificate']['statement']}; more rollouts per entry state "
                    "(--rollouts) would tighten their bounds")
            record["status"] = self.status
            self._commit(record)
            return record
        name = pick[0]
        c = self.hlm.index[name]
        st = self.state[name]
        t1 = time.perf_counter()
        restarted = (cfg.restart_patience is not None and st.since_start >= cfg.restart_patience
                     and (st.best or 0.0) < cfg.plateau_min)
        if restarted:
            st.restarts += 1
            st.since_start = 0
            st.trainer_file = ""  # the old zip is deleted at the next checkpoint
        trainer = self._trainer(name)
        trainer.model.set_random_seed(derive_seed(cfg.seed, _TRAIN, iteration))
        unit = trainer.config.steps_per_update
        updates = math.ceil(min(cfg.n_train, cfg.n_max - st.steps) / unit)
        chunk = max(1, cfg.progress_steps // unit)
        start_steps = trainer.steps_done
        done_updates = 0
        if reporter is not None:
            reporter.training(iteration, name, 0, updates * unit)
        while done_updates < updates:
            k = min(chunk, updates - done_updates)
            trainer.train(k * unit)
            done_updates += k
            if reporter is not None:
                reporter.training(iteration, name, done_updates * unit, updates * unit)
        st.steps += trainer.steps_done - start_steps
        st.since_start += 1
        timings["train"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        policy = TabularPolicy.of(trainer.policy, self.world.live_states)
        ev = evaluate(self.world, policy, self.subsystems[c], cfg.estimator, cfg.n_rollouts,
                      derive_seed(cfg.seed, _EVAL, iteration, c), cfg.deterministic)
        st.history.append(ev.value)
        improved = st.best is None or ev.value > st.best
        if not cfg.keep_best or improved:
            self._set_estimate(st, ev)
            self.policies[name] = policy
            st.policy_file = self._save_policy(name, policy, iteration)
        st.best = ev.value if st.best is None else max(st.best, ev.value)
        st.trainer_file = self._save_trainer(name, trainer, iteration)
        if st.cap_reason not in ("n_max", "plateau"):  # white-box and file caps give way to these
            if st.steps >= cfg.n_max:
                st.cap, st.cap_reason = st.estimate, "n_max"
            elif self._plateaued(st) and self._feasible_with_cap(name, st.estimate):
                st.cap, st.cap_reason = st.estimate, "plateau"
        timings["evaluate"] = time.perf_counter() - t2
        record = self._record(iteration, name, synthesis, timings, t0)
        record["restarted"] = restarted
        self._commit(record)
        return record

    def _plateaued(self, st: SubsystemState) -> bool:
        """Whether the last ``plateau_patience`` trainings raised the value by at most ``plateau_tol``."""
        p = self.config.plateau_patience
        if p is None or len(st.history) <= p:
            return False
        return max(st.history[-p:]) <= max(st.history[:-p]) + self.config.plateau_tol

    def _feasible_with_cap(self, name: str, cap: float) -> bool:
        """Whether some meta-policy could meet T with ``name`` capped at ``cap`` (others: cap or 1)."""
        upper = {n: 1.0 if s.cap is None else s.cap for n, s in self.state.items()}
        upper[name] = cap
        return max_reach_graph(self.hlm, upper).meets(self.config.threshold)

    def run(self, reporter: Reporter | None = None, max_iterations: int | None = None) -> Status:
        """Iterate until the run ends, or for at most ``max_iterations`` more (then status ``stopped``)."""
        k = 0
        while self.status == "running":
            if max_iterations is not None and k >= max_iterations:
                self.status = "stopped"
                break
            record = self.iterate(reporter)
            k += 1
            if reporter is not None:
                reporter.iteration(record)
        return self.status


def read_log(out: str | Path) -> list[dict[str, Any]]:
    """The records of a run folder's ``log.jsonl`` (a torn last line is ignored).

    Raises:
        RunError: No log.
    """
    path = Path(out) / LOG_FILE
    if not path.exists():
        raise RunError(f"{out}: no {LOG_FILE}; is this a run folder?")
    records = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return records
