"""learning.training.train: the paper's hyperparameters reach Stable-Baselines3, steps are counted exactly,
seeds reproduce parameters, zips round-trip, snapshots are frozen copies, the policy's two
versions agree with SB3 and with their rollouts, and a short run learns a short subtask. The
slow test trains subsystem c0 to the paper's 0.95."""

from __future__ import annotations

import copy
import math
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("minigrid", reason="needs minigrid: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

import torch
from stable_baselines3 import PPO

from hlm.errors import ParameterError
from learning.core.tasks import SubsystemTask
from learning.envs.labyrinth import (
    LAYOUT,
    SUBSYSTEMS,
    FastLabyrinthEnv,
    LabyrinthEnv,
    index_state,
    labyrinth_mdp,
    labyrinth_observer,
    observation_table,
    transition_table,
)
from learning.estimation.estimate import StatePolicy, exact_values, rollout_counts
from learning.training.train import (
    BestSnapshot,
    PPOConfig,
    SB3Policy,
    SB3PPOTrainer,
    Trainer,
)

NEAR = SubsystemTask("near", ((1, 1, 0),), ((3, 1, 0),), horizon=8)
"""Two steps east of the start; the untrained policy succeeds with probability about 0.23."""
LIVE = [index_state(s) for s in np.flatnonzero(transition_table().walkable & ~transition_table().failure)]

LABYRINTH_MDP = labyrinth_mdp()
"""The labyrinth's MDP, built once for the module."""


def on_labyrinth(observation: str = "raw", env: Any = FastLabyrinthEnv) -> dict[str, Any]:
    """The labyrinth (table implementation unless ``env``) in one encoding, for the trainer."""
    return {"env_factory": lambda: env(observation=observation), "observe": labyrinth_observer(observation)}


def labyrinth_trainer(task: SubsystemTask, config: PPOConfig | None = None, **env: Any) -> SB3PPOTrainer:
    """A trainer on the labyrinth in the configuration's encoding."""
    config = PPOConfig() if config is None else config
    return SB3PPOTrainer(task, config, **{**on_labyrinth(config.observation), **env})


def params(trainer: SB3PPOTrainer) -> list[torch.Tensor]:
    return [p.detach().clone() for p in trainer.model.policy.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_defaults_are_the_papers_hyperparameters() -> None:
    config = PPOConfig()
    paper = {"learning_rate": 2.5e-4, "steps_per_update": 512, "batch_size": 64, "n_epochs": 10,
             "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2, "vf_coef": 0.5, "max_grad_norm": 0.5,
             "ent_coef": 0.0, "observation": "raw", "train_horizon": 1600, "net_arch": (64, 64)}
    assert {k: getattr(config, k) for k in paper} == paper
    assert (config.n_envs, config.device) == (4, "cpu")


def test_the_model_gets_the_configuration() -> None:
    trainer = labyrinth_trainer(SUBSYSTEMS["c0"], PPOConfig(seed=3))
    model = trainer.model
    assert torch.get_num_threads() == 1
    assert model.n_envs == 4 and model.n_steps == 128 and model.n_steps * model.n_envs == 512
    assert (model.batch_size, model.n_epochs, model.gamma, model.gae_lambda) == (64, 10, 0.99, 0.95)
    assert (model.ent_coef, model.vf_coef, model.max_grad_norm) == (0.0, 0.5, 0.5)
    assert model.learning_rate == 2.5e-4 and model.clip_range(1.0) == 0.2
    assert model.device.type == "cpu" and model.seed == 3
    for net in (model.policy.mlp_extractor.policy_net, model.policy.mlp_extractor.value_net):
        assert [m.out_features for m in net if isinstance(m, torch.nn.Linear)] == [64, 64]
    horizons = trainer.vec_env.get_attr("horizon")
    assert horizons == [1600] * 4
    assert trainer.vec_env.get_attr("entry_states") == [((1, 1, 0),)] * 4
    trainer = labyrinth_trainer(NEAR, PPOConfig(train_horizon=None, n_envs=2))
    assert trainer.vec_env.get_attr("horizon") == [8, 8]


def test_config_validation_reports_every_problem() -> None:
    with pytest.raises(ParameterError) as info:
        PPOConfig(steps_per_update=500, n_envs=3, gamma=1.5, observation="pixels", train_horizon=0,
                  net_arch=(), learning_rate=-1.0)
    message = str(info.value)
    for part in ("steps_per_update (500) must be a multiple of n_envs (3)",
                 "gamma must be in [0, 1], found 1.5",
                 "observation must be one of raw, onehot, multidiscrete, view, found 'pixels'",
                 "train_horizon must be a positive integer or None, found 0",
                 "net_arch must be a non-empty tuple of positive integers, found ()",
                 "learning_rate must be a positive number, found -1.0"):
        assert part in message


def test_train_counts_steps_and_rounds_up_to_whole_updates() -> None:
    trainer = labyrinth_trainer(NEAR, PPOConfig(seed=0, n_envs=2))
    assert trainer.steps_done == 0
    trainer.train(600)
    assert trainer.steps_done == 1024
    trainer.train(512)
    assert trainer.steps_done == 1536
    with pytest.raises(ParameterError, match="steps must be a positive integer, found 0"):
        trainer.train(0)


def test_same_seed_same_parameters_and_other_seed_other_parameters() -> None:
    runs = []
    for seed in (5, 5, 6):
        trainer = labyrinth_trainer(SUBSYSTEMS["c9"], PPOConfig(seed=seed))
        trainer.train(512)
        trainer.train(512)  # two chunks: the continuation is reproducible too
        runs.append(params(trainer))
    assert same(runs[0], runs[1])
    assert not same(runs[0], runs[2])


def test_policy_agrees_with_sb3_predict_and_is_a_state_policy() -> None:
    for observation in ("raw", "onehot", "multidiscrete"):
        trainer = labyrinth_trainer(SUBSYSTEMS["c4"], PPOConfig(seed=1, observation=observation, n_envs=1))
        trainer.train(512)
        policy = trainer.policy
        assert isinstance(policy, StatePolicy) and policy.n_actions == 3
        probs = policy.action_probs(LIVE)
        actions = policy.actions(LIVE)
        assert probs.shape == (len(LIVE), 3) and probs.dtype == np.float64
        assert np.allclose(probs.sum(axis=1), 1.0, atol=1e-12)
        assert np.array_equal(actions, probs.argmax(axis=1))
        _, table = observation_table(observation)
        obs = table[[s for s in range(len(table)) if index_state(s) in set(LIVE)]]
        predicted, _ = trainer.model.predict(obs, deterministic=True)
        assert np.array_equal(actions, predicted)
        assert policy.action(LIVE[7]) == actions[7]
        torch_probs = trainer.model.policy.get_distribution(trainer.model.policy.obs_to_tensor(obs)[0])
        assert np.allclose(probs, torch_probs.distribution.probs.detach().numpy(), atol=1e-6)


def test_a_short_run_learns_a_short_subtask() -> None:
    trainer = labyrinth_trainer(NEAR, PPOConfig(seed=0, train_horizon=None))
    before = exact_values(trainer.policy, NEAR, LABYRINTH_MDP, deterministic=False).value
    trainer.train(3072)
    after = exact_values(trainer.policy, NEAR, LABYRINTH_MDP, deterministic=False).value
    assert before < 0.3 and after > 0.8, (before, after)
    assert exact_values(trainer.policy, NEAR, LABYRINTH_MDP).value > 0.9
    assert trainer.recent_success_rate is not None and trainer.recent_success_rate > 0.5


def test_rollouts_of_a_trained_policy_match_its_exact_values() -> None:
    trainer = labyrinth_trainer(NEAR, PPOConfig(seed=2, train_horizon=None))
    trainer.train(1024)
    for deterministic in (True, False):
        value = exact_values(trainer.policy, NEAR, LABYRINTH_MDP, deterministic=deterministic).value
        (counts,) = rollout_counts(trainer.policy, NEAR, 3000, seed=9, deterministic=deterministic,
                                   layout=LAYOUT)
        se = math.sqrt(max(value * (1 - value), 1e-4) / counts.trials)
        assert abs(counts.success_rate - value) <= 4 * se, (deterministic, counts, value)


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    config = PPOConfig(seed=4, observation="onehot", n_envs=2, train_horizon=50, net_arch=(32,))
    trainer = labyrinth_trainer(SUBSYSTEMS["c5"], config)
    trainer.train(512)
    path = tmp_path / "c5.zip"
    trainer.save(path)
    assert zipfile.is_zipfile(path)
    loaded = SB3PPOTrainer.load(path, **on_labyrinth("onehot"))
    assert loaded.config == config
    assert loaded.subsystem == SubsystemTask("c5", ((5, 10, 1),), ((3, 15, 1),), 100)
    assert loaded.steps_done == 512
    assert np.array_equal(loaded.policy.actions(LIVE), trainer.policy.actions(LIVE))
    assert np.array_equal(loaded.policy.action_probs(LIVE), trainer.policy.action_probs(LIVE))
    assert same(params(loaded), params(trainer))
    loaded.train(100)
    assert loaded.steps_done == 1024
    assert loaded.vec_env.get_attr("horizon") == [50, 50]


def test_load_rejects_a_zip_it_did_not_write(tmp_path: Path) -> None:
    PPO("MlpPolicy", FastLabyrinthEnv(), n_steps=64, batch_size=64, device="cpu").save(tmp_path / "plain.zip")
    with pytest.raises(ParameterError, match=re.escape("not a zip written by SB3PPOTrainer.save")):
        SB3PPOTrainer.load(tmp_path / "plain.zip", **on_labyrinth())


def test_snapshots_are_frozen_and_restorable(tmp_path: Path) -> None:
    trainer: Trainer = labyrinth_trainer(SUBSYSTEMS["c9"], PPOConfig(seed=7))
    assert isinstance(trainer, SB3PPOTrainer)
    trainer.train(512)
    snap = trainer.snapshot()
    at_snap = params(trainer)
    probs_at_snap = snap.policy.action_probs(LIVE)
    trainer.train(1024)
    assert snap.steps == 512 and trainer.steps_done == 1536
    assert not same(params(trainer), at_snap)
    assert np.array_equal(snap.policy.action_probs(LIVE), probs_at_snap)
    latest = params(trainer)
    trainer.save(tmp_path / "best.zip", snapshot=snap)
    assert same(params(trainer), latest)  # saving a snapshot leaves the trainer as it was
    assert same(params(SB3PPOTrainer.load(tmp_path / "best.zip", **on_labyrinth())), at_snap)
    trainer.restore(snap)
    assert same(params(trainer), at_snap) and trainer.steps_done == 1536
    opt = trainer.model.policy.optimizer.state_dict()["state"]
    snap_opt = copy.deepcopy(snap.policy.net.optimizer.state_dict()["state"])  # type: ignore[attr-defined]
    assert all(torch.equal(opt[k]["exp_avg"], snap_opt[k]["exp_avg"]) for k in opt)


def test_best_snapshot_keeps_the_best_offer() -> None:
    trainer = labyrinth_trainer(SUBSYSTEMS["c9"], PPOConfig(seed=0, n_envs=1))
    best = BestSnapshot()
    assert best.offer(trainer, 0.5) and best.snapshot is not None and best.snapshot.steps == 0
    trainer.train(512)
    assert not best.offer(trainer, 0.4) and best.snapshot.steps == 0
    assert best.offer(trainer, 0.6) and best.snapshot.steps == 512 and best.value == 0.6


def test_other_environments_and_observers() -> None:
    trainer = labyrinth_trainer(SUBSYSTEMS["c9"], PPOConfig(seed=0, n_envs=2), env_factory=LabyrinthEnv)
    trainer.train(256)
    assert trainer.steps_done == 512
    assert isinstance(trainer.policy, SB3Policy)
    message = "the observer disagrees with the environment at (3, 15, 1)"
    with pytest.raises(ParameterError, match=re.escape(message)):
        labyrinth_trainer(SUBSYSTEMS["c9"], PPOConfig(observation="raw"),
                          observe=labyrinth_observer("onehot"))
    with pytest.raises(ParameterError, match="invalid subtask"):
        labyrinth_trainer(SubsystemTask("bad", ((3, 7, 0),), ((3, 5, 0),), 10))
    with pytest.raises(ParameterError, match="SB3PPOTrainer needs an environment"):
        SB3PPOTrainer(SUBSYSTEMS["c9"], PPOConfig())


@pytest.mark.slow
def test_c0_reaches_the_papers_095_within_60k_steps() -> None:
    """The issue measured 40-50 k steps; this seed reached 0.97 at 36 k (about 40 s here)."""
    c0 = SUBSYSTEMS["c0"]
    trainer = labyrinth_trainer(c0, PPOConfig(seed=0))
    best = BestSnapshot()
    while trainer.steps_done < 60_000 and (best.value or 0.0) < 0.95:
        trainer.train(5120)
        best.offer(trainer, exact_values(trainer.policy, c0, LABYRINTH_MDP).value)
    assert best.snapshot is not None and best.value is not None
    assert best.value >= 0.95, (best.value, trainer.steps_done)
    (counts,) = rollout_counts(best.snapshot.policy, c0, 300, seed=0, layout=LAYOUT)
    assert counts.success_rate > 0.9
