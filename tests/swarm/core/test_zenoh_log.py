"""Zenoh's own log (swarm/core/lifecycle.init_zenoh_log): a node process writes Zenoh's errors into
its log as plain text, a command in the user's terminal shows none, and the agent's roster
subscription no longer provokes the `Unknown token id=0` error every run ended with.

Each case runs in a child process (Zenoh's logger is one per process, and it writes to stdout):
a router and two clients on a loopback port; a liveliness token older than a subscriber goes.
"""

from __future__ import annotations

import os
import subprocess
import sys

from swarm.core.transport import free_loopback_port
from tests.integration.util import REPO

CHILD = r'''
import queue, sys, threading, zenoh
from swarm.core.transport import client_config, router_config
mode, ep = sys.argv[1], sys.argv[2]
KEY = "swarm/zlog/roster/1"  # agent 1's roster token

def seen_by_router(router, key):
    ev = threading.Event()
    ev.sub = router.liveliness().declare_subscriber(key, lambda s: ev.set(), history=True)
    return ev

def provoke(subscribe):
    """Agent 1's token is on the router before `subscribe(session)` declares its subscriber, then
    goes. A token the subscriber's session declares after it tells when the router has it (one
    connection: in order)."""
    with zenoh.open(router_config(ep)) as router, zenoh.open(client_config(ep)) as a, zenoh.open(client_config(ep)) as b:
        tok = a.liveliness().declare_token(KEY)
        assert seen_by_router(router, KEY).wait(10), "the router never saw the token"
        gone = subscribe(b)
        after = b.liveliness().declare_token("swarm/zlog/subscribed")
        assert seen_by_router(router, "swarm/zlog/subscribed").wait(10), "the router never saw the subscriber's session"
        tok.undeclare()
        assert gone.wait(10), "the subscriber never saw the older token go"
        after.undeclare()

def without_history(session):
    gone = threading.Event()
    gone.sub = session.liveliness().declare_subscriber("swarm/zlog/roster/*", lambda s: s.kind == zenoh.SampleKind.DELETE and gone.set())  # held until the end
    return gone

def agent_roster(session):
    from agent.node import AgentNode
    from swarm.core.lifecycle import ShutdownFlag
    from swarm.core.transport import ZenohBus

    class Inbox(queue.Queue):
        gone = threading.Event()
        def put(self, item, *a, **k):
            super().put(item, *a, **k)
            if item[0] == "roster" and item[3] == (1, False):
                self.gone.set()

    node = AgentNode(ZenohBus(session), "zlog", 0, ShutdownFlag(install=False))
    node.inbox = Inbox()
    node.open()
    return node.inbox.gone

if mode == "node":  # a node process as swarm up spawns it
    from swarm.core.lifecycle import node_main, node_parser
    sys.exit(node_main(node_parser("zlog", None), ["--connect", ep, "--run", "zlog"], lambda a: provoke(without_history) or 0))
if mode == "terminal":  # a command in the user's terminal
    from swarm.core.lifecycle import init_zenoh_log
    init_zenoh_log(terminal=True)
    provoke(without_history)
if mode == "agent":  # the agent's own roster subscription, with Zenoh's errors shown
    zenoh.init_log_from_env_or("error")
    provoke(agent_roster)
'''


def _child(mode: str) -> tuple[int, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "NO_COLOR")}
    env["PYTHONPATH"] = str(REPO)
    p = subprocess.run([sys.executable, "-c", CHILD, mode, f"tcp/127.0.0.1:{free_loopback_port()}"], capture_output=True, text=True, timeout=60, cwd=REPO, env=env)
    return p.returncode, p.stdout + p.stderr


def test_a_node_process_logs_zenohs_errors_as_plain_text():
    rc, out = _child("node")
    assert rc == 0, out
    assert "ERROR" in out and "Unknown token" in out, out  # the provocation does make Zenoh log: the next tests can fail
    assert "\x1b[" not in out, out  # no ANSI colour codes in logs/<role>.log


def test_a_command_in_the_terminal_shows_none_of_zenohs_lines():
    rc, out = _child("terminal")
    assert rc == 0, out
    assert "Unknown token" not in out and "zenoh::" not in out, out


def test_the_agents_roster_sees_an_older_token_go_without_a_zenoh_error():
    # a liveliness subscriber without history is told of the undeclaration of a token it never
    # saw declared, which Zenoh logs as an error: the agent's roster subscriber has history
    rc, out = _child("agent")
    assert rc == 0, out
    assert "Unknown token" not in out, out
