"""Iterative compositional RL (ICRL): Algorithm 1 of Neary et al. (ICAPS 2022, Sec. 5).

The loop, one *iteration* at a time:

1. synthesize subtask specifications p_c for the task threshold T
   (:func:`verification.synthesis.synthesize`): lower bounds are the current
   estimates (with ``confidence``, the certified lower bounds), upper bounds
   the caps of subsystems whose budget is spent; infeasible: stop and say so;
2. pick the subsystem with the largest gap p_c - est_c (the paper's rule,
   :meth:`~verification.synthesis.SynthesisResult.largest_gaps`); with N
   workers, up to N with the largest positive gaps, and where fewer than N
   gaps are positive, route subsystems that can still improve fill the idle
   workers (:meth:`~verification.synthesis.SynthesisResult.training_picks`);
3. train it ``n_train`` more steps with PPO (:class:`learning.training.train.SB3PPOTrainer`);
4. re-estimate it: exact per-entry-state values on the environment's MDP
   (``estimator="exact"``, :func:`learning.estimation.estimate.exact_values`) or rollout
   counts (``"rollouts"``, :func:`learning.estimation.estimate.rollout_counts`), the
   minimum over entry states (Theorem 1); with ``keep_best`` the estimate is
   that of the best-evaluated snapshot so far, and that snapshot is the
   subsystem's policy;
5. cap it once it has trained ``n_max`` steps (or, with ``plateau_patience``,
   once its estimate has stopped improving and the task can do without
   more from it; such caps are lifted again, budget permitting, once the
   caps together make the task infeasible, and a lifted subsystem is not
   capped for a plateau again); the cap is its estimate; with
   ``restart_patience``, a subsystem that has not learned restarts from a
   fresh network, and with ``plateau_restart`` so does one that the run
   trains although it has stalled; an infeasible end says which caps bind
   and what each capped subsystem would need (:mod:`learning.icrl.advice`);
6. re-plan the meta-policy on the estimates
   (:func:`verification.reachability.max_reach_graph`) and predict the task's
   success probability;
7. measure the composed system: meta-policy rollouts from the initial state,
   each subsystem run until its exit set, lava or its horizon
   (:func:`learning.estimation.evaluation.composite_rollouts`); with ``confidence``,
   certify the task (:mod:`learning.icrl.looks`: exact values every iteration;
   with rollouts, a look only when the guiding bounds meet T, look k at
   alpha / (k (k + 1)) of the error);
8. stop when the prediction meets T (with ``confidence``: when the
   certificate does), else go on.

Every iteration ends in a typed record (:class:`learning.runs.records.IterationRecord`)
committed to the run folder (:class:`learning.runs.run_folder.RunFolder`): the
checkpoint ``state.json`` (settings, per-subsystem progress
:class:`learning.runs.progress.SubsystemProgress`, the look counter, every
record), one line of ``log.jsonl``, each trainer's Stable-Baselines3 zip and
each policy in use as a table. A run killed at any moment resumes
(:meth:`ICRLRun.resume`) from its last committed iteration. Randomness is
derived from ``(seed, iteration, purpose)`` (:func:`derive_seed`) and every
trainer is reloaded from its zip before it trains, so a resumed run repeats
the iterations an uninterrupted run would have done, record for record (wall
times aside). Settings are :class:`learning.core.config.ICRLConfig`; environments
:class:`learning.adapters.worlds.World` adapters.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hlm.io import dump_model, load_model
from hlm.library import Library
from hlm.model import Model, RolloutCounts
from learning.adapters.user_env import spec_file, spec_to_load
from learning.adapters.worlds import (
    POINT_MAZE,
    WORLDS,
    World,
    check_world,
    get_world,
    map_world,
    without_success_figures,
)
from learning.core.adapter import EnvAdapter
from learning.core.config import ICRLConfig
from learning.core.planning import Decomposition, Planner, PlannerError, planner_for
from learning.core.tasks import subsystem_tasks
from learning.envs.gridworld import optimal_values
from learning.estimation.estimate import TabularPolicy
from learning.estimation.evaluation import CompositeCounts, Evaluation, composite_rollouts, evaluate
from learning.estimation.rollouts import Policy
from learning.icrl.advice import OPTIMUM_TOL, Cap, infeasible_advice
from learning.icrl.library import (
    ReuseSource,
    environment_identity,
    environment_mismatch,
    figures_fit,
    library_text,
    reuse_sources,
    run_library,
    same_environment,
)
from learning.icrl.looks import Looks, end_to_end_certificate, exact_certificate, rollout_certificate
from learning.icrl.report import summary_lines
from learning.runs.progress import SubsystemProgress
from learning.runs.records import (
    CapRecord,
    CertificateRecord,
    CheckRecord,
    EndToEndRecord,
    IterationRecord,
    MeasuredPolicy,
    MeasuredRollouts,
    PlanRecord,
    ReusedRecord,
    Status,
    SynthesisRecord,
)
from learning.runs.run_folder import Checkpoint, RunError, RunFolder
from learning.training.jobs import TrainJob, TrainOutcome, freeze, make_trainer, policy_bytes, run_job
from learning.training.train import PolicySnapshot, SB3PPOTrainer
from verification.rounding import lower_sig, upper_sig
from verification.whitebox import optimal_subsystem_value

if TYPE_CHECKING:  # Ray is imported only by a run with workers
    from learning.distributed.ray_pool import RayPool

__all__ = [  # ICRLConfig, RunError and get_world live in learning.core.config, .run_folder and .worlds
    "ICRLConfig", "ICRLRun", "Reporter", "RunError", "derive_seed", "get_world"]


def derive_seed(seed: int, *keys: int) -> int:
    """A 31-bit seed for one purpose, from the run's seed and integer keys (iteration, subsystem, ...)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0] >> 1)


_TRAIN, _EVAL, _COMPOSITE, _CERT, _INIT, _LOOK, _EXPORT = 1, 2, 3, 4, 5, 6, 7
"""Purposes of :func:`derive_seed`."""


class Reporter(Protocol):
    """Receives progress from :meth:`ICRLRun.run` (the CLI's live display)."""

    def training(self, iteration: int, name: str, done: int, target: int) -> None:
        """``done`` of ``target`` steps of this iteration's training of ``name`` are finished."""

    def iteration(self, record: IterationRecord) -> None:
        """An iteration (or the initial evaluation, iteration 0) has been recorded."""


class ICRLRun:
    """One ICRL run in a run folder: start it, run iterations, resume it after a kill.

    Use :meth:`start` or :meth:`resume`, then :meth:`run`.

    Attributes:
        folder: The run folder.
        out: Its path.
        world: The environment.
        config: The settings.
        model_spec: The run's copy of the model file, as read.
        planner: The high level it plans on (:mod:`learning.core.planning`): the HLM of a ``target:``
            model, the product with the formula's automaton of a ``task:`` one; built without the
            model file's success figures (the run measures its own; ``start_from_file`` starts
            the estimates and caps from them).
        subsystems: Each subsystem's task (entry and exit states, horizon).
        progress: What the run keeps per subsystem, by name.
        policies: Each subsystem's policy in use, by name.
        history: Every iteration's record so far (iteration 0 is the initial evaluation).
        status: ``running``, ``met``, ``infeasible``, ``budget`` or ``stopped``.
        lower: The lower bounds the next synthesis starts from.
        looks: The looks a rollout-certifying run has taken.
        elapsed: Seconds the run has spent, over all sessions.
    """

    def __init__(self, folder: RunFolder, world: EnvAdapter, config: ICRLConfig) -> None:
        self.folder = folder
        self.out = folder.path
        self.world = world
        self.grid = world if isinstance(world, World) else None
        self.config = config
        spec = load_model(str(folder.model_file))
        self.model_spec = spec
        self.planner: Planner = _planner(spec)
        self.subsystems = subsystem_tasks(spec)
        self.sampled = tuple(s.name for s in self.subsystems if s.has_regions)
        check_world(world, self.subsystems)
        _check_settings(world, config, bool(self.sampled))
        self.progress = {s.name: SubsystemProgress(s.name) for s in self.subsystems}
        self.policies: dict[str, Policy] = {}
        self.history: list[IterationRecord] = []
        self.status: Status = "running"
        self.lower: dict[str, float] = {}
        self.looks = Looks()
        self.elapsed = 0.0
        self.reuse: dict[str, ReuseSource] = {}
        self.tensorboard: str | None = None
        self.pool: RayPool | None = None
        self.reused: dict[str, ReusedRecord] = {}
        self.env_spec: str | None = None
        self.env_file: str | None = None
        self.environment = environment_identity(world)
        self.env_changed: set[str] = set()

    @property
    def records(self) -> list[dict[str, Any]]:
        """Every iteration's record as the log's JSON data (:meth:`IterationRecord.to_json`)."""
        return [r.to_json() for r in self.history]

    # -- construction ----------------------------------------------------------------------

    @classmethod
    def start(cls, out: str | Path, model_path: str, world: EnvAdapter, config: ICRLConfig,
              reporter: Reporter | None = None, reuse: Library | None = None, *,
              accept_env_change: bool = False, env: str | None = None) -> ICRLRun:
        """Create the run folder, the trainers and the initial evaluation (iteration 0).

        Subsystems the model takes from a library (``{from: LIB}``), and with ``reuse`` those equal
        by value to one of its subsystems (:func:`learning.icrl.library.reuse_sources`), start from the
        stored policy and trainer, and the policy is measured as the run measures its own (the
        library's figures are kept for comparison only); the others from untrained networks. A model that
        names libraries is kept in the run folder written out by value, so that the run needs
        nothing outside it. ``env`` is the ``--env`` spec that made ``world``
        (:func:`learning.adapters.worlds.get_world`), kept in the checkpoint so that a resume, a plot and
        an export can make it again (one that imports code only when it is passed again:
        :func:`learning.adapters.user_env.spec_to_load`); None: the world came from Python.

        A library trained on another environment than ``world`` (its recorded identity,
        :func:`learning.icrl.library.environment_identity`, differs) is refused, unless
        ``accept_env_change``: the run then goes on, measuring every reused policy on ``world``
        before any figure counts (as it always does), marks the library's figures as not
        comparable, and says so in the message of iteration 0.

        Raises:
            RunError: The folder already holds a run (resume it, or choose another); a library
                of another environment (without ``accept_env_change``), or with a missing or
                changed file.
        """
        RunFolder(out).check_free()
        # a bad model file, or one that does not fit the world, fails before anything is written
        model = load_model(model_path)
        _planner(model)
        tasks = subsystem_tasks(model)
        check_world(world, tasks)
        _check_settings(world, config, any(t.has_regions for t in tasks))
        sources = reuse_sources(model, world, reuse, accept_env_change=accept_env_change)
        text = dump_model(model, header=f"{model_path}, written out by value") if model.libraries else None
        folder = RunFolder.create(out, model_path, getattr(world, "map_text", None), model_text=text)
        run = cls(folder, world, config)
        run.reuse = sources
        run.env_spec, run.env_file = env, spec_file(env)
        recorded = {s.library: reuse.environment if reuse is not None and s.library == reuse.file
                    else model.environment for s in sources.values()}
        run.env_changed = {lib for lib, env in recorded.items()
                           if env is not None and not same_environment(env, run.environment)}
        t0 = time.perf_counter()
        run._initialise()
        record = run._record(0, None, None, {}, t0)
        if sources:
            record = replace(record, reused=run.reused)
        if run.env_changed:
            record = replace(record, message=" ".join(
                environment_mismatch(lib, recorded[lib] or {}, run.environment, accepted=True)
                for lib in sorted(run.env_changed)))
        run._commit(record)
        if reporter is not None:
            reporter.iteration(record)
        return run

    @classmethod
    def resume(cls, out: str | Path, *, world: EnvAdapter | None = None,
               max_total_steps: int | None = None, read_only: bool = False,
               env: str | None = None) -> ICRLRun:
        """Reopen a run from its last checkpoint; its log is cut back to the checkpoint's records.

        Args:
            out: The run folder.
            world: The environment (default: made from the checkpoint's record: see ``env``).
            max_total_steps: Replaces the saved step budget (the only setting a resume may change).
            read_only: Open the run without touching its files (to read or export it; do not
                iterate it then).
            env: The ``--env`` spec to make the environment from; needed, and equal to the
                recorded one, where the run was made from code (``FILE.py:NAME``,
                ``module:NAME``), which a run folder never imports unasked
                (:func:`learning.adapters.user_env.spec_to_load`); a built-in world, a map and
                ``gym:ID`` need none.

        Raises:
            RunError: No checkpoint, or one this version cannot read; a run made from code
                without ``env``, or an ``env`` other than the recorded one; an environment other than
                the one the run was started on (its recorded identity differs).
        """
        folder = RunFolder(out)
        saved = folder.load()
        config = saved.config
        if max_total_steps is not None:
            config = replace(config, max_total_steps=max_total_steps)
        if world is None:
            world = _saved_world(folder, saved, env)
        here = environment_identity(world)
        if saved.environment is not None and not same_environment(saved.environment, here):
            raise RunError(environment_mismatch(
                f"{folder.path}: the run", saved.environment, here, way_out=(
                    "A resumed run goes on with its own estimates, caps and looks, all measured there; "
                    f"to use its policies here start a new run that reuses them (hlm-train MODEL --out "
                    f"NEW --reuse {folder.path} --accept-env-change; from Python ICRLRun.start(..., "
                    "reuse=library_of(RUN), accept_env_change=True)), which measures them here")))
        run = cls(folder, world, config)
        run.env_spec, run.env_file = saved.env, saved.env_file
        for name, progress in saved.subsystems.items():
            run.progress[name] = progress
            run.policies[name] = run._load_policy(progress.policy_file)
        run.history = list(saved.records)
        run.status = saved.status
        if run.status == "stopped" or (run.status == "budget" and max_total_steps is not None):
            run.status = "running"
        run.lower = dict(saved.lower)
        run.elapsed = saved.elapsed
        run.looks = Looks(saved.looks)
        if not read_only:
            folder.rewrite_log(run.history)
        return run

    def summary(self, resume: str | None = None, limit: str = "max_iterations") -> list[str]:
        """The closing summary ``hlm-train`` prints, one string per line
        (:func:`learning.icrl.report.summary_lines`): status and figures, certificates, the thresholds
        checked, and last, for an infeasible end, the reason and what to try.

        Args:
            resume: How to continue a stopped run (default: the :meth:`resume` call).
            limit: What stopped a stopped run.

        Raises:
            RunError: The run has no record yet.
        """
        if not self.history:
            raise RunError(f"{self.out}: the run has no record yet")
        return summary_lines(self.history[-1].to_json(), self.status, self.config,
                             self.out / "log.jsonl", resume, limit)

    def library(self, rollouts: int | None = None, seed: int | None = None,
                only: Sequence[str] | None = None) -> Library:
        """The run's subsystem library (:func:`learning.icrl.library.run_library`).

        Args:
            rollouts: Also measure this many fresh rollouts per entry state of every policy in
                use, for certificates (seeded by ``seed``, default the run's; independent of the
                counts the run chose its policies by).
            seed: The seed of those rollouts.
            only: The subsystems to include (default: all).
        """
        fresh = None
        keep = set(self.progress if only is None else only)
        if rollouts is not None:
            cfg = self.config
            base = cfg.seed if seed is None else seed
            fresh = {sub.name: evaluate(self.world, self.policies[sub.name], sub, "rollouts", rollouts,
                                        derive_seed(base, _EXPORT, c), cfg.deterministic).counts
                     for c, sub in enumerate(self.subsystems) if sub.name in keep}
        library = run_library(self.model_spec, self.progress, self.config, self.world, self.folder.path,
                              rollouts=fresh)
        return replace(library, subsystems={n: s for n, s in library.subsystems.items() if n in keep})

    # -- files -----------------------------------------------------------------------------

    def _trainer(self, name: str) -> SB3PPOTrainer:
        sub = self.subsystems[self.planner.index[name]]
        progress = self.progress[name]
        return make_trainer(self.world, self.config, sub, self._init_seed(name),
                            self.folder.file(progress.trainer_file) if progress.trainer_file else None)

    def _init_seed(self, name: str) -> int:
        """The seed of a fresh network for ``name`` (one per restart)."""
        restarts = self.progress[name].restarts
        keys = (self.planner.index[name],) + ((restarts,) if restarts else ())
        return derive_seed(self.config.seed, _INIT, *keys)

    def _freeze(self, trainer: SB3PPOTrainer) -> tuple[Policy, PolicySnapshot | None]:
        """The trainer's current policy, frozen: a table on a gridworld, else a network snapshot."""
        return freeze(self.world, trainer)

    def _save_policy(self, name: str, policy: Policy, iteration: int, trainer: SB3PPOTrainer,
                     snapshot: PolicySnapshot | None) -> str:
        ext, data = policy_bytes(policy, trainer, snapshot)
        return self.folder.write_file(f"policies/{name}.{iteration:04d}{ext}", data)

    def _load_policy(self, rel: str) -> Policy:
        if rel.endswith(".zip"):
            return SB3PPOTrainer.load_policy(self.folder.file(rel), self.world.observe)
        assert self.grid is not None  # tables are saved on gridworlds only
        probs, modes = self.folder.load_policy(rel)
        return TabularPolicy(self.grid.live_states, probs, modes)

    def _commit(self, record: IterationRecord) -> None:
        """Count the record's look, keep the record, and commit it with the checkpoint."""
        self.looks = self.looks.after(record.certificate)
        self.history.append(record)
        map_text = getattr(self.world, "map_text", None)
        checkpoint = Checkpoint(
            world=self.world.name, map=None if map_text is None else self.folder.map_file.name,
            env=self.env_spec, env_file=self.env_file,
            config=self.config, status=self.status, elapsed=self.elapsed, lower=self.lower,
            looks=self.looks.taken, records=tuple(self.history), subsystems=self.progress,
            world_settings=dict(getattr(self.world, "settings", {})), environment=self.environment)
        self.folder.commit(checkpoint, record, library=library_text(self.library()))

    # -- the algorithm ---------------------------------------------------------------------

    def _initialise(self) -> None:
        """Make or adopt every subsystem's trainer and policy, and measure every policy.

        Reused subsystems are measured like new ones: a library's figures never enter this run's
        estimates, lower bounds or certificates (a library can name any genuine policy file with
        its true hash beside figures that are not that policy's).
        """
        cfg = self.config
        file_subs = {s.name: s for s in self.model_spec.subsystems}
        measure = []
        for c, sub in enumerate(self.subsystems):
            progress = self.progress[sub.name]
            if sub.name in self.reuse:
                self._adopt(progress, self.reuse[sub.name])
            else:
                trainer = self._trainer(sub.name)
                policy, snapshot = self._freeze(trainer)
                progress.trainer_file = self.folder.save_trainer(sub.name, 0, trainer)
                progress.policy_file = self._save_policy(sub.name, policy, 0, trainer, snapshot)
                self.policies[sub.name] = policy
            measure.append((c, sub))
        calls = [(self.world, self.policies[sub.name], sub, cfg.estimator, cfg.n_rollouts,
                  derive_seed(cfg.seed, _EVAL, 0, c), cfg.deterministic) for c, sub in measure]
        for (c, sub), ev in zip(measure, self._evaluate_all(calls), strict=True):
            progress = self.progress[sub.name]
            self._set_estimate(progress, ev)
            progress.best = ev.value
            optimum = self._optimum(c)
            if sub.name in self.reuse:
                self._adopted(progress, self.reuse[sub.name])
                self._cap_at_optimum(progress)
                continue
            if cfg.optimal_caps and optimum is not None:
                progress.cap, progress.cap_reason = optimum, "optimal"
            self._cap_at_optimum(progress)
            if cfg.start_from_file:
                fs = file_subs[sub.name]
                if fs.estimate is not None:
                    progress.estimate = float(fs.estimate)
                if fs.max_success_prob is not None:
                    progress.cap, progress.cap_reason = float(fs.max_success_prob), "file"

    def _adopt(self, progress: SubsystemProgress, source: ReuseSource) -> None:
        """Start a reused subsystem from its library's policy and trainer (measured afterwards).

        The files are copied into the run folder (their hashes were checked). The trainer is
        reused where it was made with this run's observation encoding; otherwise a fresh one
        trains it, if it needs training, while the stored policy stays in use until a better one
        is found. The library's figures are not taken: :meth:`_initialise` measures the policy
        that was loaded, as this run measures its own, and :meth:`_adopted` records both.
        """
        sub = source.subsystem
        if sub.policy is None:
            raise RunError(f"{source.library}: subsystem '{source.source}' has no policy file to reuse")
        ext = Path(sub.policy.file).suffix
        progress.policy_file = f"policies/{progress.name}.0000{ext}"
        shutil.copyfile(sub.policy.path, self.folder.file(progress.policy_file))
        if self._fits_trainer(source):
            assert sub.trainer is not None
            progress.trainer_file = "trainers/" + f"{progress.name}.0000.zip"
            shutil.copyfile(sub.trainer.path, self.folder.file(progress.trainer_file))
        else:
            progress.trainer_file = self.folder.save_trainer(progress.name, 0, self._trainer(progress.name))
        progress.reused_steps = sub.steps
        self.policies[progress.name] = self._load_policy(progress.policy_file)

    def _fits_trainer(self, source: ReuseSource) -> bool:
        """Whether a library's trainer was made with this run's observation encoding."""
        sub = source.subsystem
        return sub.trainer is not None and sub.training.get("observation") == self.config.ppo.observation

    def _adopted(self, progress: SubsystemProgress, source: ReuseSource) -> None:
        """A reused subsystem, just measured: its budget counts the library's steps (a spent budget
        caps it at the measured value; a library's plateau cap does not carry over), and its record
        keeps the library's own value beside this run's measurement, for comparison only."""
        sub = source.subsystem
        if progress.policy_steps >= self.config.n_max:
            progress.cap, progress.cap_reason = progress.estimate, "n_max"
        library_value = None if sub.figures.estimate is None else float(sub.figures.estimate)
        comparable = figures_fit(sub.figures, self.config) and source.library not in self.env_changed
        self.reused[progress.name] = ReusedRecord(source.library, source.source, sub.steps, "measured",
                                                  self._fits_trainer(source), library_value, comparable)

    @staticmethod
    def _set_estimate(progress: SubsystemProgress, ev: Evaluation) -> None:
        progress.estimate = ev.value
        progress.measured = ev.value
        progress.entry_values = [(x, v) for x, v in ev.entry_values]
        progress.counts = [(k.successes, k.trials) for k in ev.counts]

    def _estimates(self) -> dict[str, float]:
        return {n: p.estimate for n, p in self.progress.items()}

    def _caps(self) -> dict[str, float]:
        return {n: p.cap for n, p in self.progress.items() if p.cap is not None}

    def _update_lower(self, iteration: int) -> CertificateRecord | None:
        """Synthesis lower bounds for the next iteration; the certificate if ``confidence`` is set.

        Without a confidence the lower bounds are the estimates (capped); with
        exact values, the values the run measured (capped: never the model
        file's guesses, which the certificate does not use either), and the
        certificate is Theorem 1 at them; with rollouts, the bounds of the certificate of
        :func:`learning.icrl.looks.rollout_certificate` (the guide's, or the look's)
        where no cap holds a subsystem.
        """
        cfg = self.config
        est = self._estimates()
        self.lower = {n: v if (cap := self.progress[n].cap) is None else min(v, cap) for n, v in est.items()}
        if cfg.confidence is None:
            return None
        if cfg.estimator == "exact":
            measured = {n: 0.0 if p.measured is None else p.measured for n, p in self.progress.items()}
            for name, value in measured.items():
                cap = self.progress[name].cap
                self.lower[name] = value if cap is None else min(value, cap)
            return exact_certificate(self.planner, measured, cfg.confidence, cfg.bound, cfg.threshold)
        cert = rollout_certificate(self.planner, self.looks, cfg.confidence, cfg.bound, cfg.threshold,
                                   lambda: self._fresh_counts(_CERT, iteration),
                                   lambda: self._fresh_counts(_LOOK, iteration), sampled=self.sampled)
        for name, lower in cert.lower.items():
            cap = self.progress[name].cap
            self.lower[name] = cap if cap is not None else min(lower, est[name])
        return cert

    def _fresh_counts(self, purpose: int, iteration: int) -> dict[str, tuple[RolloutCounts, ...]]:
        """New rollout counts of every subsystem's current policy (not those its estimate selected)."""
        cfg = self.config
        calls = [(self.world, self.policies[sub.name], sub, "rollouts", cfg.n_rollouts,
                  derive_seed(cfg.seed, purpose, iteration, c), cfg.deterministic)
                 for c, sub in enumerate(self.subsystems)]
        return {sub.name: tuple(ev.counts)
                for sub, ev in zip(self.subsystems, self._evaluate_all(calls), strict=True)}

    def total_steps(self) -> int:
        """Training steps of all subsystems together."""
        return sum(p.steps for p in self.progress.values())

    def _record(self, iteration: int, trained: str | None, synthesis: Decomposition | None,
                timings: dict[str, float], t0: float) -> IterationRecord:
        """Certify, plan, measure the composed system and update the status; the iteration's record."""
        cfg = self.config
        cert = self._update_lower(iteration)
        estimates = self._estimates()
        plan = self.planner.best(estimates)
        # The composed system measured (and its prediction) is the certified meta-policy when a
        # certificate is asked for and has a route; else the plan at the estimates, or the
        # specification's route while the estimates reach nothing.
        meta: tuple[int | None, ...]
        which: MeasuredPolicy
        if cert is not None and cert.route:
            meta, which = cert.policy, "certificate"
            predicted = self.planner.value(meta, estimates)
        elif plan.route or synthesis is None or synthesis.spec is None:
            meta, which, predicted = plan.policy, "estimates", plan.value
        else:
            meta, which, predicted = synthesis.policy, "specification", plan.value
        t1 = time.perf_counter()
        comp = composite_rollouts(self.world, self.model_spec, self.planner.walk(meta), self.policies,
                                  cfg.composite_rollouts,
                                  derive_seed(cfg.seed, _COMPOSITE, iteration),
                                  deterministic=cfg.deterministic, max_steps=cfg.composite_max_steps)
        timings = {**timings, "composite": time.perf_counter() - t1}
        lo, hi = comp.interval(0.99)
        e2e = self._end_to_end(iteration, comp)
        checks = self._checks(cert, plan.value, plan.meets(cfg.threshold), e2e)
        if all(c.holds for c in checks):
            self.status = "met"
        elif cfg.max_total_steps is not None and self.total_steps() >= cfg.max_total_steps:
            self.status = "budget"
        self.elapsed += time.perf_counter() - t0
        route_horizon = sum(self.subsystems[self.planner.index[n]].horizon for n in comp.route)
        return IterationRecord(
            iteration=iteration, total_steps=self.total_steps(), trained=trained,
            steps={n: p.steps for n, p in self.progress.items()},
            estimates={n: float(v) for n, v in estimates.items()},
            entry_values={n: tuple((x, float(v)) for x, v in p.entry_values)
                          for n, p in self.progress.items()},
            counts={n: tuple(p.counts) for n, p in self.progress.items() if p.counts},
            caps={n: CapRecord(float(p.cap), p.cap_reason or "") for n, p in self.progress.items()
                  if p.cap is not None},
            lower={n: float(v) for n, v in self.lower.items()},
            synthesis=None if synthesis is None else _synthesis_record(synthesis, self.planner.subsystems),
            route=comp.route, predicted=float(predicted), measured_policy=which,
            plan=PlanRecord(plan.route, float(plan.value)),
            measured=MeasuredRollouts(comp.successes, comp.trials, comp.rate, (float(lo), float(hi)),
                                      comp.steps, cfg.composite_max_steps, route_horizon),
            certificate=cert, status=self.status, timings=timings, wall_time=self.elapsed,
            end_to_end=e2e, checks=checks)

    def _checks(self, cert: CertificateRecord | None, plan_value: float, predicted_meets: bool,
                e2e: EndToEndRecord | None) -> tuple[CheckRecord, ...]:
        """Every threshold the run must meet to stop with "met", as checked at this iteration.

        The model's threshold T is always checked: without a confidence by the prediction; with
        one by the HLM certificate, or on models with regions (whose HLM certificate bounds only
        averaged successes) by the end-to-end certificate. An ``end_to_end_threshold`` adds the
        end-to-end certificate against it; it never replaces T.
        """
        cfg = self.config
        t = cfg.threshold
        checks: list[CheckRecord] = []
        if cfg.confidence is None:
            checks.append(CheckRecord("prediction", float(plan_value), t, "T", bool(predicted_meets)))
        elif self.sampled:
            value = 0.0 if e2e is None else e2e.value
            checks.append(CheckRecord("end-to-end bound", value, t, "T", e2e is not None and value >= t))
        else:
            value = 0.0 if cert is None else cert.value
            checks.append(CheckRecord("certificate", value, t, "T", cert is not None and cert.holds))
        if cfg.end_to_end_threshold is not None:
            need = cfg.end_to_end_threshold
            value = 0.0 if e2e is None else e2e.value
            checks.append(CheckRecord("end-to-end bound", value, need, "end-to-end threshold",
                                      e2e is not None and e2e.trials > 0 and value >= need))
        return tuple(checks)

    def _end_to_end_level(self) -> float | None:
        """The least value the end-to-end certificate must reach to count as holding: T on models
        with regions and a confidence, the end-to-end threshold if one is set, the larger of the two
        if both; None where the run does not require it."""
        cfg = self.config
        needs = [cfg.threshold] if self.sampled and cfg.confidence is not None else []
        if cfg.end_to_end_threshold is not None:
            needs.append(cfg.end_to_end_threshold)
        return max(needs) if needs else None

    def _end_to_end(self, iteration: int, comp: CompositeCounts) -> EndToEndRecord | None:
        """The composed system's own certificate from this iteration's measured rollouts, if asked for.

        Each iteration is one look of the run: look k = iteration + 1 gets alpha / (k (k + 1)) of
        the error (:func:`verification.certify.look_confidence`), so all looks together err with
        probability <= alpha = 1 - confidence. It holds when it meets every threshold the run
        requires of it (:meth:`_end_to_end_level`; T where it requires none).
        """
        level = self.config.end_to_end_confidence
        if level is None and (self.sampled or self.config.end_to_end_threshold is not None):
            level = self.config.confidence
        if level is None:
            return None
        need = self._end_to_end_level()
        task = self.model_spec.task
        return end_to_end_certificate(comp.successes, comp.trials, level, iteration + 1,
                                      self.config.threshold if need is None else need, comp.route,
                                      None if task is None else task.formula)

    def iterate(self, reporter: Reporter | None = None) -> IterationRecord:
        """Run one iteration and commit it; returns its record.

        Raises:
            RunError: The run has already ended.
        """
        if self.status != "running":
            raise RunError(f"the run has ended (status {self.status}); nothing to do")
        cfg = self.config
        t0 = time.perf_counter()
        iteration = len(self.history)
        synthesis = self.planner.synthesize(cfg.threshold, self.lower, self._caps())
        lifted = self._lift_plateau_caps() if synthesis.status == "infeasible" else {}
        if lifted:
            # a plateau cap said the task could do without the subsystem; it no longer can
            synthesis = self.planner.synthesize(cfg.threshold, self.lower, self._caps())
        timings = {"synthesis": time.perf_counter() - t0}
        if synthesis.status == "infeasible":
            self.status = "infeasible"
            record = replace(self._record(iteration, None, synthesis, timings, t0),
                             message=self._infeasible_advice())
        elif not (picks := self._picks(synthesis))[0]:  # the lower bounds already meet T
            record = self._nothing_to_train(self._record(iteration, None, synthesis, timings, t0),
                                            capped=not synthesis.room_on_route(1))
        elif cfg.workers == 1:
            name = picks[0][0][0]
            restarted = self._train(name, iteration, timings, reporter)
            record = replace(self._record(iteration, name, synthesis, timings, t0),
                             restarted=restarted, for_end_to_end=(name,) if picks[1] else None)
        else:
            names = tuple(n for n, _ in picks[0])
            restarted = self._train_parallel(names, iteration, timings, reporter)
            beyond = names if picks[1] else None
            filled = None if beyond else (tuple(n for n, gap in picks[0] if gap <= 0) or None)
            record = replace(self._record(iteration, names[0], synthesis, timings, t0), restarted=restarted,
                             trained_together=names, filled=filled, for_end_to_end=beyond)
        if cfg.workers > 1:
            record = replace(record, variant=f"parallel ICRL, up to {cfg.workers} subsystems per iteration")
        if lifted:
            record = replace(record, lifted=lifted)
        self._commit(record)
        return record

    def _picks(self, synthesis: Decomposition) -> tuple[list[tuple[str, float]], bool]:
        """What this iteration trains, and whether only for the end-to-end certificate: the largest
        gaps (:meth:`~learning.core.planning.Decomposition.training_picks`); if no gap is positive but
        the run needs an end-to-end certificate that the last look did not give, the route's
        subsystems with the most room (:meth:`~learning.core.planning.Decomposition.room_on_route`)."""
        picks = synthesis.training_picks(self.config.workers)
        if picks or not self._end_to_end_short():
            return picks, False
        return synthesis.room_on_route(self.config.workers), True

    def _end_to_end_needed(self) -> bool:
        """Whether the run stops only on the end-to-end certificate (``end_to_end_threshold``, or a
        confidence on a model whose HLM certificate bounds only averaged successes)."""
        cfg = self.config
        return cfg.end_to_end_threshold is not None or (bool(self.sampled) and cfg.confidence is not None)

    def _end_to_end_short(self) -> bool:
        """The run needs the end-to-end certificate and the last look's did not hold."""
        last = self.history[-1].end_to_end if self.history else None
        return self._end_to_end_needed() and last is not None and not bool(last.holds)

    def _nothing_to_train(self, record: IterationRecord, capped: bool) -> IterationRecord:
        """The record of an iteration whose lower bounds meet T: met, unless only caps lift them
        (``capped``: no subsystem of the route can still improve)."""
        cert = record.certificate
        if record.status == "met":
            return record
        if self._end_to_end_needed():
            # the bounds meet T, the composed system's own certificate does not, and no subsystem of
            # the route can still improve
            self.status = "infeasible"
            e2e = record.end_to_end
            at_caps = ", and every subsystem of the route is at its cap" if capped else ""
            need = self._end_to_end_level()
            need = self.config.threshold if need is None else need
            m = record.measured
            advice = ("more composed rollouts (--composite-rollouts) would tighten the certificate"
                      if m.rate >= need else
                      f"the composed system itself succeeded in {m.successes}/{m.trials} rollouts, below "
                      f"{need:g}: the subsystems' estimates overstate it (they average over entry states "
                      "drawn from the entry sets, not the states the task hands over)")
            return replace(record, status=self.status, message=(
                "the subsystems' bounds meet the threshold but the composed system's end-to-end "
                f"certificate does not ({e2e.statement if e2e else 'none'}){at_caps}; {advice}"))
        if cert is None or cert.holds:
            self.status = "met"
            return replace(record, status=self.status)
        # only the caps (spent budgets) lift the lower bounds to T; no training can help
        self.status = "infeasible"
        lifted_by_caps = [n for n, p in self.progress.items() if p.cap is not None and cert.lower[n] < p.cap]
        which = "; ".join(f"{n}: certified >= {lower_sig(cert.lower[n], 4)}, cap "
                          f"{upper_sig(self.progress[n].cap or 0.0, 4)}" for n in lifted_by_caps)
        return replace(record, status=self.status, message=(
            f"the bounds meet {self.config.threshold:g} only with capped subsystems at their caps "
            f"({which}), and their budgets are spent; {cert.statement}; more rollouts per entry state "
            "(--rollouts) would tighten their bounds"))

    def _train(self, name: str, iteration: int, timings: dict[str, float], reporter: Reporter | None
               ) -> bool:
        """Train ``name`` (restarting it first if it has not learned), evaluate it, cap it if due.

        Adds the ``train`` and ``evaluate`` timings; returns whether the trainer restarted.
        """
        restarted = self._restart_if_due(name)
        job = self._job(name, iteration, derive_seed(self.config.seed, _TRAIN, iteration))
        progress = None if reporter is None else (
            lambda done, target: reporter.training(iteration, name, done, target))
        outcome = run_job(job, progress)
        self._apply(outcome, iteration)
        timings["train"] = outcome.train_seconds
        timings["evaluate"] = outcome.evaluate_seconds
        return restarted

    def _train_parallel(self, names: tuple[str, ...], iteration: int, timings: dict[str, float],
                        reporter: Reporter | None) -> bool:
        """Train these subsystems at once, one Ray task each (:mod:`learning.distributed.ray_pool`), and apply
        their outcomes in this order; whether any trainer restarted.

        Each job's training seed is derived from (seed, iteration, subsystem), so the outcome does not
        depend on which worker runs it, or when.
        """
        cfg = self.config
        restarted = [self._restart_if_due(n) for n in names]
        jobs = [self._job(n, iteration, derive_seed(cfg.seed, _TRAIN, iteration, self.planner.index[n]))
                for n in names]
        label = "+".join(names)
        total = sum(math.ceil(j.steps / cfg.ppo.steps_per_update) * cfg.ppo.steps_per_update for j in jobs)
        if reporter is not None:
            reporter.training(iteration, label, 0, total)
        t1 = time.perf_counter()
        outcomes = self._pool().train(jobs)
        timings["parallel"] = time.perf_counter() - t1
        timings["train"] = max(o.train_seconds for o in outcomes)
        timings["evaluate"] = max(o.evaluate_seconds for o in outcomes)
        for outcome in outcomes:
            self._apply(outcome, iteration)
        if reporter is not None:
            reporter.training(iteration, label, total, total)
        return any(restarted)

    def _pool(self) -> RayPool:
        """The Ray pool of a run with workers (started on first use, on the loopback interface)."""
        if self.pool is None:
            from learning.distributed.ray_pool import RayPool

            self.pool = RayPool(self.config.workers)
        return self.pool

    def _evaluate_all(self, calls: list[tuple[Any, ...]]) -> list[Evaluation]:
        """:func:`learning.estimation.evaluation.evaluate` per argument tuple: in Ray tasks with
        workers, off gridworlds (on a gridworld an evaluation costs less than a task); the same results
        either way."""
        if self.config.workers > 1 and self.grid is None and len(calls) > 1:
            return self._pool().evaluate(calls)
        return [evaluate(*args) for args in calls]

    def _restart_if_due(self, name: str) -> bool:
        """Restart ``name``'s trainer from a fresh network if it is due; whether it was.

        Due when it has trained ``restart_patience`` times since its start without its best value
        reaching ``plateau_min`` (it has not learned), or, with ``plateau_restart``, when the run
        trains it although its last ``plateau_patience`` trainings since its start made no
        progress (it has stalled, and the task needs more from it).
        """
        cfg = self.config
        progress = self.progress[name]
        unlearned = (cfg.restart_patience is not None and progress.since_start >= cfg.restart_patience
                     and (progress.best or 0.0) < cfg.plateau_min)
        since_start = progress.history[len(progress.history) - progress.since_start:]
        stalled = cfg.plateau_restart and self._plateaued(progress, since_start)
        if unlearned or stalled:
            progress.restarts += 1
            progress.since_start = 0
            progress.trainer_file = ""  # the old zip is deleted at the next commit
        return unlearned or stalled

    def _job(self, name: str, iteration: int, train_seed: int) -> TrainJob:
        """The training job of ``name`` in ``iteration`` (its trainer read from the run folder)."""
        cfg = self.config
        c = self.planner.index[name]
        progress = self.progress[name]
        zip_bytes = self.folder.file(progress.trainer_file).read_bytes() if progress.trainer_file else None
        return TrainJob(name=name, index=c, iteration=iteration, world=self.world, config=cfg,
                        task=self.subsystems[c], trainer_zip=zip_bytes, init_seed=self._init_seed(name),
                        steps=min(cfg.n_train, cfg.n_max - progress.policy_steps), train_seed=train_seed,
                        eval_seed=derive_seed(cfg.seed, _EVAL, iteration, c),
                        tensorboard=self.tensorboard)

    def _apply(self, outcome: TrainOutcome, iteration: int) -> None:
        """Take a job's outcome: its steps, evaluation, policy (if it is kept), trainer, and cap."""
        cfg = self.config
        name = outcome.name
        progress = self.progress[name]
        progress.steps += outcome.steps_done
        progress.since_start += 1
        ev = outcome.evaluation
        progress.history.append(ev.value)
        improved = progress.best is None or ev.value > progress.best
        if not cfg.keep_best or improved:
            self._set_estimate(progress, ev)
            progress.policy_file = self.folder.write_file(
                f"policies/{name}.{iteration:04d}{outcome.policy_ext}", outcome.policy_file)
            self.policies[name] = self._load_policy(progress.policy_file)
        progress.best = ev.value if progress.best is None else max(progress.best, ev.value)
        progress.trainer_file = self.folder.write_file(f"trainers/{name}.{iteration:04d}.zip",
                                                       outcome.trainer_zip)
        self._apply_cap(progress)

    def _apply_cap(self, progress: SubsystemProgress) -> None:
        """Cap a subsystem that is at its optimum (:meth:`_cap_at_optimum`), has spent its budget
        (N_max), or whose estimate has stopped improving while the task can do without more from
        it (a plateau; never after a lift)."""
        if self._cap_at_optimum(progress):
            return
        if progress.cap_reason in ("n_max", "plateau"):  # white-box and file caps give way to these
            return
        if progress.policy_steps >= self.config.n_max:
            progress.cap, progress.cap_reason = progress.estimate, "n_max"
        elif (not progress.lifted and self._plateaued(progress)
              and self._feasible_with_cap(progress.name, progress.estimate)):
            progress.cap, progress.cap_reason = progress.estimate, "plateau"

    def _lift_plateau_caps(self) -> dict[str, float]:
        """Lift the plateau caps of subsystems with budget left; the caps lifted, by name.

        A plateau cap holds a subsystem at its estimate only because the task could do without
        more from it (:meth:`_feasible_with_cap`). Once the caps together make the task
        infeasible that no longer holds, so those subsystems train again, and are never capped
        for a plateau again (only their budget caps them): re-capping one as soon as another
        lifted cap made the task look feasible again would undo the lift.
        """
        lifted = {n: float(p.cap) for n, p in self.progress.items()
                  if p.cap is not None and p.cap_reason == "plateau" and p.policy_steps < self.config.n_max}
        for name in lifted:
            progress = self.progress[name]
            progress.cap, progress.cap_reason, progress.lifted = None, None, True
            optimum = self._optimum(self.planner.index[name]) if self.config.optimal_caps else None
            if optimum is not None:  # with optimal_caps, back to the cap a plateau cap replaced
                progress.cap, progress.cap_reason = optimum, "optimal"
            self.lower[name] = min(self.lower.get(name, progress.estimate), progress.estimate)
        return lifted

    def _cap_at_optimum(self, progress: SubsystemProgress) -> bool:
        """Cap a subsystem whose measured exact value is within :data:`learning.icrl.advice.OPTIMUM_TOL`
        of its optimum, at that value (reason ``optimal``): no training can raise it by more, so
        it is trained no further; whether it is so capped.

        Only exact estimates count (a rollout rate at the optimum may be luck); such a cap is
        never lifted.
        """
        optimum = self._optimum(self.planner.index[progress.name])
        if (self.config.estimator != "exact" or optimum is None or progress.measured is None
                or progress.measured < optimum - OPTIMUM_TOL):
            return False
        progress.cap, progress.cap_reason = min(float(progress.measured), optimum), "optimal"
        return True

    def _optimum(self, c: int) -> float | None:
        """The best value any policy of subsystem ``c`` attains: the minimum over its entry states
        of the best probability of reaching its exit within its horizon, as the run's values are
        (Theorem 1). On a gridworld from its table (:func:`learning.envs.gridworld.optimal_values`),
        on any other environment with an explicit MDP from that MDP
        (:func:`verification.whitebox.optimal_subsystem_value`); None where the MDP is unknown or
        the subsystem has regions. Computed once, kept in the subsystem's progress."""
        sub = self.subsystems[c]
        progress = self.progress[sub.name]
        if progress.optimum is not None:
            return progress.optimum
        if sub.has_regions or sub.avoid_region:
            return None
        grid = self.grid
        if grid is not None:
            opt = optimal_values(grid.table, [grid.state_index(x) for x in sub.exit_states], sub.horizon,
                                 grid.slip_prob, [grid.state_index(x) for x in sub.avoid_states])
            value = float(min(opt[grid.state_index(x)] for x in sub.entry_states))
        else:
            mdp = self.world.explicit_mdp()
            if mdp is None:
                return None
            value = optimal_subsystem_value(mdp, sub.entry_states, sub.exit_states, sub.horizon,
                                            sub.avoid_states).value
        progress.optimum = value
        return value

    def _infeasible_advice(self) -> str:
        """The message of an infeasible end: binding caps, best achievable, what to try
        (:func:`learning.icrl.advice.infeasible_advice`)."""
        optima = {n: v for n in self.progress if (v := self._optimum(self.planner.index[n])) is not None}
        caps = {n: Cap(float(p.cap), p.cap_reason or "", p.policy_steps, optima.get(n))
                for n, p in self.progress.items() if p.cap is not None}
        return infeasible_advice(self.planner, self.config.threshold, caps, optima)

    def _plateaued(self, progress: SubsystemProgress, history: Sequence[float] | None = None) -> bool:
        """Whether the last ``plateau_patience`` trainings raised the value by at most ``plateau_tol``
        (over ``history``: default all of the subsystem's evaluations after training)."""
        p = self.config.plateau_patience
        values = progress.history if history is None else history
        if p is None or len(values) <= p:
            return False
        return max(values[-p:]) <= max(values[:-p]) + self.config.plateau_tol

    def _feasible_with_cap(self, name: str, cap: float) -> bool:
        """Whether some meta-policy could meet T with ``name`` capped at ``cap`` (others: cap or 1)."""
        upper = {n: 1.0 if p.cap is None else p.cap for n, p in self.progress.items()}
        upper[name] = cap
        return self.planner.best(upper).meets(self.config.threshold)

    def run(self, reporter: Reporter | None = None, max_iterations: int | None = None) -> Status:
        """Iterate until the run ends, or for at most ``max_iterations`` more (then status ``stopped``).

        Args:
            reporter: Receives the progress; :class:`learning.icrl.report.LiveDisplay` shows it as
                ``hlm-train`` does (a bar for the training in progress, a line per iteration).
            max_iterations: Stop after this many more iterations (resumable). The run's step limit
                is its ``config.max_total_steps`` (status ``budget``).
        """
        k = 0
        if self.config.workers > 1 and self.status == "running":
            self._pool()  # Ray starts, and its workers load torch, while the first iteration runs here
        while self.status == "running":
            if max_iterations is not None and k >= max_iterations:
                self.status = "stopped"
                break
            record = self.iterate(reporter)
            k += 1
            if reporter is not None:
                reporter.iteration(record)
        return self.status


def _check_settings(world: EnvAdapter, config: ICRLConfig, sampled: bool) -> None:
    """Settings the world cannot honour.

    Raises:
        RunError: White-box caps without the environment's MDP or on a model with regions, or an
            end-to-end certificate from deterministic policies on deterministic dynamics (one
            trajectory, repeated).
    """
    if config.optimal_caps and not isinstance(world, World) and world.explicit_mdp() is None:
        raise RunError(f"optimal_caps (--optimal-caps) needs the environment's explicit MDP, and "
                       f"'{world.name}' has none (its adapter's explicit_mdp() returns None)")
    if config.optimal_caps and sampled:
        raise RunError("optimal_caps (--optimal-caps) needs listed entry and exit states; this model's "
                       "regions have no optimum on a finite MDP")
    wants_e2e = config.end_to_end_confidence is not None or (config.confidence is not None and sampled)
    if wants_e2e and config.deterministic and getattr(world, "deterministic_dynamics", False):
        raise RunError(
            f"'{world.name}' has deterministic dynamics: rollouts of deterministic policies from its one "
            "initial state repeat one trajectory, so their counts certify nothing; run the policies' "
            "sampled actions (--stochastic, deterministic=False)")


def _synthesis_record(synthesis: Decomposition, names: tuple[str, ...]) -> SynthesisRecord:
    """The record of a synthesis: its status, specification by name, route and prediction."""
    spec = None
    if synthesis.spec is not None:
        spec = {n: float(v) for n, v in zip(names, synthesis.spec.tolist(), strict=True)}
    return SynthesisRecord(synthesis.status, spec, synthesis.route, float(synthesis.predicted))


def _planner(spec: Model) -> Planner:
    """The run's planner (:func:`learning.core.planning.planner_for`), without the file's success figures.

    Raises:
        RunError: A task that a failure can satisfy.
    """
    try:
        return planner_for(without_success_figures(spec))
    except PlannerError as e:
        raise RunError(f"{spec.source}: {e}") from None


def _saved_world(folder: RunFolder, saved: Checkpoint, env: str | None) -> EnvAdapter:
    """The environment of a run being reopened, made from its checkpoint's record.

    A recorded spec that imports code is imported only when ``env`` passes it again, and an ``env``
    other than the recorded one is refused (:func:`learning.adapters.user_env.spec_to_load`); the adapter
    made must have the recorded name. A built-in world, a map (the folder's copy) and ``gym:ID``
    need no ``env``; a world that came from Python (no spec recorded) needs the ``env`` of the code
    that makes it.

    Raises:
        RunError: As :func:`~learning.adapters.user_env.spec_to_load`, an adapter of another name, or a
            world made in Python without an ``env``.
        ParameterError: The spec cannot be loaded.
    """
    model = load_model(str(folder.model_file))
    spec = spec_to_load(folder.path, saved.env, env, saved.env_file)
    if spec is not None:
        world = get_world(spec, model.initial, model)
        if world.name != saved.world:
            raise RunError(f"{folder.path} was trained on '{saved.world}'; --env {spec} makes "
                           f"'{world.name}'")
        return world
    builtin = saved.world in WORLDS or saved.world.split(":")[0] == POINT_MAZE
    if saved.env is None and env is not None and env != saved.world and (env in WORLDS or builtin):
        raise RunError(f"{folder.path} was trained on '{saved.world}', not --env {env}")
    if saved.map is None and not builtin:
        raise RunError(f"{folder.path} was trained on '{saved.world}', an environment passed from Python, "
                       "and the run folder does not say how to make it: pass --env FILE.py:NAME or "
                       "module:NAME of the code that makes it (from Python: ICRLRun.resume(RUN, "
                       "world=ADAPTER))")
    made: Any  # a World or a ContinuousWorld (a dataclass with the recorded name and settings)
    if saved.map is None:
        made = get_world(saved.world, model.initial)
    elif saved.world.startswith(POINT_MAZE):
        made = get_world(f"{POINT_MAZE}:{folder.file(saved.map)}", model.initial)
    else:
        made = map_world(folder.file(saved.map), model.initial)
    world_made: EnvAdapter = replace(made, name=saved.world, **saved.world_settings)
    return world_made
