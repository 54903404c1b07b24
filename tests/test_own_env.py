"""docs/environments.md, "Your own environment": the FrozenLake example runs ICRL to a certified threshold.

The example's code block is read from docs/environments.md's section "Your own environment", must be
examples/frozen_lake.py verbatim, and runs as written in a temporary folder holding
models/frozen_lake.yaml. Its run must meet the threshold with an exact certificate that holds,
and the composed system's measured success must agree with the prediction within the
measurement's 99% interval. Reference facts: the optima
the model file's comment gives, from an independent finite-horizon value iteration on the MDP.
About 20-30 s on one core.
"""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

from hlm.io import load_model
from learning.core.tasks import subsystem_tasks
from tests.conftest import MODELS, ROOT
from verification.whitebox import ExplicitMDP

SECTION = "Your own environment"
MODEL = MODELS / "frozen_lake.yaml"
OPTIMA = {"a": 0.9803, "b": 0.8457, "c": 0.9240}
"""Each subsystem's best value within its horizon, as models/frozen_lake.yaml's comment gives it."""


def section_code() -> str:
    """The first Python block under the heading of the section in docs/environments.md."""
    heading = re.compile(rf"^#+ {SECTION}\s*$", re.M)
    text = (ROOT / "docs" / "environments.md").read_text()
    found = heading.search(text)
    assert found, f"docs/environments.md has no section '{SECTION}'"
    block = re.search(r"^```python\n(.*?)^```", text[found.end():], re.S | re.M)
    assert block, f"docs/environments.md: no Python block in the section '{SECTION}'"
    return block.group(1)


def optimum(mdp: ExplicitMDP, entry: Any, exit_state: Any, horizon: int) -> float:
    """max over policies of P(reach ``exit_state`` from ``entry`` within ``horizon`` steps)."""
    rows = mdp.mdp.row_group
    acting = np.flatnonzero(np.diff(rows) > 0)
    goal = mdp.index[exit_state]
    acting = acting[acting != goal]
    v = np.zeros(mdp.n_states)
    v[goal] = 1.0
    for _ in range(horizon):
        q = mdp.mdp.matrix @ v
        v[acting] = [q[rows[s]:rows[s + 1]].max() for s in acting]
    return float(v[mdp.index[entry]])


def test_readme_block_is_the_example() -> None:
    code = section_code()
    assert code == (ROOT / "examples" / "frozen_lake.py").read_text()
    assert len(code.splitlines()) <= 40


def test_frozen_lake_example_meets_its_threshold(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "models").mkdir()
    shutil.copy(MODEL, tmp_path / "models" / MODEL.name)
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, Any] = {"__name__": "__main__"}
    exec(compile(section_code(), SECTION, "exec"), namespace)
    run, config = namespace["run"], namespace["config"]
    last = run.history[-1]

    assert run.status == "met" and last.status == "met"
    cert = last.certificate
    assert cert is not None and cert.kind == "exact" and cert.holds
    assert config.threshold <= cert.value <= last.predicted + 1e-12
    assert cert.route == last.route == ("a", "b", "c")
    # Theorem 1 on a chain of one-state conditions: the product of the exact values
    assert cert.value == pytest.approx(math.prod(last.estimates.values()), rel=1e-5)
    lo, hi = last.measured.ci99
    assert lo <= last.predicted <= hi, (last.predicted, last.measured)
    assert last.measured.trials == config.composite_rollouts
    assert (tmp_path / "runs" / "frozen_lake" / "state.json").exists()
    captured = capsys.readouterr()
    printed = captured.out  # run.summary(): hlm-train's closing lines
    assert printed.startswith("met: after ") and printed.count("\n") >= 5
    assert "\ncertificate: P(task) >= " in printed and "\nmet: certificate P(task) >= " in printed
    assert printed.rstrip().endswith("log: runs/frozen_lake/log.jsonl")
    # the live display (LiveDisplay on stderr): a line per iteration, 0 to the last
    lines = [x for x in captured.err.replace("\r", "\n").splitlines()
             if x.startswith("iteration ") and " | total " in x]
    assert [int(x.split()[1]) for x in lines] == list(range(last.iteration + 1))
    assert config.max_total_steps is not None and last.total_steps <= config.max_total_steps

    # every learned value lies below the optimum within its horizon, and the optima are the model's
    mdp = namespace["lake"].explicit_mdp()
    bests = []
    for task in subsystem_tasks(load_model(str(MODEL))):
        (entry,), (exit_state,) = task.entry_states, task.exit_states
        best = optimum(mdp, entry, exit_state, task.horizon)
        assert round(best, 4) == OPTIMA[task.name]
        assert last.estimates[task.name] <= best + 1e-9
        bests.append(best)
    assert round(math.prod(bests), 4) == 0.7660 > config.threshold
