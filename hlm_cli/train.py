"""``hlm-train``: run ICRL (Algorithm 1) on an environment, and plot a run.

Usage::

    hlm-train MODEL --out runs/NAME
        [--env labyrinth|small|MAP.txt|point-maze[:MAP.txt]|rooms[:blocked]|FILE.py:NAME|module:NAME|gym:ID]
        [--threshold 0.95] [--seed S]
        [--n-train 50000] [--n-max 500000] [--rollouts 300] [--confidence C] [--resume] ...
    hlm-train plot runs/NAME [--at STEPS,...] [--env SPEC]
    hlm-train export runs/NAME --out LIB.yaml [--rollouts N] [--env SPEC]

The first form starts a run in ``runs/NAME`` (or, with ``--resume``,
continues a killed one from its last checkpoint with its saved settings)
and shows its progress live: the subsystem in training and its steps, then
per iteration the estimates, the predicted and the measured task success.
The second writes PNGs beside the run's log (:mod:`learning.plots.figures`). The
third copies the run's subsystem library (``subsystems.yaml``, kept at
every checkpoint; :mod:`learning.icrl.library`) with its files, for other tasks'
model files (``library:``, ``{from: LIB}``); ``--reuse RUN|LIB`` starts a
new task's run from such a library. ``--env FILE.py:NAME``, ``module.path:NAME``
and ``gym:ID`` train one's own environment (:mod:`learning.adapters.user_env`); the run
folder records the spec, and a resume, plot or export imports recorded code only
when the same ``--env`` is passed again.

Defaults are this project's choices (one-hot observations, exact estimates on
the known MDP, each subsystem's best snapshot); ``--paper`` selects the
paper's (raw observations, 300-rollout estimates, the last policy, one
environment per PPO update). Entry point: ``hlm_cli.train:main``.

Exit status: 0 the threshold was met: every certificate the run requires meets
the model's threshold T (``--threshold``; with ``--confidence off`` the
prediction does), and an ``--end-to-end-threshold`` is met as well, never
instead; 1 it was not (infeasible, budget spent, or stopped by
``--max-iterations``: resume it); 2 bad input, usage, an unreadable file, out
of memory or an internal error (one line; ``--debug`` adds the traceback);
130 interrupted (nothing decided; ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from hlm_cli.common import (
    Parser,
    UsageError,
    add_debug_argument,
    confidence_arg,
    guarded,
    probability_arg,
)
from learning.core.config import OBSERVATIONS, PAPER_PPO, PAPER_SETTINGS, ICRLConfig
from learning.icrl.report import LiveDisplay
from learning.icrl.report import format_record as format_record  # re-exported: bench/icrl.py, tests
from learning.icrl.report import horizon_note as horizon_note
from learning.icrl.report import verdict_line as verdict_line

if TYPE_CHECKING:  # the environments import Gymnasium; --help and plot do without
    from learning.adapters.worlds import ContinuousWorld, World
    from learning.core.adapter import EnvAdapter
    from learning.icrl.loop import ICRLRun

EXIT_MET, EXIT_NOT_MET, EXIT_ERROR = 0, 1, 2
DEFAULT_ENV = "labyrinth"
"""The environment of a run started without ``--env``."""
RUN_ENV_HELP = ("the --env the run was trained on, if it names code (FILE.py:NAME, module.path:NAME): "
                "a run folder never imports code unless its spec is passed again; must equal the "
                "recorded spec")
DEFAULTS = ICRLConfig()
"""The settings a flag left out gets (this project's choices; ``--paper`` changes some)."""
OUR_OBSERVATION = "view"
"""This project's observation encoding (PPOConfig's default, raw, is the paper's: ``--paper``)."""
PAPER_COMPOSITE_STEPS = PAPER_SETTINGS["composite_max_steps"]
"""The paper measured the composed system with rollouts of at most 200 steps (docs/labyrinth.md,
"Composed-system measurement")."""
OFF = "off"
"""The value of ``--plateau``, ``--restart`` and ``--confidence`` that turns the setting off."""
T = TypeVar("T")
TRAIN_EXIT = ("exit status: 0 met (every certificate the run requires meets the threshold T; with "
              "--confidence off: the prediction does; an --end-to-end-threshold is checked as well, "
              "never instead), 1 not met (infeasible, budget spent, or stopped by --max-iterations: "
              "resume it), 2 bad input, usage, an unreadable file, out of memory or an internal error "
              "(one line; --debug shows its traceback), 130 interrupted (nothing decided; continue with "
              "--resume)")
"""The exit statuses of ``hlm-train`` (and of its plot and export forms: 0 done, 2, 130)."""


def _positive(text: str) -> int:
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found '{text}'") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found {text}")
    return value


def _or_off(kind: Callable[[str], T]) -> Callable[[str], T | str]:
    """argparse type: ``kind``'s value, or ``off`` (the setting's None)."""
    def parse(text: str) -> T | str:
        return OFF if text == OFF else kind(text)

    parse.__name__ = getattr(kind, "__name__", "value")
    return parse


def _setting(args: argparse.Namespace, flag: str, field: str, paper: bool) -> Any:
    """A setting's value: the flag's (``off``: None) if given, else the paper's with ``--paper``
    (where it differs), else this project's default."""
    value = getattr(args, flag)
    if value is not None:
        return None if value == OFF else value
    if paper and field in PAPER_SETTINGS:
        return PAPER_SETTINGS[field]
    return getattr(DEFAULTS, field)


def _horizon(text: str) -> int:
    return 0 if text == "horizon" else _positive(text)


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """The ICRL settings as flags (shared with ``bench/icrl.py``)."""
    g = p.add_argument_group("ICRL")
    d = DEFAULTS
    g.add_argument("--threshold", type=probability_arg, metavar="P",
                   help=f"required task success probability (default: the model file's, else "
                        f"{d.threshold:g})")
    g.add_argument("--seed", type=int, default=d.seed, metavar="S",
                   help=f"seeds everything (default {d.seed})")
    g.add_argument("--workers", type=_positive, default=d.workers, metavar="N",
                   help="parallel ICRL on Ray: train up to N subsystems per iteration at once, one Ray "
                        "task each (N > 1 starts a local Ray cluster on the loopback interface, or "
                        "connects to --ray-address; needs hlm-toolkit[distributed]); default 1, "
                        "Algorithm 1, without Ray")
    g.add_argument("--n-train", type=_positive, default=None, metavar="N",
                   help=f"training steps per iteration (default {d.n_train}; --paper: "
                        f"{PAPER_SETTINGS['n_train']})")
    g.add_argument("--n-max", type=_positive, default=d.n_max, metavar="N",
                   help=f"training budget per subsystem; spent: the subsystem is capped (default {d.n_max})")
    g.add_argument("--rollouts", type=_positive, default=d.n_rollouts, metavar="N",
                   help=f"rollouts per entry state for rollout estimates and certificates (default "
                        f"{d.n_rollouts})")
    g.add_argument("--composite-rollouts", type=_positive, default=None, metavar="N",
                   help="meta-policy rollouts of the composed system per iteration (default: --rollouts)")
    g.add_argument("--composite-steps", type=_positive, default=d.composite_max_steps, metavar="N",
                   help="step limit of one composed rollout in all (default: none, each subsystem runs "
                        f"to its horizon; --paper: {PAPER_COMPOSITE_STEPS}, as the paper measured)")
    g.add_argument("--confidence", type=_or_off(confidence_arg), default=None, metavar="C|off",
                   help="certify the task at confidence C; stop only when the certified bound meets "
                   "it (with rollout estimates C holds for the run: look k gets (1 - C) / (k (k + 1)); "
                   f"with exact estimates the certificate is exact); default {d.confidence:g}; off: stop "
                   "on the prediction; --paper: off")
    g.add_argument("--end-to-end", type=confidence_arg, default=d.end_to_end_confidence, metavar="C",
                   help="also certify the composed system from its measured rollouts every iteration, at "
                        "confidence C for the whole run (default: --confidence on models with regions, "
                        "whose run then stops on it; else none)")
    g.add_argument("--end-to-end-threshold", type=probability_arg, default=d.end_to_end_threshold,
                   metavar="P", help="stop only once the end-to-end certificate also meets P (needs "
                                     "--end-to-end or --confidence)")
    g.add_argument("--bound", choices=("clopper-pearson", "hoeffding"), default=d.bound,
                   help=f"the certificate's bound (default {d.bound})")
    g.add_argument("--estimator", choices=("exact", "rollouts"), default=None,
                   help=f"subsystem estimates: exact values on the known MDP or rollouts (default "
                        f"{d.estimator}; --paper: rollouts)")
    g.add_argument("--keep-best", action=argparse.BooleanOptionalAction, default=None,
                   help="use each subsystem's best-evaluated snapshot (default "
                        f"{'on' if d.keep_best else 'off'}; --paper: off)")
    g.add_argument("--plateau", type=_or_off(_positive), default=None, metavar="K|off",
                   help="cap a subsystem once its estimate gained at most --plateau-tol over K trainings, "
                        "if the task stays feasible without more from it; such caps are lifted, where "
                        f"budget is left, before the run would end infeasible (default {d.plateau_patience}"
                        "; --paper: off, caps only at --n-max)")
    g.add_argument("--plateau-tol", type=float, default=d.plateau_tol, metavar="D",
                   help=f"progress that resets --plateau (default {d.plateau_tol:g})")
    g.add_argument("--plateau-min", type=probability_arg, default=d.plateau_min, metavar="P",
                   help=f"below this best value a subsystem has not learned (for --restart; default "
                        f"{d.plateau_min:g})")
    g.add_argument("--restart", type=_or_off(_positive), default=None, metavar="K|off",
                   help="restart a subsystem's PPO from a fresh network after K trainings that left its "
                        f"best value below --plateau-min (default {d.restart_patience}; --paper: off)")
    g.add_argument("--plateau-restart", action=argparse.BooleanOptionalAction, default=None,
                   help="restart a subsystem's PPO from a fresh network when the run trains it although "
                        "its last --plateau trainings since its start made no progress (its best policy "
                        f"stays in use meanwhile; default {'on' if d.plateau_restart else 'off'}; "
                        "--paper: off)")
    g.add_argument("--optimal-caps", action="store_true", default=d.optimal_caps,
                   help="cap every subsystem at the best value any policy attains on the known MDP")
    g.add_argument("--stochastic", action=argparse.BooleanOptionalAction, default=None,
                   help="evaluate and run sampled actions instead of the policies' modes (default: off; on "
                        "for point-maze, whose physics is deterministic: composed rollouts of a "
                        "deterministic policy from one initial state would all be one trajectory)")
    g.add_argument("--start-from-file", action="store_true", default=d.start_from_file,
                   help="start from the model file's success figures instead of measuring the untrained "
                        "policies")
    g.add_argument("--max-steps", type=_positive, default=d.max_total_steps, metavar="N",
                   help="stop once the subsystems together have trained N steps")
    g.add_argument("--paper", action="store_true",
                   help="the paper's settings: 50 k steps per iteration, caps only at --n-max, no "
                        "restarts, no certificate, raw observations, rollout estimates, the last policy, "
                        f"one environment, {PAPER_COMPOSITE_STEPS}-step composed rollouts (other flags "
                        "still override)")
    t = p.add_argument_group("PPO")
    t.add_argument("--observation", choices=OBSERVATIONS, default=None,
                   help=f"observation encoding (default {OUR_OBSERVATION}; --paper: "
                        f"{PAPER_PPO['observation']})")
    t.add_argument("--n-envs", type=_positive, default=None, metavar="N",
                   help=f"vectorised environments per trainer (default {d.ppo.n_envs}; --paper: "
                        f"{PAPER_PPO['n_envs']})")
    t.add_argument("--reward", choices=("paper", "path", "progress", "sparse"), default="progress",
                   help="subsystem reward on point-maze: 'progress' (the metres gained per step along the "
                        "shortest way to the exit around walls and lava, +100 at the exit, -10,000 in "
                        "lava; default), the paper's (minus the straight-line distance to the exit per "
                        "step, +100 at the exit, -10,000 in lava), 'path' (the paper's with the shortest "
                        "way's length) or 1 at the exit ('sparse')")
    t.add_argument("--normalize", dest="normalize_reward", action=argparse.BooleanOptionalAction,
                   default=None, help="standardise observations and scale rewards by running estimates "
                                      "while training (VecNormalize; default: on for point-maze)")
    t.add_argument("--train-horizon", type=_horizon, default=None, metavar="N|horizon",
                   help="steps per training episode (default: 1600 on the labyrinth, as the paper; the "
                        "subsystem's horizon on the small scenario)")


def config_from_args(args: argparse.Namespace, world: World | ContinuousWorld | EnvAdapter,
                     file_threshold: float | None = None) -> ICRLConfig:
    """The :class:`ICRLConfig` of parsed flags (an adapter without a ``train_horizon`` of its own
    trains on each subsystem's horizon)."""
    paper = bool(args.paper)
    continuous = world.name.split(":")[0] in ("point-maze", "rooms")  # continuous states, no MDP
    ppo = DEFAULTS.ppo
    horizon = args.train_horizon
    ppo = replace(
        ppo,
        observation=args.observation or (PAPER_PPO["observation"] if paper else OUR_OBSERVATION),
        n_envs=args.n_envs or (PAPER_PPO["n_envs"] if paper else ppo.n_envs),
        normalize_reward=continuous if args.normalize_reward is None else args.normalize_reward,
        normalize_observation=continuous if args.normalize_reward is None else args.normalize_reward,
        train_horizon=(getattr(world, "train_horizon", None) if horizon is None
                       else (None if horizon == 0 else horizon)))
    threshold = args.threshold if args.threshold is not None else (
        file_threshold if file_threshold is not None else DEFAULTS.threshold)
    return ICRLConfig(
        threshold=threshold, n_train=_setting(args, "n_train", "n_train", paper), n_max=args.n_max,
        n_rollouts=args.rollouts,
        composite_rollouts=args.composite_rollouts or args.rollouts,
        composite_max_steps=_setting(args, "composite_steps", "composite_max_steps", paper),
        estimator=args.estimator or ("rollouts" if continuous
                                     else _setting(args, "estimator", "estimator", paper)),
        confidence=_setting(args, "confidence", "confidence", paper), end_to_end_confidence=args.end_to_end,
        end_to_end_threshold=args.end_to_end_threshold, bound=args.bound,
        keep_best=_setting(args, "keep_best", "keep_best", paper),
        plateau_patience=_setting(args, "plateau", "plateau_patience", paper), plateau_tol=args.plateau_tol,
        plateau_min=args.plateau_min, restart_patience=_setting(args, "restart", "restart_patience", paper),
        plateau_restart=_setting(args, "plateau_restart", "plateau_restart", paper),
        optimal_caps=args.optimal_caps,
        deterministic=not (continuous if args.stochastic is None else args.stochastic),
        start_from_file=args.start_from_file,
        max_total_steps=args.max_steps, seed=args.seed, workers=args.workers, ppo=ppo)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hlm-train MODEL ...``."""
    p = Parser(
        prog="hlm-train",
        description="Train the subsystems of a model with ICRL (Algorithm 1 of Neary et al., ICAPS "
                    "2022): synthesize subtask specifications, train the subsystem with the largest "
                    "gap, re-estimate, re-plan, measure the composed system; until the task "
                    "threshold is met. 'hlm-train plot RUN' draws a run.",
        epilog=TRAIN_EXIT)
    p.add_argument("model", metavar="MODEL.yaml", help="model file (its success figures are ignored)")
    p.add_argument("--env", default=None, metavar="ENV",
                   help="environment: labyrinth (default), small, a map file of your own gridworld "
                        "(rows of # wall, . floor, L lava, G goal; the model's initial state is the "
                        "start), point-maze (the continuous labyrinth on MuJoCo), point-maze:MAP (any "
                        "map, 1 m cells, with a model in metres), rooms or rooms:blocked (DiRL's 16 "
                        "rooms, every door open or its env-4 doors closed), or your own: FILE.py:NAME or "
                        "module.path:NAME (NAME() returns the EnvAdapter; the current directory is on "
                        "the import path), gym:ID (a toy-text Gymnasium id: FrozenLake-v1, "
                        "CliffWalking-v1, Taxi-v4). The run folder records it; with --resume a spec "
                        "that imports code must be passed again (a run folder never runs code unasked)")
    p.add_argument("--out", required=True, metavar="DIR", help="run folder (log, checkpoints, plots)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint with its saved settings "
                        "(only --max-steps and --max-iterations apply)")
    p.add_argument("--max-iterations", type=_positive, default=None, metavar="K",
                   help="stop after K more iterations (resumable)")
    p.add_argument("--quiet", action="store_true", help="no live display; only the final summary")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="with --workers: a running Ray cluster to use (HOST:PORT or ray://HOST:PORT) "
                        "instead of a local one; every node needs hlm-toolkit installed")
    p.add_argument("--tensorboard", default=None, metavar="DIR",
                   help="log every subsystem's PPO training (Stable-Baselines3's logger, DIR/NAME_1) and "
                        "the ICRL figures per iteration (DIR/icrl) for TensorBoard")
    p.add_argument("--reuse", default=None, metavar="RUN|LIB",
                   help="start every subsystem equal by value (entry, exit, horizon) to one of this "
                        "run's or library's from its stored policy and trainer, the policy measured "
                        "by this run (the library's figures certify nothing here); train only what "
                        "the task still needs (subsystems taken with {from: LIB} are reused anyway)")
    p.add_argument("--accept-env-change", action="store_true",
                   help="reuse a library (--reuse, or {from: LIB} in the model) although it was trained "
                        "on another environment than this one (its recorded fingerprint differs; without "
                        "this flag that is an error): this run measures every reused policy on this "
                        "environment before any of its figures count, as it always does, and the "
                        "library's own figures are marked not comparable")
    add_debug_argument(p)
    add_config_arguments(p)
    return p


def build_export_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hlm-train export RUN --out LIB.yaml``."""
    p = Parser(prog="hlm-train export",
               description="Write a run's subsystem library with copies of its policy and trainer files "
                           "(in LIB.files/ beside it), for use in other tasks' model files.")
    p.add_argument("run", metavar="RUN", help="run folder")
    p.add_argument("--out", required=True, metavar="LIB.yaml", help="the library file to write")
    p.add_argument("--rollouts", type=_positive, default=None, metavar="N",
                   help="also measure N fresh rollouts per entry state of every policy, which "
                        "certificates of new tasks may use (the run's own counts chose its policies, "
                        "so they give estimates only)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="the seed of those rollouts (default: the run's seed)")
    p.add_argument("--subsystems", default=None, metavar="NAME,...",
                   help="export only these subsystems (default: all)")
    p.add_argument("--env", default=None, metavar="SPEC", help=RUN_ENV_HELP)
    p.add_argument("--no-trainers", action="store_true",
                   help="copy the policies only, not the trainers (smaller; a reused subsystem that "
                        "must train further then starts from a fresh network)")
    add_debug_argument(p)
    return p


def build_plot_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hlm-train plot RUN``."""
    p = Parser(prog="hlm-train plot", description="Write a run's figures as PNGs into the run folder.")
    p.add_argument("run", metavar="RUN", help="run folder")
    p.add_argument("--at", default=None, metavar="STEPS,...",
                   help="total steps at which to show the specification table (default: the first "
                        "iteration and the iterations where the synthesized route changes)")
    p.add_argument("--out", default=None, metavar="DIR", help="where to write (default: the run folder)")
    p.add_argument("--trajectories", type=int, default=20, metavar="N",
                   help="a continuous run's maze.png: composed rollouts of the final meta-policy to draw "
                        "(default 20; 0: no maze picture)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="the seed of those rollouts (default: the run's seed)")
    p.add_argument("--env", default=None, metavar="SPEC",
                   help="checked against the run's --env if given (the figures read only the log and the "
                        "run's copy of the model file, and import nothing)")
    add_debug_argument(p)
    return p


def reused_line(run: ICRLRun) -> str:
    """The reused subsystems, each with the value this run measured on the policy it loaded and,
    for comparison only, the library's own figure (which certifies nothing here)."""
    first = run.history[0]
    parts = []
    for n, r in run.reused.items():
        part = f"{n} ({r.name} of {r.library}, measured by this run {first.estimates[n]:.4f}"
        if r.library_value is not None:
            other = ", from another environment" if r.library in run.env_changed else ""
            part += f"; the library's figure {r.library_value:.4f}{other}, not used"
        parts.append(part + ")")
    line = "reused: " + ", ".join(parts)
    return line + (f"\n{first.message}" if run.env_changed and first.message else "")


def env_flag(run: ICRLRun) -> str:
    """`` --env SPEC`` where continuing ``run`` needs it (it was made from code), else ""."""
    from learning.adapters.user_env import code_spec

    spec = run.env_spec
    made = code_spec(spec) if spec is not None else None
    return f" --env {spec}" if made is not None and made.imports_code else ""


def _train(argv: Sequence[str]) -> int:
    import torch

    from hlm.io import load_model
    from learning.adapters.worlds import ContinuousWorld, get_world
    from learning.icrl.library import library_of
    from learning.icrl.loop import ICRLRun

    torch.set_num_threads(1)
    args = build_parser().parse_args(argv)
    display = None if args.quiet else LiveDisplay()
    if args.resume:
        if args.reuse is not None:
            raise UsageError("--reuse starts a run; a resumed run reuses what it reused when it started")
        if args.accept_env_change:
            raise UsageError("--accept-env-change starts a run: a resumed run's figures were measured on "
                             "the environment it started on; to use its policies on another, start a new "
                             f"run with --reuse {args.out} --accept-env-change")
        run = ICRLRun.resume(args.out, max_total_steps=args.max_steps, env=args.env)
        if args.workers != DEFAULTS.workers and args.workers != run.config.workers:
            raise UsageError(f"--workers: the run was started with --workers {run.config.workers}, which "
                             "decides which subsystems train together; a resume keeps it")
    else:
        spec = load_model(args.model)
        env = DEFAULT_ENV if args.env is None else args.env
        world = get_world(env, spec.initial, spec)
        if isinstance(world, ContinuousWorld):
            world = replace(world, reward=args.reward)
        config = config_from_args(args, world, spec.threshold)
        reuse = None if args.reuse is None else library_of(args.reuse)
        run = ICRLRun.start(args.out, args.model, world, config, reporter=display, reuse=reuse,
                            accept_env_change=args.accept_env_change, env=env)
        if run.reused:
            print(reused_line(run), file=sys.stderr if display else sys.stdout)
    if args.ray_address is not None and run.config.workers == 1:
        raise UsageError("--ray-address needs --workers N with N > 1")
    if run.config.workers > 1:
        from learning.distributed.ray_pool import RayPool

        run.pool = RayPool(run.config.workers, args.ray_address)
        print(f"parallel ICRL: up to {run.config.workers} subsystems per iteration on Ray "
              f"({'cluster ' + args.ray_address if args.ray_address else 'local, loopback'}; started in "
              f"{run.pool.startup_seconds:.1f} s)", file=sys.stderr if display else sys.stdout)
        if args.ray_address is None:
            print("note: Ray's services listen on every network interface of this machine; to keep "
                  "them private run hlm-train in a loopback-only namespace (unshare -n) or behind a "
                  "firewall (README, 'Many cores, many machines')", file=sys.stderr)
    board = None
    if args.tensorboard is not None:
        from learning.icrl.tensorboard import TensorBoardLog

        run.tensorboard = str(Path(args.tensorboard).resolve())
        board = TensorBoardLog(run.tensorboard, display)
    try:
        status = run.run(display if board is None else board, max_iterations=args.max_iterations)
    finally:
        if run.pool is not None:
            run.pool.close()
        if board is not None:
            board.close()
    last = run.history[-1].to_json()
    for line in run.summary(resume=f"hlm-train {args.model} --out {args.out} --resume{env_flag(run)}",
                            limit="--max-iterations"):
        print(line)
    checks = last.get("checks")
    met = status == "met" and (checks is None or all(c["holds"] for c in checks))
    return EXIT_MET if met else EXIT_NOT_MET


def _plot(argv: Sequence[str]) -> int:
    from learning.plots.figures import plot_run

    args = build_plot_parser().parse_args(argv)
    at = None
    if args.at:
        try:
            at = [int(float(x)) for x in args.at.split(",") if x.strip()]
        except ValueError:
            raise UsageError(f"--at: expected step counts separated by commas, found '{args.at}'") from None
    for flag, value in (("--trajectories", args.trajectories), ("--seed", args.seed)):
        if value is not None and value < 0:
            raise UsageError(f"{flag}: expected an integer >= 0, found {value}")
    if args.env is not None:  # nothing is imported: only a different spec is refused
        from learning.adapters.user_env import spec_to_load
        from learning.runs.run_folder import RunFolder

        saved = RunFolder(args.run).load()
        spec_to_load(args.run, saved.env, args.env, saved.env_file)
    for path in plot_run(args.run, out=args.out, at=at, trajectories=args.trajectories, seed=args.seed):
        print(path)
    return EXIT_MET


def _export(argv: Sequence[str]) -> int:
    import torch

    from learning.icrl.library import export_library
    from learning.icrl.loop import ICRLRun

    torch.set_num_threads(1)
    args = build_export_parser().parse_args(argv)
    run = ICRLRun.resume(args.run, read_only=True, env=args.env)
    names = None if args.subsystems is None else [n.strip() for n in args.subsystems.split(",") if n.strip()]
    unknown = [n for n in names or () if n not in run.progress]
    if unknown:
        raise UsageError(f"--subsystems: the run has no subsystem {', '.join(unknown)}")
    library = run.library(rollouts=args.rollouts, seed=args.seed, only=names)
    out = export_library(library, args.out, trainers=not args.no_trainers)
    print(f"{out}: {len(library.subsystems)} subsystems, files in {out.stem}.files/")
    return EXIT_MET


def main(argv: Sequence[str] | None = None) -> int:
    """The ``hlm-train`` command; returns the exit status (:func:`hlm_cli.common.guarded`)."""
    args = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        if args and args[0] == "plot":
            return _plot(args[1:])
        if args and args[0] == "export":
            return _export(args[1:])
        return _train(args)

    return guarded("hlm-train", args, body,
                   interrupted="interrupted: nothing was decided; continue with --resume (the iteration "
                               "in progress is lost)")


if __name__ == "__main__":
    sys.exit(main())
