"""A researcher's own package, from outside the tree: built and installed with pip (into a folder on
PYTHONPATH: the test's environment is not changed), it registers a penalty policy, a robot model
and a scenario through entry points (docs/extending/swarm-halfway, the guide's example), and every
front of swarm takes them without an edit of the tree: --help and `swarm plugins` list them,
`swarm plan` runs them, `swarm up` runs the policy in every agent process and equals `swarm plan`,
the plug-in scenario (with its plug-in model) runs deployed and replays, and `swarm experiment`
puts the policy beside DA with its test. Broken plug-ins each end in one line, exit 2."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tests.integration.util import REPO, free_port

EXAMPLE = REPO / "docs" / "extending" / "swarm-halfway"


def _install(src: Path, site: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(src)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def _package(root: Path, name: str, entry: dict[str, dict[str, str]], code: str) -> Path:
    """A one-module distribution `name` with the given entry points."""
    d = root / name
    d.mkdir()
    mod = name.replace("-", "_")
    eps = "\n".join(f'[project.entry-points."{g}"]\n' + "\n".join(f'{k} = "{v}"' for k, v in e.items()) for g, e in entry.items())
    (d / "pyproject.toml").write_text(f'[build-system]\nrequires = ["setuptools>=61"]\nbuild-backend = "setuptools.build_meta"\n\n'
                                      f'[project]\nname = "{name}"\nversion = "0.1"\n\n{eps}\n\n[tool.setuptools]\npy-modules = ["{mod}"]\n')
    (d / f"{mod}.py").write_text(textwrap.dedent(code))
    return d


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    s = tmp_path_factory.mktemp("site")
    _install(EXAMPLE, s)
    return s


def swarm(site: Path, *args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]), COLUMNS="240")  # help lines unwrapped
    return subprocess.run([sys.executable, "-m", "swarm.cli", *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)


def test_the_help_and_the_plugin_list_name_them_with_their_distribution(site, tmp_path):
    up = swarm(site, "up", "--help", cwd=tmp_path)
    assert up.returncode == 0 and "halfway" in up.stdout and "corridor" in up.stdout, up.stdout
    ls = swarm(site, "plugins", cwd=tmp_path)
    assert ls.returncode == 0, ls.stderr
    rows = {tuple(ln.split()[:2]) for ln in ls.stdout.splitlines() if ln.startswith("  ")}
    assert {("halfway", "swarm-halfway"), ("damped", "swarm-halfway"), ("corridor", "swarm-halfway"), ("osqp-tight", "swarm-halfway"), ("da", "swarm")} <= rows


def test_a_plugin_solver_solves_the_local_qps(site, tmp_path):
    r = swarm(site, "plan", "--solver", "osqp-tight", "--agents", "3", "--iterations", "4", "-o", str(tmp_path / "t"), cwd=tmp_path)
    assert r.returncode in (0, 1) and "solver=osqp-tight" in r.stdout, r.stdout + r.stderr
    ref = swarm(site, "plan", "--solver", "osqp", "--agents", "3", "--iterations", "4", "-o", str(tmp_path / "o"), cwd=tmp_path)
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("t", "o"))
    assert a["config"]["admm"]["solver"]["backend"] == "osqp-tight" and abs(a["cost"] - b["cost"]) < 0.05 * abs(b["cost"]), (a["cost"], b["cost"], ref.stdout)


def test_a_plugin_policy_plans_in_process_and_deployed_alike(site, tmp_path):
    common = ["--method", "halfway", "--agents", "4", "--iterations", "6", "--delay-prob", "0.4", "--seed", "3"]
    plan = swarm(site, "plan", *common, "-o", str(tmp_path / "plan"), cwd=tmp_path)
    assert plan.returncode in (0, 1) and plan.stdout.startswith(("SUCCESS: halfway", "FAILURE: halfway")), plan.stdout + plan.stderr
    up = swarm(site, "up", "--scenario", "trajopt", *common, "--period-ms", "700", "--listen", f"tcp/127.0.0.1:{free_port()}", "-q", "-o", str(tmp_path / "up"), cwd=tmp_path)
    assert up.returncode in (0, 1), up.stdout + up.stderr
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("plan", "up"))
    assert a["method"] == b["method"] == "halfway"
    assert b["timings"]["late_iterations"] == 0, "an agent overran its period: the machine is too loaded to compare"
    assert abs(a["cost"] - b["cost"]) <= 1e-6 * max(1.0, abs(a["cost"])), (a["cost"], b["cost"])
    x_plan, x_up = (np.load(tmp_path / d / "trajectories.npz")["x"] for d in ("plan", "up"))
    np.testing.assert_allclose(x_up, x_plan, atol=1e-6, rtol=0)
    # the staleness the delay-aware penalty used is really there (it is not DA's run under another name)
    assert b["staleness"]["max"] >= 1
    da = swarm(site, "plan", *common, "--method", "da", "-o", str(tmp_path / "da"), cwd=tmp_path)
    assert json.loads((tmp_path / "da" / "summary.json").read_text())["cost"] != a["cost"], da.stdout


def test_a_plugin_scenario_with_a_plugin_model_runs_deployed_and_replays(site, tmp_path):
    run = swarm(site, "up", "--scenario", "corridor", "--method", "halfway", "--agents", "4", "--backend", "kinematic", "--time-limit", "0.6",
                "--period-ms", "60", "--listen", f"tcp/127.0.0.1:{free_port()}", "-q", "-o", str(tmp_path / "c"), cwd=tmp_path)
    assert run.returncode in (0, 1), run.stdout + run.stderr
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert s["scenario"] == "corridor" and s["config"]["scenario"]["model"] == "damped" and s["steps"] == 8
    assert s["config"]["scenario"]["view"] == {"name": "damped", "pos_idx": [0, 1], "heading_idx": None, "vel_idx": [2, 3], "shape": "disc"}
    again = swarm(site, "replay", str(tmp_path / "c" / "run.mcap"), "--summary-out", str(tmp_path / "again.json"), cwd=tmp_path)
    assert again.returncode == 0 and json.loads((tmp_path / "again.json").read_text()) == s, again.stderr
    plots = swarm(site, "replay", str(tmp_path / "c" / "run.mcap"), "--plot", str(tmp_path / "plots"), cwd=tmp_path)
    assert plots.returncode == 0 and any((tmp_path / "plots").glob("*.png")), plots.stderr


def test_an_experiment_puts_the_plugin_beside_da_with_its_test(site, tmp_path):
    cfg = tmp_path / "mine.toml"
    cfg.write_text('name = "mine"\nkind = "trajopt"\nmethods = ["da", "halfway"]\ndelay_prob = [0.0, 0.6]\ntrials = 2\nagents = 3\niterations = 6\n')
    r = swarm(site, "experiment", "--config", str(cfg), "--workers", "1", "--out", str(tmp_path / "exp"), cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    with open(tmp_path / "exp" / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted({row["method"] for row in rows}) == ["da", "halfway"] and len(rows) == 8
    report = (tmp_path / "exp" / "report.md").read_text()
    assert "| HALFWAY | " in report and "p vs DA-ADMM" in report and "(p=" in report.split("| HALFWAY | ", 1)[1].split("\n", 1)[0]


BROKEN = {
    "import": ({"swarm.policies": {"brk": "swarm_brk_import:factory"}}, "import no_such_module_anywhere\n", "cannot be imported: ModuleNotFoundError"),
    "raises": ({"swarm.policies": {"brk": "swarm_brk_raises:factory"}}, "def factory(rho, mu, d):\n    raise RuntimeError('no network here')\n", "its factory raised RuntimeError: no network here"),
    "member": ({"swarm.policies": {"brk": "swarm_brk_member:factory"}}, "class P:\n    name = 'brk'\ndef factory(rho, mu, d):\n    return P()\n", "P lacks rho_base, mu_base, local"),
    "shadow": ({"swarm.policies": {"da": "swarm_brk_shadow:factory"}}, "def factory(rho, mu, d):\n    pass\n", "its name shadows a built-in of swarm"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_broken_plugin_is_one_line_naming_it_exit_2_nothing_started(tmp_path, case):
    entry, code, what = BROKEN[case]
    site = tmp_path / "site"
    _install(_package(tmp_path, f"swarm-brk-{case}", entry, code), site)
    name = next(iter(next(iter(entry.values()))))
    r = swarm(site, "plan", "--method", name, "--agents", "3", "--iterations", "2", "-o", str(tmp_path / "out"), cwd=tmp_path)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1, r.stdout + r.stderr
    assert err[0].startswith(f"error: policy plug-in '{name}' (from swarm-brk-{case}): ") and what in err[0], err
    assert not (tmp_path / "out").exists()


def test_two_plugins_of_one_name_are_refused_naming_both(tmp_path):
    site = tmp_path / "site"
    for who in ("a", "b"):
        _install(_package(tmp_path, f"swarm-twin-{who}", {"swarm.policies": {"twin": f"swarm_twin_{who}:factory"}}, "def factory(rho, mu, d):\n    pass\n"), site)
    r = swarm(site, "up", "--method", "da", "--listen", f"tcp/127.0.0.1:{free_port()}", "-o", str(tmp_path / "out"), cwd=tmp_path)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "'twin'" in err[0] and "swarm-twin-a" in err[0] and "swarm-twin-b" in err[0], r.stderr
    assert not (tmp_path / "out").exists()
