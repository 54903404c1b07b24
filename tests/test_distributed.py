"""Parallel ICRL on Ray (``--workers N``): repeatable, resumable, retried, the same on one node or two.

Ray's core services (2.61, measured) listen on every interface of the machine, whatever node
address they are given, and this project starts no network service outside the loopback
interface. So the Ray tests run in a network namespace of their own that has only a loopback
interface (``unshare -n``): ``test_ray_scenarios_in_a_loopback_only_namespace`` runs this file's
``test_inner_*`` tests there in a subprocess, and they skip anywhere else. Where ``unshare -n`` is
not allowed (no CAP_SYS_ADMIN) or Ray is not installed, they are skipped, and say why.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from .conftest import MODELS, ROOT

SMALL = str(MODELS / "small_labyrinth.yaml")
ARGS = [SMALL, "--env", "small", "--n-train", "1024", "--n-max", "4096", "--rollouts", "20", "--seed", "4",
        "--quiet", "--workers", "2"]
INNER = os.environ.get("HLM_LOOPBACK_NAMESPACE") == "1"
VOLATILE = ("wall_time", "timings")


def _has_ray() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def _can_unshare() -> bool:
    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


def strip(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in records]


def test_without_workers_nothing_imports_ray(tmp_path: Path) -> None:
    code = ("import sys; from hlm_cli.train import main; "
            f"status = main({[*ARGS[:-2], '--max-iterations', '1', '--out', str(tmp_path / 'r')]!r}); "
            "print(status, 'ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.stdout.split()[-2:] == ["1", "False"], out.stderr[-2000:]


def test_largest_gaps_extend_the_paper_rule() -> None:
    from hlm.build import build_hlm
    from hlm.io import load_model
    from verification.synthesis import synthesize

    hlm = build_hlm(load_model(MODELS / "labyrinth_1e6_steps.yaml"))
    result = synthesize(hlm, 0.95)
    gaps = result.largest_gaps(3)
    assert gaps[0] == result.largest_gap()
    assert [g for _, g in gaps] == sorted((g for _, g in gaps), reverse=True) and all(g > 0 for _, g in gaps)
    assert {n for n, _ in gaps} <= set(result.route)


def test_idle_workers_train_route_subsystems_that_can_still_improve() -> None:
    from hlm.build import build_hlm
    from hlm.io import load_model
    from verification.synthesis import SynthesisProblem, synthesize

    hlm = build_hlm(load_model(MODELS / "labyrinth.yaml"))
    estimates = {n: 0.0 for n in hlm.subsystems} | {"c0": 0.99, "c4": 0.2, "c5": 0.999, "c9": 1.0}
    problem = SynthesisProblem.from_model(hlm, 0.95, estimates=estimates)
    result = synthesize(hlm, 0.95, problem=problem)
    assert result.route == ("c0", "c4", "c5", "c9")
    # min sum p s.t. the route's product meets 0.95 and p >= estimates: only c4 rises
    assert result.spec_of("c4") == pytest.approx(0.95 / (0.99 * 0.999), abs=1e-9)
    assert result.largest_gaps(3) == [("c4", pytest.approx(0.95 / (0.99 * 0.999) - 0.2, abs=1e-9))]
    assert result.training_picks(1) == result.largest_gaps(1)  # Algorithm 1 is unchanged
    # the fill: most room first (c0 0.01, then c5 0.001); c9 is at 1 and has none
    names = [n for n, _ in result.training_picks(4)]
    assert names == ["c4", "c0", "c5"]
    assert [g for _, g in result.training_picks(3)[1:]] == [pytest.approx(0.0, abs=1e-9)] * 2
    met = synthesize(hlm, 0.95, problem=SynthesisProblem.from_model(
        hlm, 0.95, estimates=estimates | {"c4": 0.97}))
    assert met.training_picks(2) == []  # the lower bounds meet the threshold: nothing to train


@pytest.mark.skipif(INNER, reason="the outer test")
def test_ray_scenarios_in_a_loopback_only_namespace() -> None:
    if not _has_ray():
        pytest.skip("needs Ray: pip install 'hlm-toolkit[distributed]'")
    if not _can_unshare():
        pytest.skip("needs 'unshare -n' (a network namespace with only loopback) to keep Ray's listeners "
                    "off the machine's interfaces")
    env = {**os.environ, "HLM_LOOPBACK_NAMESPACE": "1"}
    cmd = (f"ip link set lo up && {sys.executable} -m pytest -q -p no:cacheprovider "
           f"{Path(__file__).relative_to(ROOT)} -k inner")
    out = subprocess.run(["unshare", "-n", "sh", "-c", cmd], capture_output=True, text=True, cwd=ROOT,
                         env=env, timeout=900)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "6 passed" in out.stdout, out.stdout[-2000:]


inner = pytest.mark.skipif(not INNER, reason="runs inside test_ray_scenarios_in_a_loopback_only_namespace")


@pytest.fixture(scope="module")
def ray_session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A local Ray cluster of 2 CPUs for the module; a fault marker that, once deleted, kills one job."""
    from learning.distributed.ray_pool import RayPool
    from learning.training.jobs import FAULT_ONCE

    marker = tmp_path_factory.mktemp("fault") / "marker"
    marker.write_text("disarmed\n")
    os.environ[FAULT_ONCE] = str(marker)  # the workers inherit it
    pool = RayPool(2)
    assert pool.owned and pool.startup_seconds < 10
    yield marker
    pool.close()


@pytest.fixture(scope="module")
def whole(ray_session: Path, tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    from hlm_cli.train import main
    from learning.runs.run_folder import read_log

    out = tmp_path_factory.mktemp("whole") / "run"
    assert main([*ARGS, "--out", str(out), "--max-iterations", "3"]) == 1
    return read_log(out)


@inner
def test_inner_a_parallel_run_repeats_itself(whole: list[dict[str, Any]], tmp_path: Path) -> None:
    from hlm_cli.train import main
    from learning.runs.run_folder import read_log

    assert main([*ARGS, "--out", str(tmp_path / "again"), "--max-iterations", "3"]) == 1
    assert strip(read_log(tmp_path / "again")) == strip(whole)
    trained = [r for r in whole if r["trained"] is not None]
    assert trained and all(len(r["trained_together"]) == 2 for r in trained)
    assert all(r["variant"] == "parallel ICRL, up to 2 subsystems per iteration" for r in whole[1:])
    assert whole[1]["total_steps"] == 2 * 1024


@inner
def test_inner_a_killed_worker_is_retried(whole: list[dict[str, Any]], ray_session: Path,
                                          tmp_path: Path) -> None:
    from hlm_cli.train import main
    from learning.runs.run_folder import read_log

    ray_session.unlink()  # armed: the next job kills its worker process once
    assert main([*ARGS, "--out", str(tmp_path / "faulty"), "--max-iterations", "3"]) == 1
    assert ray_session.read_text() == "killed once\n"
    assert strip(read_log(tmp_path / "faulty")) == strip(whole)


@inner
def test_inner_resume_after_a_stop_and_after_a_kill(whole: list[dict[str, Any]], tmp_path: Path) -> None:
    from hlm_cli.train import main
    from learning.runs.run_folder import read_log

    split = tmp_path / "split"
    assert main([*ARGS, "--out", str(split), "--max-iterations", "1"]) == 1
    assert main([SMALL, "--out", str(split), "--resume", "--max-iterations", "2", "--quiet"]) == 1
    assert strip(read_log(split)) == strip(whole)
    # a driver killed (SIGKILL, with its own Ray processes) in its third iteration resumes here
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "hlm_cli.train", *ARGS, "--out", str(killed),
                             "--max-iterations", "3"], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = killed / "log.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 3):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 3 <= len(log.read_text().splitlines()) <= 4
    done = len(log.read_text().splitlines()) - 1
    if done < 3:
        assert main([SMALL, "--out", str(killed), "--resume", "--max-iterations", str(3 - done),
                     "--quiet"]) == 1
    assert strip(read_log(killed)) == strip(whole)


@inner
def test_inner_tensorboard_logs_ppo_and_icrl(ray_session: Path, tmp_path: Path) -> None:
    from hlm_cli.train import main

    board = tmp_path / "tb"
    assert main([*ARGS, "--out", str(tmp_path / "tb_run"), "--max-iterations", "1",
                 "--tensorboard", str(board)]) == 1
    assert any((board / "icrl").glob("events.out.tfevents.*"))
    ppo = [p for p in board.iterdir() if p.name != "icrl"]
    assert len(ppo) == 2 and all(any(p.glob("events.out.tfevents.*")) for p in ppo)


@inner
def test_inner_two_nodes_give_the_results_of_one(whole: list[dict[str, Any]], tmp_path: Path) -> None:
    """Last in the module: replaces the module's local cluster by a 2-node one (1 CPU each)."""
    import ray
    import ray._private.ray_constants as ray_constants
    from ray.cluster_utils import Cluster

    from hlm_cli.train import main
    from learning.runs.run_folder import read_log

    ray.shutdown()
    # Ray would turn the loopback address into the machine's outside one, where nothing listens here
    ray_constants.ENABLE_RAY_CLUSTER = False
    cluster = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "node_ip_address": "127.0.0.1", "include_dashboard": False})
    cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
    try:
        ray.init(address=cluster.address, log_to_driver=False, _node_ip_address="127.0.0.1")
        assert len([n for n in ray.nodes() if n["Alive"]]) == 2
        assert main([*ARGS, "--out", str(tmp_path / "two"), "--max-iterations", "3"]) == 1
        assert strip(read_log(tmp_path / "two")) == strip(whole)
        assert json.loads((tmp_path / "two" / "state.json").read_text())["config"]["workers"] == 2
    finally:
        ray.shutdown()
        cluster.shutdown()


@inner
def test_inner_ones_own_environment_from_a_file_trains_on_workers(ray_session: Path, tmp_path: Path) -> None:
    """--env FILE.py:NAME with --workers: the workers cannot import the file's module, so its functions
    travel by value (learning.adapters.user_env.loaded_modules); before, the first job failed with
    "No module named 'hlm_env_keydoor'"."""
    from hlm_cli.train import main
    from learning.runs.run_folder import read_log

    out = tmp_path / "keydoor"
    assert main([str(MODELS / "keydoor.yaml"), "--env", str(ROOT / "examples" / "keydoor.py") + ":adapter",
                 "--workers", "2", "--n-train", "1024", "--max-iterations", "1", "--quiet", "--seed", "3",
                 "--out", str(out)]) == 1
    last = read_log(out)[-1]
    assert last["total_steps"] == 2 * 1024 and len(last["trained_together"]) == 2
