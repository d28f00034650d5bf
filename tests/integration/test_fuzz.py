"""Hostile input on a running `swarm up` from a member gone wrong: a Zenoh session that holds the
run's key (so its messages pass the seal, swarm/core/seal.py; a stranger's would all be dropped as
`unsigned`, test_fuzz_flood.py) publishes bad messages of every class on the real keys of the agents
(in/, control, sim/state), the proxy (out/), the sim (cmd/) and the supervisor (metrics/,
decision/); everything also reaches the recorder. Each message is dropped with the reason this file
predicts, counted in summary.json per process; no process crashes, no solve is refused for
non-finite data, and the run's result equals the in-process engine's. Each hostile message has a
seq of its own (incarnation FORGED of its sender), so none is dropped as a replay.

Both runs are at zero delay, lock-step, with periods long enough that no deadline is missed on a
loaded machine (a missed deadline would change the result without any attack).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import Counter, defaultdict

import msgpack
import numpy as np
import zenoh

from agent.messages import CopyMsg
from swarm.core.errors import MessageError
from swarm.core.keys import in_key, out_key
from swarm.core.seal import KEY_ENV, RunKey
from swarm.core.transport import client_config
from swarm.core.wire import MAX_BYTES, Stamper, decode, encode
from swarm.recorder.reader import network_messages
from swarm.recorder.seqs import INCARNATION_SHIFT
from swarm.run.inproc import run_plan
from swarm.run.spec import RunSpec
from tests.integration.util import Proc, keyed, start_up, wait_for

FRAGMENTED = 64 * 1024  # larger than one Zenoh batch: sent in fragments
BIG_GAP_S = 0.1
FORGED = 7  # the seq incarnation of the hostile messages: seqs of their own, never a real sender's


class Attack:
    """The hostile messages, each with the process(es) that must drop it and the reason; sealed with
    the run's key `key` (hex)."""

    def __init__(self, run: str, seed: int, key: str) -> None:
        self.run, self.key = run, RunKey.from_hex(key)
        self.rng = np.random.default_rng(seed)
        self.msgs: list[tuple[str, bytes]] = []
        self.expect: dict[str, Counter] = defaultdict(Counter)  # process -> reason -> count
        self.sent: Counter = Counter()  # class -> count
        self._seq: Counter = Counter()  # per claimed sender

    def _own_seq(self, data: bytes) -> bytes:
        try:
            env = msgpack.unpackb(data, raw=False, strict_map_key=False)
        except Exception:  # noqa: BLE001 - not msgpack: nothing to stamp
            return data
        if not isinstance(env, dict) or type(env.get("seq")) is not int or not isinstance(env.get("src"), (int, str)):
            return data
        self._seq[env["src"]] += 1
        return _pack({**env, "seq": (FORGED << INCARNATION_SHIFT) | self._seq[env["src"]]})

    def add(self, cls: str, key: str, data: bytes, **who: str) -> None:
        data = self._own_seq(data)
        self.msgs.append((key, data))
        self.sent[cls] += 1
        for proc, reason in who.items():
            self.expect[proc.replace("_", "-")][reason] += 1

    def garbage(self) -> bytes:
        # 0xc1 is the one byte msgpack never uses: not msgpack, whatever follows
        return b"\xc1" + self.rng.bytes(int(self.rng.integers(0, 200)))

    def publish(self, session: zenoh.Session) -> None:
        pubs: dict[str, zenoh.Publisher] = {}
        for key, data in self.msgs:
            p = pubs.get(key) or pubs.setdefault(key, session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK))
            big = len(data) > FRAGMENTED
            if big:  # apart from the burst, in which Zenoh has lost fragmented messages (_check_rejections)
                time.sleep(BIG_GAP_S)
            p.put(data, attachment=self.key.tag(key, data))
            if big:
                time.sleep(BIG_GAP_S)


def _env(data: bytes) -> dict:
    return msgpack.unpackb(data, raw=False)


def _pack(env: dict) -> bytes:
    return msgpack.packb(env, use_bin_type=True)


def _arr(a: np.ndarray, dtype: str = "<f8") -> dict:
    a = np.ascontiguousarray(a, dtype=dtype)
    return {"dtype": dtype, "shape": list(a.shape), "data": a.tobytes()}


def copy_variants(run: str, src: int, dst: int, K: int, rng) -> dict[str, tuple[bytes, str]]:
    """One copy message src -> dst broken in each way, with the reason a receiver that pins the
    shapes gives; `future` and `shape` decode without shapes (the proxy passes them on)."""
    st = Stamper(run, src)  # seq 1: a forged message duplicates the real sender's first seq
    good = CopyMsg(src, dst, 1, rng.normal(size=(K + 1, 4)), rng.normal(size=(K, 2)), rng.normal(size=(K + 1, 4)), rng.normal(size=(K, 2)), 0.1, 0.001)
    base = _env(st.message(good))

    def mod(f) -> bytes:
        e = _env(_pack(base))
        f(e)
        return _pack(e)

    nan_x = base["payload"]["x"] | {"data": np.where(np.arange((K + 1) * 4) == 5, np.nan, 0.0).tobytes()}
    return {
        "wrong version": (mod(lambda e: e.update(v=2)), "version"),
        "missing field": (mod(lambda e: e["payload"].pop("lam")), "schema"),
        "missing header": (mod(lambda e: e.pop("seq")), "schema"),
        "wrong dtype": (mod(lambda e: e["payload"].update(x=_arr(np.zeros((K + 1, 4)), "<i8"))), "dtype"),
        "wrong type": (mod(lambda e: e["payload"].update(rho="0.1")), "schema"),
        "NaN array": (mod(lambda e: e["payload"].update(x=nan_x)), "non_finite"),
        "Inf scalar": (mod(lambda e: e["payload"].update(rho=float("inf"))), "non_finite"),
        "huge array": (mod(lambda e: e["payload"].update(x=_arr(np.zeros((MAX_BYTES // 8 + 64, 1))))), "too_large"),
        "spoofed src": (mod(lambda e: e.update(src=dst + 1 if dst + 1 != src else dst + 2)), "key"),
        "wrong run": (mod(lambda e: e.update(run=run + "x")), "run"),
        "kind not of the round": (encode("consensus", run, src, dst, 1, 1, {"z": good.x, "w": good.u}), "key"),
        "wrong shape": (mod(lambda e: e["payload"].update(x=_arr(np.zeros((K - 2, 4))))), "shape"),
        "future it": (mod(lambda e: e.update(it=10**6)), "future"),
    }


def control_attacks(a: Attack, run: str, receivers: list[str]) -> None:
    key = f"swarm/{run}/control"
    up = Stamper(run, "up")
    wrong_run = Stamper(run + "x", "up").make("control", "all", -1, {"cmd": "stop", "reason": "attack"})
    spoofed = Stamper(run, 1).make("control", "all", -1, {"cmd": "stop", "reason": "attack"})  # a stop from an agent, not the supervisor
    old = _env(up.make("control", "all", -1, {"cmd": "stop"}))
    old["v"] = 0
    for _ in range(5):
        a.add("not msgpack", key, a.garbage(), **{r: "malformed" for r in receivers})
    for _ in range(3):
        a.add("wrong run", key, wrong_run, **{r: "run" for r in receivers})
        a.add("spoofed src", key, spoofed, **{r: "key" for r in receivers})
        a.add("wrong version", key, _pack(old), **{r: "version" for r in receivers})


def agent_and_proxy_attacks(a: Attack, run: str, K: int) -> None:
    """To agent 0 directly (in/0/1/lg) and through the proxy (out/1/0/lg)."""
    for _ in range(20):
        a.add("not msgpack", in_key(run, 0, 1, "lg"), a.garbage(), agent_0="malformed")
        a.add("not msgpack", out_key(run, 1, 0, "lg"), a.garbage(), proxy="malformed", recorder="malformed")
    for cls, (data, reason) in copy_variants(run, 1, 0, K, a.rng).items():
        for _ in range(3):
            # too large for anyone: the recorder refuses it before its seal is even checked
            a.add(cls, in_key(run, 0, 1, "lg"), data, agent_0=reason, **({"recorder": reason} if reason == "too_large" else {}))
            if reason in ("shape", "future"):  # valid without pinned shapes: the proxy forwards, the agent drops
                a.add(cls, out_key(run, 1, 0, "lg"), data, agent_0=reason)
            else:
                a.add(cls, out_key(run, 1, 0, "lg"), data, proxy=reason, recorder=reason)


def _attack_when(ep: str, run: str, p: Proc, ready_key: str, ready, attack: Attack) -> None:
    """Connect to the run's router, wait until `ready(envelope)` on `ready_key`, publish everything."""
    seen = threading.Event()

    def on(sample) -> None:
        try:
            env = decode(sample.payload.to_bytes(), run=run, key=str(sample.key_expr))
        except MessageError:
            return
        if ready(env):
            seen.set()

    p.wait_line("pids:", 60)  # the router is listening
    with zenoh.open(client_config(ep)) as s:
        sub = s.declare_subscriber(ready_key, on)
        wait_for(seen.is_set, 60, f"the run to reach the attack point ({ready_key})")
        attack.publish(s)
        sub.undeclare()


def _check_rejections(s: dict, attack: Attack) -> None:
    by = s["messages"]["rejected_by_process"]
    for proc, want in attack.expect.items():
        got = Counter(by.get(proc, {}))
        # Zenoh itself may lose a fragmented >1 MiB message in a burst (eclipse-zenoh/zenoh#1494,
        # #2258): what arrives is dropped as too_large, but not every one need arrive. Sent inside
        # the burst, 1 of 4 runs here lost one (and a CI run all 3 to the proxy); with the gaps of
        # Attack.publish, 12 of 12 runs delivered all
        big_got, big_want = got.pop("too_large", 0), want.get("too_large", 0)
        assert (big_want == 0 and big_got == 0) or 1 <= big_got <= big_want, (proc, big_got, big_want)
        assert got == want - Counter({"too_large": big_want}), (proc, dict(got), dict(want))
    for proc, got in by.items():  # nobody else dropped anything, and no solve was refused
        if proc not in attack.expect:
            assert got == {}, (proc, got)
    total = sum(sum(c.values()) for p, c in attack.expect.items() if p != "recorder")
    assert total - sum(c["too_large"] for c in attack.expect.values()) <= s["messages"]["rejected"] <= total


def _check_recorded(out: str, attack: Attack) -> None:
    """Every hostile message reached the recorder (the oversized ones are counted, not stored)."""
    rec = Counter(network_messages(os.path.join(out, "run.mcap")))
    want = Counter((k, d) for k, d in attack.msgs if len(d) <= MAX_BYTES)
    assert not want - rec, "hostile messages missing from the recording"


def test_trajopt_run_under_attack_drops_and_counts_everything_result_unchanged(tmp_path):
    run, K = "fuzztraj", 12
    env = keyed()
    p, ep, out = start_up(tmp_path, run, "--agents", "3", "--iterations", "8", "--horizon", str(K), "--period-ms", "700", env=env)
    a = Attack(run, seed=7, key=env[KEY_ENV])
    agents = ["agent_0", "agent_1", "agent_2"]
    agent_and_proxy_attacks(a, run, K)
    control_attacks(a, run, agents + ["proxy", "recorder"])
    for _ in range(5):
        a.add("not msgpack", f"swarm/{run}/metrics/0", a.garbage(), up="malformed", recorder="malformed")
    spoof_dec = Stamper(run, 0).make("decision", 1, 1, {"round": "lg", "src": 0, "dst": 1, "it": 1, "delay": 0, "dropped": True})
    for _ in range(3):
        a.add("spoofed src", f"swarm/{run}/decision/0/1/lg", spoof_dec, up="key", recorder="key")
    try:
        _attack_when(ep, run, p, f"swarm/{run}/metrics/*", lambda e: e.kind == "metrics" and e.payload["t"] >= 0, a)
        rc = p.wait(90)
    finally:
        p.kill_tree()
    assert rc in (0, 1), p.text  # completed (1: the short plan misses its goals)
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    _check_rejections(s, a)
    _check_recorded(out, a)
    # the forged messages have seqs of their own (incarnation FORGED): the real senders' are whole,
    # and the forged ones that decode are tallied apart (the others are counted by reason)
    seq = s["messages"]["seq"]
    real = {w: v for w, v in seq["per_source"].items() if "#" not in w}
    assert sum(v["missing"] for v in real.values()) == 0 and seq["duplicates"] == 0, seq
    assert seq["per_source"][f"1#{FORGED}"]["received"] == 6, seq  # the future and shape variants to the proxy
    assert s["timings"]["late_iterations"] == 0, "an agent overran its period: too loaded to compare results"
    c = s["config"]
    plan = RunSpec.from_dict({"one_shot": {k: c[k] for k in ("scenario", "admm", "delay", "iterations", "goal_tol")}}).schedule
    assert plan.delay.delay_prob == 0 and plan.delay.drop_prob == 0  # zero delay: the engine is the reference
    ref = run_plan(plan)
    tr = np.load(os.path.join(out, "trajectories.npz"))
    np.testing.assert_allclose(tr["x"], ref.x, atol=1e-6, rtol=0)
    np.testing.assert_allclose(tr["u"], ref.u, atol=1e-6, rtol=0)
    print("trajopt attack:", dict(a.sent), "->", {k: dict(v) for k, v in a.expect.items()})
