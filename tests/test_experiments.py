"""experiments/: the headline check's comparison (on hand-written JSON), the provenance every
JSON records, `jaxdmp experiment all`'s loop, and every experiment's --quick run.

The quick runs (marker `experiments`, minutes) are `make test`'s own pass:
`pytest -n 2 -m experiments tests`; the main pass leaves them out.
"""

import json
import subprocess
from pathlib import Path

import jax
import pytest

import jaxdmp
from experiments import check
from experiments._common import report, result_json
from jaxdmp import cli

ROOT = Path(__file__).resolve().parents[1]


def _head() -> str:
    """HEAD's sha by git itself; "unknown" outside a git checkout (what the record says)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ------------------------------------------------------------------------- path lookup

DOC = {"gamma": {"0": {"clear_m": -0.04}, "35": {"clear_m": -0.031}},
       "sweep": {"clear_m": [-0.04, -0.037, -0.031, 0.015]},
       "runs": {"camera + shadow": {"goal rate (2 cm, held 0.1 s)": 0.708333, "n": 24},
                "list": [{"x": 1}, {"x": 2}]},
       "a": {"b": 1}, "a.b": 2, "chosen": "tuned moving_goal", "hit": True, "ttg": None}


@pytest.mark.parametrize("path, value", [
    ("gamma.35.clear_m", -0.031),  # a digit key of a dict is a key, not an index
    ("sweep.clear_m.3", 0.015),
    ("sweep.clear_m.-1", 0.015),  # negative: from the end
    ("runs.list.1.x", 2),
    ("runs.camera + shadow.goal rate (2 cm, held 0.1 s)", 0.708333),  # a key holding dots
    ("a.b", 2),  # the longest key first: "a.b" itself, not a -> b
    ("chosen", "tuned moving_goal"),
    ("ttg", None),
])
def test_lookup_follows_keys_and_indices(path, value):
    assert check.lookup(DOC, path) == value


@pytest.mark.parametrize("path, error, says", [
    ("gamma.1000.clear_m", check.Missing, "'1000'"),
    ("sweep.clear_m.4", check.OutOfRange, "out of range (length 4)"),
    ("sweep.clear_m.-5", check.OutOfRange, "out of range"),
    ("sweep.clear_m.first", check.Missing, "not a list index"),
    ("chosen.name", check.Missing, "is a str"),
    ("runs.camera", check.Missing, "'camera'"),  # a prefix of a key is not the key
])
def test_lookup_names_what_is_missing(path, error, says):
    with pytest.raises(error) as info:
        check.lookup(DOC, path)
    assert says in str(info.value)
    assert isinstance(info.value, check.Missing)


# ------------------------------------------------------------------------- comparison


def _rows(committed, fresh, heads, quick=False):
    return {r.path: r for r in check.compare(committed, fresh, heads, quick=quick)}


def test_numbers_agree_within_the_absolute_tolerance():
    committed = {"x": 1.0, "n": 48, "y": -0.5}
    heads = {"x": 0.25, "n": 0, "y": 0.25}
    # 1.25 - 1.0 is exactly the tolerance (binary fractions: no rounding); 0.25 + 2^-20 past
    assert all(r.ok for r in _rows(committed, {"x": 1.25, "n": 48, "y": -0.75}, heads).values())
    rows = _rows(committed, {"x": 1.25 + 2.0 ** -20, "n": 47, "y": -0.25}, heads)
    assert not rows["x"].ok and "off by" in rows["x"].note
    assert not rows["n"].ok  # a count with tolerance 0 is exact
    assert rows["y"].ok  # -0.25 vs -0.5: |diff| 0.25, the sign of the difference is irrelevant
    assert (rows["x"].committed, rows["x"].fresh, rows["x"].tolerance) == (1.0, 1.25 + 2.0 ** -20,
                                                                           0.25)


def test_non_numbers_must_be_equal_and_of_the_same_kind():
    committed = {"s": "tuned moving_goal", "b": True, "z": None, "n": 1}
    heads = dict.fromkeys(committed, 0.5)
    assert all(r.ok for r in _rows(committed, dict(committed), heads).values())
    rows = _rows(committed, {"s": "default at K 1083", "b": 1, "z": 0.0, "n": True}, heads)
    assert not any(r.ok for r in rows.values())  # a bool is not the number 1, None not 0.0
    assert "bool became number" in rows["b"].note


def test_a_missing_value_fails_and_says_where():
    committed = {"x": 1.0, "runs": {"a": 0.5}}
    heads = {"x": 0.1, "runs.b": 0.1, "runs.a": 0.1}
    rows = _rows(committed, {"runs": {"a": 0.5}}, heads)
    assert not rows["x"].ok and rows["x"].fresh is None
    assert "missing in fresh" in rows["x"].note
    assert not rows["runs.b"].ok and "missing in committed" in rows["runs.b"].note
    assert "missing in fresh" in rows["runs.b"].note
    assert rows["runs.a"].ok


def test_a_headline_must_point_at_a_scalar():
    rows = _rows({"v": [1, 2]}, {"v": [1, 2]}, {"v": 0.0})
    assert not rows["v"].ok and "not a scalar" in rows["v"].note


def test_quick_mode_checks_paths_and_kinds_not_values():
    committed = {"rate": 0.375, "sweep": [0.1, 0.2, 0.3], "name": "a", "ttg": 1.1}
    heads = {"rate": 0.0, "sweep.2": 0.0, "name": 0.0, "ttg": 0.0}
    ok = _rows(committed, {"rate": 0.5, "sweep": [0.9], "name": "b", "ttg": None}, heads, True)
    assert all(r.ok for r in ok.values())  # other values, a shorter list, a null: fine
    assert ok["sweep.2"].note == "the quick run's list is shorter"
    bad = _rows(committed, {"rat": 0.5, "sweep": 0.3, "name": 3, "ttg": 1.0}, heads, True)
    assert [p for p, r in bad.items() if not r.ok] == ["rate", "sweep.2", "name"]


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.split("|")[1:-1]]


def test_table_marks_mismatches():
    rows = check.compare({"x": 1.0, "y": 2.0}, {"x": 1.0, "y": 3.0}, {"x": 0.1, "y": 0.1})
    text = check.table("demo", rows).splitlines()
    assert text[0] == "## demo"
    assert _cells(text[1]) == ["path", "committed", "fresh", "tolerance", "ok"]
    assert _cells(text[3]) == ["x", "1", "1", "0.1", "ok"]
    assert _cells(text[4]) == ["y", "2", "3", "0.1", "MISMATCH (off by 1)"]


def test_check_main_reads_fresh_results_and_exits_1_on_a_mismatch(tmp_path, monkeypatch,
                                                                   capsys):
    # Hand-written headlines, committed and fresh JSON under a real experiment's name
    # (nothing runs: --fresh reads DIR/NAME/NAME.json).
    monkeypatch.setattr(check, "headlines", lambda name: {"runs.a.clear_m": 1e-4, "n": 0})
    committed = {"runs": {"a": {"clear_m": 0.0125}}, "n": 7}
    results, fresh = tmp_path / "results", tmp_path / "fresh"
    for root, data in ((results, committed), (fresh, committed)):
        (root / "fig5_field").mkdir(parents=True)
        (root / "fig5_field" / "fig5_field.json").write_text(json.dumps(data))
    monkeypatch.setattr(check, "RESULTS", results)
    assert check.main(["fig5_field", "--fresh", str(fresh)]) == 0
    moved = {"runs": {"a": {"clear_m": 0.0127}}, "n": 7}  # 0.2 mm off, tolerance 0.1 mm
    (fresh / "fig5_field" / "fig5_field.json").write_text(json.dumps(moved))
    assert check.main(["fig5_field", "--fresh", str(fresh)]) == 1
    out = capsys.readouterr().out
    assert "MISMATCH" in out and "failed: fig5_field" in out
    (fresh / "fig5_field" / "fig5_field.json").unlink()
    assert check.main(["fig5_field", "--fresh", str(fresh)]) == 1  # no fresh JSON: a failure


def test_check_refuses_an_experiment_without_headlines():
    with pytest.raises(SystemExit) as info:
        check.main(["table1", "--fresh", "/nonexistent"])  # timings: no headlines
    assert info.value.code == 2


# ------------------------------------------------------------------------- provenance


def test_report_records_commit_and_version(tmp_path):
    data = report("demo", str(tmp_path), {"setting": {"n": 3}}, [], 0.0, echo=False)
    written = json.loads((tmp_path / "demo.json").read_text())
    assert list(written)[:4] == ["experiment", "commit", "version", "setting"]
    assert written["version"] == jaxdmp.__version__ == data["version"]
    sha, _, rest = written["commit"].partition(" ")
    assert sha == _head() and rest in ("", "+ changes")
    assert report("demo", str(tmp_path), {}, [], 0.0, stem="other", echo=False)
    assert (tmp_path / "other.json").is_file()


def test_result_json_names():
    assert result_json("fig4_gamma") == "fig4_gamma.json"
    assert result_json("tuning_convergence") == "convergence.json"  # the committed name


# ------------------------------------------------------------------------- experiment all


def test_experiment_all_runs_past_failures(tmp_path, monkeypatch, capsys):
    calls = []

    def fake(name, out, quick):
        calls.append((name, out, quick))
        return {"b": 3}.get(name, 0)

    monkeypatch.setattr(cli, "EXPERIMENTS", {"a": "", "b": "", "c": ""})
    monkeypatch.setattr(cli, "_experiment_process", fake)
    assert cli.main(["experiment", "all", "--quick", "--out", str(tmp_path)]) == 1
    assert calls == [(n, str(tmp_path / n), True) for n in "abc"]  # c ran after b failed
    out = capsys.readouterr().out.splitlines()
    assert _cells(out[0]) == ["experiment", "return code", "wall s"]
    assert [_cells(line)[:2] for line in out[2:5]] == [["a", "0"], ["b", "3"], ["c", "0"]]
    assert "2 of 3 ran" in out[-1] and "failed: b" in out[-1]
    monkeypatch.setattr(cli, "_experiment_process", lambda *a: 0)
    assert cli.main(["experiment", "all", "--out", str(tmp_path)]) == 0


def test_experiment_process_returns_the_child_exit_status(tmp_path):
    # An unknown name: the child's argparse exits 2 (the real child process, nothing runs).
    assert cli._experiment_process("no_such_experiment", str(tmp_path), True) == 2


# ------------------------------------------------------------------------- quick runs


@pytest.fixture
def as_the_cli_runs():
    """float32, as `jaxdmp experiment` runs (the suite runs x64, tests/conftest.py)."""
    jax.config.update("jax_enable_x64", False)
    yield
    jax.config.update("jax_enable_x64", True)


@pytest.mark.experiments
@pytest.mark.parametrize("name", list(cli.EXPERIMENTS))
def test_quick_run(name, tmp_path, as_the_cli_runs):
    assert cli.run_experiment(name, str(tmp_path), quick=True) == 0
    data = json.loads((tmp_path / result_json(name)).read_text(encoding="utf-8"))
    assert data["version"] == jaxdmp.__version__
    assert data["commit"].partition(" ")[0] == _head()
    for path in check.headlines(name):  # the check's paths still name the script's output
        try:
            check.lookup(data, path)
        except check.OutOfRange:
            pass  # a quick run's sweeps and histories are shorter
