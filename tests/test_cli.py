"""hlm-check end to end: exit codes, text and JSON output, export, Storm cross-check."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hlm_cli.check import main
from tests.conftest import MODELS, ROOT, requires_storm

LAB = str(MODELS / "labyrinth.yaml")
LAVA = str(MODELS / "labyrinth_lava.yaml")


def test_labyrinth_holds(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([LAB, "--threshold", "0.95"]) == 0
    out = capsys.readouterr().out
    assert "route: c1 -> c3 -> c8 -> c10 -> c11" in out
    assert f"{0.99**5:.10g}" in out
    assert "specification P(reach goal) >= 0.95 with these estimates: holds" in out
    assert "c4         start_south_door -> lava_lower_door    0.8800\n" in out
    assert "c8         right_door -> right_exit_door          0.9900  used (step 3)" in out


def test_labyrinth_lava_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([LAVA, "--threshold", "0.95"]) == 1
    out = capsys.readouterr().out
    assert "route: c0 -> c4 -> c5 -> c9" in out
    assert "does not hold" in out


def test_json_output(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([LAB, "--threshold", "0.95", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    check = doc["check"]
    assert check["max_probability"] == pytest.approx(0.99**5, abs=1e-15)
    assert check["route"] == ["c1", "c3", "c8", "c10", "c11"]
    assert check["holds"] is True and doc["threshold"] == 0.95
    rows = {r["name"]: r for r in check["subsystems"]}
    assert rows["c3"]["used"] and rows["c3"]["route_step"] == 2 and rows["c3"]["p"] == 0.99
    assert not rows["c0"]["used"] and rows["c0"]["route_step"] is None
    assert check["policy"]["{c0,c1}"] == "c1"
    assert doc["synthesis"] is None
    assert doc["hlm"] == {"states": 12, "inner_states": 10, "subsystems": 12, "initial": "{c0,c1}"}


def test_threshold_from_file_and_override(capsys: pytest.CaptureFixture[str]) -> None:
    cycle = str(MODELS / "two_rooms_cycle.yaml")  # threshold 0.45 in the file, value 0.45
    assert main([cycle]) == 0
    assert main([cycle, "--threshold", "0.46"]) == 1
    capsys.readouterr()


def test_instantiate_overrides_apply_to_the_check(capsys: pytest.CaptureFixture[str]) -> None:
    # If c0 reached 0.99 and c4 0.97, the lava route would give 0.99 * 0.97 > 0.99**5.
    assert main([LAB, "--threshold", "0.95", "--instantiate", "c0=0.99,c4=0.97", "--json"]) == 0
    check = json.loads(capsys.readouterr().out)["check"]
    assert check["route"] == ["c0", "c4", "c5", "c9"]
    assert check["max_probability"] == pytest.approx(0.99 * 0.97, abs=1e-15)


@pytest.mark.parametrize("argv, fragment", [
    (["--threshold", "1.5"], "expected a probability in [0, 1], found 1.5"),
    (["--threshold", "high"], "expected a probability in [0, 1], found 'high'"),
    (["--instantiate", "c4"], "expected NAME=P, found 'c4'"),
    (["--instantiate", "c44=0.5"], "unknown subsystem 'c44'; did you mean 'c4'?"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_usage_errors(argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([LAB, *argv]) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_missing_probability_is_an_input_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "m.yaml"
    path.write_text((MODELS / "two_rooms_cycle.yaml").read_text().replace(", success_prob: 0.8", ""))
    assert main([str(path)]) == 2
    assert "no success_prob, exact_values or rollouts for b_to_a" in capsys.readouterr().err
    # The parametric export still works and the check can be given the value.
    assert main([str(path), "--instantiate", "b_to_a=0.8"]) == 0


def test_help_exits_zero(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    assert "--export-prism" in capsys.readouterr().out


@requires_storm
def test_export_prism_read_by_stormpy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import stormpy

    target = tmp_path / "lab.prism"
    assert main([LAB, "--threshold", "0.95", "--export-prism", str(target), "--instantiate"]) == 0
    assert f"wrote {target} and {tmp_path / 'lab.props'}" in capsys.readouterr().out
    program = stormpy.parse_prism_program(str(target))
    props = stormpy.parse_properties((tmp_path / "lab.props").read_text(), program)
    model = stormpy.build_model[float](program, props)
    result = stormpy.model_checking(model, props[0])
    assert result.get_value(model.initial_states[0]) == pytest.approx(0.99**5, abs=1e-9)
    assert stormpy.model_checking(model, props[1])[model.initial_states[0]] is True


@requires_storm
def test_storm_flag_agrees(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([LAB, "--threshold", "0.95", "--storm", "--json"]) == 0
    storm = json.loads(capsys.readouterr().out)["check"]["storm"]
    assert storm["agrees"] and storm["max_difference"] <= 1e-9
    assert storm["policy"]["{c0,c1}"] == "c1"
    assert storm["holds"] is True


@requires_storm
def test_storm_disagreement_exits_2(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
                                    ) -> None:
    import dataclasses

    import hlm_cli.check as command
    import verification.storm as storm

    real = storm.check_hlm

    def off_by_a_little(*args, **kwargs):  # type: ignore[no-untyped-def]
        r = real(*args, **kwargs)
        return dataclasses.replace(r, value=r.value + 1e-6, values={k: v + 1e-6 for k, v in r.values.items()})

    monkeypatch.setattr(command, "check_hlm", off_by_a_little)
    assert main([LAB, "--threshold", "0.95", "--storm"]) == 2
    err = capsys.readouterr().err
    assert "Storm disagrees: ours 0.9509900498999999, Storm 0.9509910498999999" in err


def test_works_without_learning_extra() -> None:
    # Block the learning stack outright: import hlm and run hlm-check anyway.
    script = textwrap.dedent(f"""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('torch', 'gymnasium', 'stable_baselines3', 'minigrid'):
                    raise ImportError('blocked: ' + name)
                return None
        sys.meta_path.insert(0, Block())
        import hlm
        from hlm_cli.check import main
        code = main([{LAB!r}, '--threshold', '0.95'])
        heavy = [m for m in ('torch', 'gymnasium', 'stable_baselines3', 'pyomo') if m in sys.modules]
        assert not heavy, heavy
        sys.exit(code)
    """)
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "holds" in proc.stdout


def test_console_script_installed() -> None:
    proc = subprocess.run(["hlm-check", LAVA, "--threshold", "0.95"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1
    assert "does not hold" in proc.stdout
