"""Our task values against PRISM's own LTL model checking of the exported models, where PRISM is
installed (the ``prism`` command on PATH, or the executable named by ``HLM_PRISM``).

PRISM builds the product with a deterministic automaton of the formula itself; its result for
``Pmax=? [ FORMULA ]`` on the export must equal ours to 1e-6 (PRISM's iterative methods stop on
a relative change of 1e-6 by default; ``-epsilon 1e-10`` tightens that).
"""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("spot", reason="needs Spot: pip install 'hlm-toolkit[ltl]'")

from hlm.io import parse_model
from hlm.labelled import build_labelled_hlm
from verification.prism import labelled_to_prism
from verification.product import build_product, check_task

from .test_ltl import _co_safe_formulas, _random_model

PRISM = os.environ.get("HLM_PRISM") or shutil.which("prism")
RESULT = re.compile(r"^Result: ([0-9.eE+-]+)", re.MULTILINE)


def prism_value(model: Path, props: Path) -> float:
    """PRISM's result for the first property of ``props`` on ``model``."""
    assert PRISM is not None
    done = subprocess.run([PRISM, str(model), str(props), "-prop", "1", "-epsilon", "1e-10"],
                          capture_output=True, text=True, timeout=300, check=False)
    found = RESULT.search(done.stdout)
    assert done.returncode == 0 and found, done.stdout[-2000:] + done.stderr[-2000:]
    return float(found.group(1))


@pytest.mark.skipif(PRISM is None, reason="PRISM is not installed (put prism on PATH or set HLM_PRISM)")
def test_the_product_agrees_with_prism_on_random_models_and_formulas(tmp_path: Path) -> None:
    rng = random.Random(31)
    pairs = 0
    for k, f in enumerate(_co_safe_formulas(40, seed=31)):
        hlm = build_labelled_hlm(parse_model(_random_model(rng, f)))
        values = hlm.written_estimates()
        ours = check_task(build_product(hlm), values).value
        model, props = labelled_to_prism(hlm, values).write(tmp_path / f"m{k}.prism")
        theirs = prism_value(model, props)
        assert abs(ours - theirs) <= 1e-6, (f, ours, theirs)
        pairs += 1
    assert pairs == 40
