"""A run across hosts, as configured: the ids of each host, the exact command it is given, the
shards' subscriptions, and the options that cannot go with it refused in one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.delay import DelayConfig
from swarm.cli import main
from swarm.core.errors import ConfigError
from swarm.core.keys import ids_text, parse_ids, shard_patterns
from swarm.core.seal import RunKey
from swarm.deploy.config import UpConfig, host_command
from swarm.run.spec import RecedingHorizon, RunSpec


def _cfg(**kw) -> UpConfig:
    return UpConfig(spec=RunSpec(RecedingHorizon(n_agents=12)), run="r1", out=Path("/tmp/x"), agents=4, **kw)


def test_each_host_has_its_ids_and_its_exact_command():
    cfg = _cfg(hosts=2, host_agents=4, listen="tcp/10.1.2.3:7447")
    assert cfg.n_expected == 12 and list(cfg.host_ids(0)) == [4, 5, 6, 7] and list(cfg.host_ids(1)) == [8, 9, 10, 11]
    assert cfg.joiners == range(4, 4) and cfg.host_names == ["h1", "h2"]
    key = RunKey.new()
    line = host_command(cfg, 1, DelayConfig(0.4, 2, 0.0, 7), key)
    assert line == f"swarm host --connect tcp/10.1.2.3:7447 --run r1 --name h2 --ids 8-11 --delay-prob 0.4 --max-delay 2 --drop-prob 0.0 --seed 7 --key {key.hex}"
    with pytest.raises(ConfigError, match="--host-agents"):
        _cfg(hosts=2, host_agents=0)
    with pytest.raises(ConfigError, match="--wait-for"):
        _cfg(hosts=1, host_agents=2, wait_for=8)


def test_ids_read_back_and_bad_ones_are_named():
    for ids in ([0, 1, 2, 3, 8, 10, 11], [5], []):
        assert parse_ids(ids_text(ids)) == ids
    for bad in ("4-", "a", "7-4", "1,,2"):
        with pytest.raises(ValueError):
            parse_ids(bad)


def test_the_shards_subscribe_only_their_agents_messages():
    head, host = shard_patterns("r", [0, 1], rest=True), shard_patterns("r", [4], rest=False)
    assert host == ["swarm/r/out/4/**", "swarm/r/in/4/**"]
    assert "swarm/r/metrics/**" in head and "swarm/r/control/**" in head and not any(p.startswith(("swarm/r/out/4", "swarm/r/in/4", "swarm/r/**")) for p in head)
    assert "swarm/r/out/1/**" in head and "swarm/r/roster/**" not in head  # the roster is recorded from liveliness


@pytest.mark.parametrize("args, says", [
    (["--hosts", "2", "--secure"], "--secure"),
    (["--hosts", "1", "--wait-for", "9"], "--wait-for"),
    (["--hosts", "65"], "--hosts"),
    (["--hosts", "1", "--host-agents", "0"], "--host-agents"),
])
def test_swarm_up_refuses_what_hosts_cannot_do(args, says, capsys, tmp_path):
    assert main(["up", "--agents", "2", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_swarm_host_refuses_bad_ids(capsys):
    assert main(["host", "--connect", "tcp/127.0.0.1:7447", "--run", "r", "--name", "h1", "--ids", "7-4"]) == 2
    assert "--ids" in capsys.readouterr().err
