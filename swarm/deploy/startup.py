"""The start of a deployed run, as the supervisor (swarm/deploy/supervisor.py) takes it: its
processes spawned in order, the roster waited for, the setup repeated until every process is
ready (and, with --period-ms auto, the period chosen from the agents' warm-ups)."""

from __future__ import annotations

import time
from dataclasses import asdict, replace

from swarm.core import keys
from swarm.core.keys import PROXY, RECORDER, SIM, ids_text, shard_name
from swarm.deploy.config import host_command, join_command
from swarm.deploy.period import WARMUP_ITERATIONS, choose_period
from swarm.deploy.watch import TreeFailure

__all__ = ["setup_until", "spawn", "wait_roster"]


def spawn(sup, with_sim: bool) -> list[int]:
    """Recorder first (every other process's first message, seq 1, must reach the recording),
    then the proxy (and the sim), then the agents; returns the agents' ids."""
    cfg, tree = sup.cfg, sup.tree
    roles = set()
    if cfg.record != "none":
        live = ["--foxglove-host", cfg.foxglove[0], "--foxglove-port", str(cfg.foxglove[1])] if cfg.foxglove is not None else []
        shard = ["--agents", ids_text(range(cfg.agents)), "--rest"] if cfg.hosts else []  # the hosts record their agents' messages
        tree.spawn(RECORDER, "swarm.recorder.node", ["--out", str(cfg.out / "run.mcap"), "--record", cfg.record, *live, *shard])
        sup.watch.wait_until(lambda: RECORDER in sup.live.roster, 30.0, "the recorder")
        roles.add(RECORDER)
        if cfg.foxglove is not None:  # listening before the recorder declared its roster token
            host, port = cfg.foxglove
            url = f"ws://{'localhost' if host in ('127.0.0.1', '::1') else host}:{port}"
            # asked for, so said even with --quiet (like the join command)
            print(f"live view: {url} (Foxglove: Open connection -> {url}; logs/recorder.log says if it could not listen)", flush=True)
    d = sup.schedule.delay
    tree.spawn(PROXY, "bridge.proxy", ["--delay-prob", repr(d.delay_prob), "--max-delay", str(d.max_delay), "--drop-prob", repr(d.drop_prob),
                                       "--seed", str(d.seed), "--period-ms", repr(cfg.period_s * 1e3)] + (["--log-decisions"] if cfg.log_decisions else [])
               + (["--sources", ids_text(range(cfg.agents))] if cfg.hosts else []))  # each host's shard takes its agents' messages
    roles.add(PROXY)
    if with_sim:
        tree.spawn(SIM, "sim.node", ["--gui"] if cfg.gui else [])
        roles.add(SIM)
    sup.watch.wait_until(lambda: roles <= sup.live.roster, 30.0, "the " + ", ".join(sorted(roles)))
    sup._declared += [sup.session.liveliness().declare_token(keys.reserve_key(cfg.run, i)) for i in range(cfg.agents)]  # ids a joiner must not take
    for i in range(cfg.agents):
        tree.spawn(f"agent-{i}", "agent.node", ["--id", str(i)])
    sup.view.say(tree.pids_line())
    if cfg.joiners:  # the run cannot start without them: said even with --quiet
        print(f"waiting for {len(cfg.joiners)} more agent{'s' if len(cfg.joiners) > 1 else ''} to join; on each: {join_command(cfg, sup.security, sup.key)}", flush=True)
    for h in range(cfg.hosts):
        print(f"waiting for host {cfg.host_names[h]} (agents {ids_text(cfg.host_ids(h))}); on it: {host_command(cfg, h, d, sup.key)}", flush=True)
    wait_roster(sup)
    ids = sup.live.agents_present()
    if ids != list(range(len(ids))):
        raise TreeFailure(f"agent ids {ids} are not 0..{len(ids) - 1}")
    sup.live.n = len(ids)
    sup.loss.expected = {str(i) for i in ids} | ({SIM} if with_sim else set())
    return ids

def wait_roster(sup) -> None:
    """Until every expected agent is on the roster; with joiners expected, a line each time the
    count changes once the local agents are in (k/N, and the time left)."""
    cfg = sup.cfg
    need, shown = cfg.n_expected, -1
    deadline = time.monotonic() + cfg.wait_timeout_s
    shards = {shard_name(role, h) for h in cfg.host_names for role in (PROXY, RECORDER)}  # each host's, before its agents may start
    while (have := len(sup.live.agents_present())) < need or not shards <= sup.live.roster:
        if (cfg.joiners or cfg.hosts) and have >= cfg.agents and have != shown:
            shown = have
            sup.view.say(f"agents: {have}/{need} on the roster, waiting for {need - have} more ({max(0.0, deadline - time.monotonic()):.0f} s left, --wait-timeout)")
        if time.monotonic() >= deadline:
            if have >= need:
                raise TreeFailure(f"timed out after {cfg.wait_timeout_s:.0f} s waiting for the hosts' proxy and recorder shards: {sorted(shards - sup.live.roster)} did not come")
            raise TreeFailure(f"timed out after {cfg.wait_timeout_s:.0f} s waiting for {need} agents on the roster ({have}/{need} came)")
        sup.watch.pump(0.1)
    if cfg.joiners or cfg.hosts:
        sup.view.say(f"agents: {need}/{need} on the roster" + (f", {len(cfg.host_names)} hosts with their proxy and recorder shards" if cfg.hosts else ""))

def setup_until(sup, ready, conf: dict, not_ready) -> None:
    """Repeat the setup until `ready()`: a process that came late, or dropped one, gets the next."""
    deadline = time.monotonic() + sup.cfg.wait_timeout_s
    sup._setup_msg = dict(config=conf, n_agents=sup.n, **({"warmup": WARMUP_ITERATIONS} if sup.cfg.period_auto else {}))
    while not ready():
        sup.control("setup", **sup._setup_msg)
        if time.monotonic() >= deadline:
            raise TreeFailure(not_ready())
        sup.watch.pump(1.0)
    if sup.cfg.period_auto:  # the period from the agents' warm-ups, all on this machine at once
        c = choose_period({w: sup.live.warmups.get(w, []) for w in map(str, sup.live.agents_present())}, sup.cfg.phases.global_at, 10.0, 60_000.0)
        sup.cfg, sup.view.period_ms, sup.live.period_choice = replace(sup.cfg, period_s=c.period_ms / 1e3), c.period_ms, asdict(c)
        sup.view.say(c.describe(sup.cfg.phases.global_at))
