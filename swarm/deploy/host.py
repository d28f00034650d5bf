"""`swarm host`: another machine's part of a run across hosts (`swarm up --hosts H`).

A host runs a Zenoh router of its own, peered with the head's, and beside it, as children: a
proxy shard for the messages its agents send (`bridge.proxy --sources`), a recorder shard of its
agents' messages (`swarm.recorder.node --agents`), and its agent processes. Its agents are
clients of its router, so a message between two of them goes agent -> router -> shard -> router
-> agent without leaving the machine; the routers carry to the head only what someone there
subscribes (the sim's commands, the supervisor's metrics, messages to the head's agents). Every
delay decision is a function of the seed and the message's key (bridge/delay.py), so the shards
give the realisation one proxy would. The host ends with the run's verdict, as a joined agent
does, and says where its recording is for `swarm merge`.
"""

from __future__ import annotations

import json
import queue
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from bridge.delay import DelayConfig
from swarm.core import keys
from swarm.core.errors import ConfigError, MessageError
from swarm.core.keys import PROXY, RECORDER, SUPERVISOR
from swarm.core.lifecycle import EXIT_TREE_FAILED, ShutdownFlag
from swarm.core.seal import RunKey
from swarm.core.transport import check_endpoint, check_run_id, free_loopback_port, opened, router_config
from swarm.core.wire import decode
from swarm.deploy.tree import ProcessTree, describe_exit

__all__ = ["HostConfig", "run_host"]


@dataclass(frozen=True)
class HostConfig:
    connect: str  # the head's router (swarm up --listen, as it printed the command)
    run: str
    name: str  # h1, h2, ... as the head named this host
    ids: tuple[int, ...]
    delay: DelayConfig
    out: Path
    key: RunKey | None = None
    listen: str | None = None  # this host's router, for its own processes; None: a free loopback port
    record: bool = True
    wait_timeout_s: float = 600.0  # for the head's setup, then for its verdict once the head is gone
    say: object = field(default=print, compare=False)

    def __post_init__(self) -> None:
        check_endpoint("--connect", self.connect)
        check_run_id(self.run)
        if not (self.name and self.name.replace("-", "").replace("_", "").isalnum()):
            raise ConfigError("--name", self.name, "the host's name as swarm up printed it (letters, digits, - and _)")
        if not self.ids:
            raise ConfigError("--ids", list(self.ids), "at least one agent id")


class _Control:
    """The run's control messages as this host sees them (the setup, to check the delay model
    against; the verdict), and the roster: who is on it, and whether the head's supervisor is."""

    def __init__(self, cfg: HostConfig) -> None:
        self.cfg, self.events = cfg, queue.Queue()
        self.head_seen = self.head_gone_at = None
        self.roster: set[str] = set()

    def on_control(self, sample) -> None:
        try:
            key, data = opened(self.cfg.key, sample)
            env = decode(data, run=self.cfg.run, key=key)
        except MessageError:
            return  # not the run's, or forged: the head and the agents count those
        if env.src == SUPERVISOR:
            self.events.put(env.payload)

    def on_roster(self, sample) -> None:
        k = keys.parse_key(str(sample.key_expr))
        if k is None:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        (self.roster.add if alive else self.roster.discard)(k.who)
        if k.who == SUPERVISOR:
            self.head_seen = self.head_seen or alive
            self.head_gone_at = None if alive else time.monotonic()


def _delay_of(setup: dict) -> DelayConfig | None:
    conf = setup.get("config") or {}
    d = (conf.get("receding_horizon") or conf.get("one_shot") or {}).get("delay")
    return DelayConfig(**d) if isinstance(d, dict) else None


def run_host(cfg: HostConfig, stop: ShutdownFlag | None = None) -> int:
    """The host's part of the run; returns the run's exit code (EXIT_TREE_FAILED when it failed here)."""
    stop, say = stop or ShutdownFlag(), cfg.say
    listen = cfg.listen or f"tcp/127.0.0.1:{free_loopback_port()}"
    conf = router_config(listen)
    conf.insert_json5("connect/endpoints", json.dumps([cfg.connect]))
    ids, d = keys.ids_text(cfg.ids), cfg.delay
    shard = cfg.out / f"{cfg.name}.mcap"
    proxy, recorder = keys.shard_name(PROXY, cfg.name), keys.shard_name(RECORDER, cfg.name)
    tree = ProcessTree(cfg.run, cfg.out / "logs", listen)
    tree.run_key = cfg.key
    ctl = _Control(cfg)
    with zenoh.open(conf) as session:
        held = [session.declare_subscriber(keys.control_key(cfg.run), ctl.on_control),
                session.liveliness().declare_subscriber(keys.roster_pattern(cfg.run), ctl.on_roster, history=True)]
        try:
            roles = {proxy}
            if cfg.record:
                tree.spawn(recorder, "swarm.recorder.node", ["--out", str(shard), "--agents", ids, "--no-viz", "--name", recorder])
                roles.add(recorder)
            tree.spawn(proxy, "bridge.proxy", ["--sources", ids, "--name", proxy, "--delay-prob", repr(d.delay_prob), "--max-delay", str(d.max_delay),
                                               "--drop-prob", repr(d.drop_prob), "--seed", str(d.seed), "--period-ms", "1000"])
            t_end = time.monotonic() + 30.0
            while not roles <= ctl.roster:
                if time.monotonic() > t_end or tree.poll():
                    say(f"error: host {cfg.name}: its {', '.join(sorted(roles - ctl.roster))} did not come up (logs in {cfg.out / 'logs'})")
                    return EXIT_TREE_FAILED
                time.sleep(0.05)
            for i in cfg.ids:
                tree.spawn(f"agent-{i}", "agent.node", ["--id", str(i)])
            say(f"host {cfg.name} of run {cfg.run}: router {listen} peered with {cfg.connect}; agents {ids}, proxy shard, "
                + (f"recording {shard}" if cfg.record else "no recording"))
            return _until_verdict(cfg, ctl, tree, stop, say, shard)
        finally:
            tree.expect_exits()
            tree.reap([c for r, c in tree.children.items() if r != recorder], grace_s=3.0)
            rec = tree.children.get(recorder)
            if rec is not None:
                tree.drain(rec, shard, idle_s=5.0, limit_s=120.0)
            for h in held:
                h.undeclare()


def _until_verdict(cfg: HostConfig, ctl: _Control, tree: ProcessTree, stop: ShutdownFlag, say, shard: Path) -> int:
    t0 = time.monotonic()
    while not stop.is_set():
        try:
            p = ctl.events.get(timeout=0.2)
        except queue.Empty:
            p = None
        if p is not None and p.get("cmd") == "setup":
            d = _delay_of(p)
            if d is not None and d != cfg.delay:
                say(f"error: host {cfg.name}: the run's delay model is {d}, this host's proxy shard was given {cfg.delay}: start it with the command swarm up printed")
                return EXIT_TREE_FAILED
        if p is not None and p.get("cmd") in ("stop", "finish"):
            tree.expect_exits()  # the run is over: the shards and agents stop by themselves now
        if p is not None and p.get("cmd") == "verdict":
            code = int(p.get("code", EXIT_TREE_FAILED))
            say(f"run {cfg.run} ended: {p.get('reason') or 'done'} (exit code {code})"
                + (f"; this host's recording: {shard} (swarm merge HEAD/run.mcap {shard} ... -o run.mcap)" if cfg.record else ""))
            return code
        for e in tree.poll():
            if e.child.role.startswith("agent-"):
                continue  # the head judges its agents (abort, or --on-agent-loss continue)
            say(f"error: host {cfg.name}: its {e.child.role} {describe_exit(e.code)} (logs in {cfg.out / 'logs'})")
            return EXIT_TREE_FAILED
        gone = ctl.head_gone_at
        if (gone is not None and time.monotonic() - gone > 30.0) or (not ctl.head_seen and time.monotonic() - t0 > cfg.wait_timeout_s):
            say(f"error: host {cfg.name}: the head of run {cfg.run} ({cfg.connect}) is gone, no verdict came")
            return EXIT_TREE_FAILED
    return 130
