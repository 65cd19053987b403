"""The command line, run as a user would: `python -m jaxdmp ...` in a subprocess.

References: argparse's documented behaviour (exit status 2 and a message on bad arguments),
the files the demo promises, and physical sanity of its summary (finite, positive clearance,
no collision) rather than its own numbers.
"""

import json
import os
import subprocess
import sys

import pytest

from jaxdmp.cli import main
from jaxdmp.seed import seed_loop_s

SUBCOMMANDS = ("demo", "bench", "tune", "experiment", "interactive")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args, stdin=None, timeout=240, cwd=ROOT):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("JAX_ENABLE_X64", None)  # the CLI runs in float32, as a user's shell would
    return subprocess.run([sys.executable, "-m", "jaxdmp", *args], input=stdin,
                          capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env)


def test_top_level_help_lists_every_command():
    res = run("--help")
    assert res.returncode == 0, res.stderr
    for cmd in SUBCOMMANDS:
        assert cmd in res.stdout


@pytest.mark.parametrize("cmd", SUBCOMMANDS)
def test_subcommand_help(cmd):
    res = run(cmd, "--help")
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("usage: jaxdmp " + cmd)


def test_experiment_help_names_the_experiments():
    out = run("experiment", "--help").stdout
    for name in ("fig4_gamma", "fig8_10_dual", "ee_vs_whole_arm", "moving_goal", "table1"):
        assert name in out


@pytest.mark.parametrize("args, message", [
    ((), "required"),
    (("nope",), "invalid choice"),
    (("demo", "--bogus"), "unrecognized arguments"),
    (("tune", "--iterations", "0"), "positive integer"),
    (("tune", "--iterations", "many"), "positive integer"),
    (("interactive", "--steps", "-3"), "positive integer"),
    (("interactive", "--no-view", "--html", "x.html"), "--html needs"),
    (("experiment",), "required"),
])
def test_bad_arguments_exit_2_with_a_message(args, message, capsys):
    # In-process (the parser is the same object `python -m jaxdmp` uses; one subprocess
    # check below covers the real exit status).
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert "usage: jaxdmp" in err


def test_bad_argument_exit_status_of_the_process():
    res = run("tune", "--iterations", "0")
    assert res.returncode == 2
    assert "positive integer" in res.stderr


def test_unknown_experiment_lists_the_names():
    res = run("experiment", "fig99")
    assert res.returncode == 2
    assert "invalid choice: 'fig99'" in res.stderr
    assert "fig4_gamma" in res.stderr and "moving_goal" in res.stderr


def test_interactive_with_piped_goals(tmp_path):
    html = tmp_path / "view.html"
    res = run("interactive", "--steps", "120", "--html", str(html),
              stdin="0.4 0.1 0.5\nfoo\nq\n")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert out.count("goal x y z> ") == 3  # one motion, one bad line, then q
    assert "meshcat view: http://" in out
    reached = [line for line in out.splitlines() if "reached (" in line]
    assert len(reached) == 1
    xyz = [float(v) for v in reached[0].split("reached (")[1].split(")")[0].split(",")]
    assert sum((a - b) ** 2 for a, b in zip(xyz, (0.4, 0.1, 0.5))) ** 0.5 < 0.05
    assert "min clearance" in reached[0] and "COLLISION" not in reached[0]
    assert "error: expected three numbers" in out and "'foo'" in out
    assert html.stat().st_size > 100_000  # the self-contained page, rewritten after the motion


def test_interactive_stops_at_end_of_input():
    res = run("interactive", "--no-view", stdin="")
    assert res.returncode == 0, res.stderr
    assert "goal x y z> " in res.stdout


def test_demo_quick_writes_a_sane_summary(tmp_path):
    out = tmp_path / "demo"
    res = run("demo", "--quick", "--out", str(out))
    assert res.returncode == 0, res.stderr
    for name in ("summary.json", "summary.md", "demo.html", "demo_path.png",
                 "demo_clearance.png", "demo_velocity.png", "demo_goal.png"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "demo.html", encoding="utf-8") as f:
        assert "MeshCat" in f.read(2_000_000)
    s = json.loads((out / "summary.json").read_text())
    for key in ("min_clearance_m", "final_goal_error_m", "loop_rate_steps_per_s",
                "monitor_rate_hz", "min_clearance_to_moving_sphere_m"):
        assert isinstance(s[key], float) and s[key] == s[key] and abs(s[key]) < 1e9, key
    assert s["min_clearance_m"] > 0
    assert s["collisions"] == 0
    assert s["time_to_goal_s"] is not None and 0 < s["time_to_goal_s"] < s["steps"] * s["dt_s"]
    assert s["final_goal_error_m"] < 0.01
    assert s["loop_rate_steps_per_s"] > 0 and s["monitor_rate_hz"] > 0
    assert s["without_avoidance"]["collisions"] > 0  # the scene needs the avoidance
    assert "| min clearance" in (out / "summary.md").read_text()
    # The seed's loop on the demo's 7 obstacles (5 spheres, the bar, the rising sphere), by
    # hand from the paper's Table I rows: update pose 0.12871 + 7 x distance to obstacle
    # 0.26022 + distance to self links 1.99209 = 3.94234 ms, 1000 / 3.94234 = 253.66 Hz.
    assert s["seed_loop_obstacles"] == 7
    assert s["seed_loop_ms"] == pytest.approx(3.94234, abs=1e-9)
    assert s["seed_loop_hz"] == pytest.approx(253.6565, abs=1e-3)
    assert s["monitor_vs_seed_loop"] == pytest.approx(s["monitor_rate_hz"] * 3.94234e-3,
                                                      rel=1e-9)
    assert "| 254 Hz (3.94 ms) |" in res.stdout
    assert f"| {s['monitor_vs_seed_loop']:.1f}x |" in res.stdout
    assert str(out.resolve()) in res.stdout  # names the folder it wrote


def test_seed_loop_from_table_i_rows():
    # By hand from the seed's Table I (seconds): update the arm position 0.00012871, distance
    # to obstacle 0.00026022 (one sphere, linear in the count), distance to self links
    # 0.00199209. One sphere: 0.12871 + 0.26022 + 1.99209 = 2.38102 ms; 40: 0.12871 +
    # 10.4088 + 1.99209 = 12.5296 ms (80 Hz, not the text's ~10 Hz).
    assert seed_loop_s(1) == pytest.approx(2.38102e-3, abs=1e-12)
    assert seed_loop_s(40) == pytest.approx(12.5296e-3, abs=1e-12)
    assert seed_loop_s() == seed_loop_s(1)
