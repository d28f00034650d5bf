"""The registry: names listed without importing the code, plug-ins found by entry point, every
broken plug-in one error that names it, its distribution and what is wrong."""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata

import pytest

from swarm.core import registry
from swarm.core.errors import ConfigError
from swarm.core.registry import KINDS, PluginError, Registry


class _Dist:
    def __init__(self, name: str) -> None:
        self.name = name


def _ep(name: str, value: str, group: str, dist: str) -> metadata.EntryPoint:
    ep = metadata.EntryPoint(name, value, group)
    object.__setattr__(ep, "dist", _Dist(dist))
    return ep


@pytest.fixture
def installed(monkeypatch):
    """A fresh registry over the built-ins, whose entry points are the ones the test sets."""
    eps: list[metadata.EntryPoint] = []
    monkeypatch.setattr(registry.metadata, "entry_points", lambda: metadata.EntryPoints(eps))
    reg = Registry(registry._builtins())
    return reg, eps


def test_the_names_of_every_kind_are_listed_without_importing_the_code_behind_them():
    code = ("import sys; from swarm.core import registry; "
            "print([registry.names(k) for k in registry.KINDS]); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('agent', 'sim', 'osqp', 'piqp', 'scipy', 'numpy')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert eval(out[0]) == [("da", "lb", "fp", "rb"), ("circle", "warehouse", "drones"), ("double_integrator_2d", "dubins", "drone_3d"), ("osqp", "piqp", "hybrid")]
    assert eval(out[1]) == []  # nothing of the domain, no solver, not even numpy


def test_every_built_in_makes_an_object_with_its_protocol():
    from agent.qp_solvers import QPStructure
    import numpy as np

    for name in registry.names("policy"):
        p = registry.make("policy", name, 0.1, 0.001, 2)
        assert p.name == name
    for name in registry.names("scenario"):
        sc = registry.make("scenario", name, 3, 0)
        assert sc.name == name and sc.n == 3
    for name in registry.names("model"):
        assert registry.make("model", name, 0.075).name == name
    st = QPStructure(2, 1, np.array([0, 0]), np.array([0, 1]), np.array([2]), np.array([0, 1]))
    from agent.qp_solvers import SolverConfig

    for name in registry.names("solver"):
        assert registry.make("solver", name, st, SolverConfig(name)).name == name


def test_an_installed_plug_in_is_found_by_its_entry_point_and_loaded_when_used(installed):
    reg, eps = installed
    eps.append(_ep("mine", "agent.policies:fixed_penalty", "swarm.policies", "swarm-mine"))
    assert reg.names("policy") == ("da", "lb", "fp", "rb", "mine")
    e = reg.entry("policy", "mine")
    assert e.dist == "swarm-mine" and not e.builtin
    assert reg.make("policy", "mine", 0.1, 0.001, 2).rho == 0.1
    assert reg.problems() == []


@pytest.mark.parametrize("value,what", [
    ("no_such_module_here:factory", "cannot be imported: ModuleNotFoundError"),
    ("agent.policies:no_such_factory", "cannot be imported: AttributeError"),
    ("agent.policies:NOT_POLICIES", "is not callable"),
])
def test_a_plug_in_that_cannot_be_imported_is_one_error_naming_it(installed, value, what):
    reg, eps = installed
    eps.append(_ep("broken", value, "swarm.policies", "swarm-broken"))
    with pytest.raises(PluginError) as e:
        reg.make("policy", "broken", 0.1, 0.001, 2)
    assert str(e.value).startswith("policy plug-in 'broken' (from swarm-broken): ") and what in str(e.value) and "\n" not in str(e.value)


def test_a_factory_that_raises_or_makes_something_else_is_one_error_naming_it(installed):
    reg, _ = installed

    def raises(rho, mu, d):
        raise RuntimeError("no")

    reg.register("policy", "raises", raises)
    reg.register("policy", "hollow", lambda rho, mu, d: object())
    with pytest.raises(PluginError, match=r"policy plug-in 'raises' .*: its factory raised RuntimeError: no"):
        reg.make("policy", "raises", 0.1, 0.001, 2)
    with pytest.raises(PluginError, match=r"object lacks name, rho_base, mu_base, local, global_weights, equal_weights_in_avg, observe of the policy protocol"):
        reg.make("policy", "hollow", 0.1, 0.001, 2)


def test_two_plug_ins_of_one_name_and_one_that_shadows_a_built_in_are_problems_not_names(installed):
    reg, eps = installed
    eps += [_ep("da", "pkg_a:f", "swarm.policies", "swarm-a"),
            _ep("twin", "pkg_b:f", "swarm.policies", "swarm-b"), _ep("twin", "pkg_c:f", "swarm.policies", "swarm-c"),
            _ep("fine", "pkg_d:f", "swarm.scenarios", "swarm-d")]
    assert reg.names("policy") == ("da", "lb", "fp", "rb") and reg.names("scenario")[-1] == "fine"
    msgs = [str(p) for p in reg.problems()]
    assert msgs == ["policy plug-in 'da' (from swarm-a): its name shadows a built-in of swarm: choose another",
                    "policy plug-in 'twin' (from swarm-c): swarm-b registers the same name: uninstall one of them"]
    with pytest.raises(PluginError, match="'twin'"):
        reg.entry("policy", "twin")
    with pytest.raises(PluginError, match="shadows"):
        reg.check()
    assert reg.entry("policy", "da").builtin  # the built-in stays what the name means


def test_an_unknown_name_lists_what_is_allowed(installed):
    reg, _ = installed
    with pytest.raises(ConfigError, match=r"--method='nope' is invalid: allowed one of da, lb, fp, rb"):
        reg.entry("policy", "nope", "--method")
    with pytest.raises(ConfigError, match="kind"):
        reg.register("widget", "x", lambda: None)
    assert set(KINDS) == set(registry.GROUPS)
