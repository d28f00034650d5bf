"""A forger: a client with no credentials that joins an open run's router, overhears every key and
replays the run's own messages with their fields altered, well formed but untrue. Used by the flood
tests and by `scripts/diag/flood_up.py` (the same attack against a whole quick start).

Every variant of one overheard envelope (`variants`):

* each counter field (`it`, `seq`, `sent`, and the payload's `step`, `t`, `epoch_ns`, `period_ns`,
  `reached`, `fallbacks`, `iterations`) moved to +10^12, to -5, and to +1 ahead of the newest value
  the forger has heard for that key (the run's clock as a stranger sees it);
* the sender spoofed: `src` set to every other member the forger has heard of and to an unknown id
  (the key rewritten to match, so the variant passes the key check);
* every payload field stringified;
* an 8 MB payload; garbage; the message cut in half;
* the message as it was, with the seal it was heard with (a replay).

A forger hears each message's seal (its Zenoh attachment) too: half of the variants carry the seal
of the message they were made from (which no longer matches: `forged`), half none (`unsigned`).
It also declares liveliness tokens of members and of strangers (`roster/sim`, `roster/0`, an id
no run has) and takes them back mid-run.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import msgpack
import zenoh

from swarm.core.transport import client_config

__all__ = ["COUNTERS", "Forger", "variants"]

COUNTERS = ("step", "t", "epoch_ns", "period_ns", "reached", "fallbacks", "iterations")
_BIG = 10**12
_HUGE = b"\0" * (8 << 20)


def _section(key: str) -> str:
    parts = key.split("/")
    return parts[2] if len(parts) > 2 else ""


def _respell(key: str, env: dict, src) -> str | None:
    """The key of `env` sent by `src` instead (None when the key names no sender)."""
    parts = key.split("/")
    sec = _section(key)
    if sec == "out" and len(parts) == 6 and isinstance(src, int):
        parts[3] = str(src)
    elif sec == "in" and len(parts) == 6 and isinstance(src, int):
        parts[4] = str(src)
    elif sec in ("metrics", "cmd") and len(parts) == 4:
        parts[3] = str(src)
    else:
        return None
    return "/".join(parts)


def variants(key: str, data: bytes, newest: dict, members: set) -> list[tuple[str, str, bytes]]:
    """(what, key, bytes) of the forged versions of one overheard envelope. `newest`: the largest
    value heard so far per (section, field); `members`: the senders heard of."""
    try:
        env = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception:  # noqa: BLE001 - not an envelope: nothing to forge from it
        return []
    if not isinstance(env, dict) or not isinstance(env.get("payload"), dict):
        return []
    sec, p = _section(key), env["payload"]
    pack = lambda e: msgpack.packb(e, use_bin_type=True)  # noqa: E731
    out: list[tuple[str, str, bytes]] = []
    for f in ("it", "seq", "sent"):
        if isinstance(env.get(f), int):
            base = max(newest.get((sec, f), env[f]), env[f])
            for what, v in (("+1e12", env[f] + _BIG), ("-5", -5), ("+1", base + 1)):
                out.append((f"{f} {what}", key, pack({**env, f: v})))
    for f in COUNTERS:
        if isinstance(p.get(f), (int, float)) and not isinstance(p.get(f), bool):
            base = max(newest.get((sec, f), p[f]), p[f])
            for what, v in (("+1e12", p[f] + _BIG), ("-5", -5), ("+1", base + 1)):
                out.append((f"{f} {what}", key, pack({**env, "payload": {**p, f: type(p[f])(v)}})))
    for src in sorted(members - {env.get("src")}, key=str)[:4] + [9999]:
        k = _respell(key, env, src)
        if k is not None:
            dst = env.get("dst")
            out.append(("spoofed src", k, pack({**env, "src": src, "dst": dst})))
    for f, v in list(p.items())[:6]:
        out.append((f"{f} as str", key, pack({**env, "payload": {**p, f: str(v)[:40] if not isinstance(v, str) else 7}})))
    out.append(("8 MB", key, pack({**env, "payload": {**p, "pad": _HUGE}})))
    out.append(("garbage", key, b"\xc1" + bytes(range(40))))
    out.append(("cut in half", key, data[: max(1, len(data) // 2)]))
    return out


class Forger:
    """Overhears `swarm/<run>/**` from the start; between `after_s` and `after_s + for_s` seconds
    from the run's start (the first agent message heard) it answers what it hears with `variants`, at most `limit` in all.
    `sent` counts the variants by what they forge."""

    def __init__(self, ep: str, run: str, after_s: float = 0.0, for_s: float = 1e9, limit: int = 20000) -> None:
        self.ep, self.run, self.after_s, self.for_s, self.limit = ep, run, after_s, for_s, limit
        self.sent: Counter = Counter()
        self.heard: Counter = Counter()
        self.stop = threading.Event()
        self._q: list[tuple[str, bytes, bytes | None]] = []
        self.phase = "setup"  # of the run as the forger hears it: setup, start (its first second), run
        self._started: float | None = None
        self.by_phase: Counter = Counter()  # (phase, what) -> variants sent
        self._newest: dict = {}
        self._members: set = set()
        self._mine: set[int] = set()
        self._t0: float | None = None
        self._lock = threading.Lock()
        self.t = threading.Thread(target=self._run, daemon=True)

    @property
    def total(self) -> int:
        return sum(self.sent.values())

    def _on(self, sample) -> None:
        data = sample.payload.to_bytes()
        key = str(sample.key_expr)
        tag = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self._lock:
            if hash(data) in self._mine or "/roster/" in key:
                return
            try:
                env = msgpack.unpackb(data, raw=False, strict_map_key=False)
            except Exception:  # noqa: BLE001
                return
            if not isinstance(env, dict):
                return
            sec = _section(key)
            if self._t0 is None:
                self._t0 = time.monotonic()
            p0 = env.get("payload") if isinstance(env.get("payload"), dict) else {}
            if sec == "control" and p0.get("cmd") == "start" and self._started is None:
                self._started = time.monotonic()
            self._members.add(env.get("src"))
            for f in ("it", "seq", "sent"):
                if isinstance(env.get(f), int) and abs(env[f]) < _BIG:
                    self._newest[(sec, f)] = max(self._newest.get((sec, f), env[f]), env[f])
            p = env.get("payload") if isinstance(env.get("payload"), dict) else {}
            for f in COUNTERS:
                if isinstance(p.get(f), (int, float)) and not isinstance(p.get(f), bool) and abs(p[f]) < _BIG:
                    self._newest[(sec, f)] = max(self._newest.get((sec, f), p[f]), p[f])
            # a little of every kind of message, through the whole run (its newest counters)
            if self.heard[sec] < 30 or len(self._q) < 20:
                self.heard[sec] += 1
                self._q.append((key, data, tag))

    def _active(self) -> bool:
        if self._t0 is None:
            return False
        el = time.monotonic() - self._t0
        if self._started is not None:
            self.phase = "start" if time.monotonic() - self._started < 1.0 else "run"
        return self.after_s <= el < self.after_s + self.for_s

    def _tokens(self, s) -> list:
        """Liveliness tokens of members and strangers, declared while the forger is active."""
        return [s.liveliness().declare_token(f"swarm/{self.run}/roster/{who}") for who in ("sim", "0", "4242", "proxy")]

    def _run(self) -> None:
        deadline = time.monotonic() + 30
        while True:  # the router listens once swarm up has started it
            try:
                s = zenoh.open(client_config(self.ep))
                break
            except Exception:  # noqa: BLE001 - not up yet
                if time.monotonic() > deadline or self.stop.is_set():
                    return
                time.sleep(0.05)
        with s:
            sub = s.declare_subscriber(f"swarm/{self.run}/**", self._on)
            tokens: list = []
            declared = False
            n = 0
            while not self.stop.is_set() and self.total < self.limit:
                with self._lock:
                    batch, self._q = self._q[-40:], []
                    newest, members = dict(self._newest), set(self._members)
                active = self._active()
                if active and not declared:
                    tokens, declared = self._tokens(s), True
                elif tokens and (not active or self.phase == "run" and n > 400):
                    for t in tokens:  # taken back mid-run: a member's token must not take its member with it
                        t.undeclare()
                    tokens = []
                if active:
                    for key, data, tag in batch:
                        for what, k, v in variants(key, data, newest, members) + [("replayed as is", key, data)]:
                            with self._lock:
                                self._mine.add(hash(v))
                            n += 1
                            seal = tag if what == "replayed as is" or n % 2 == 0 else None
                            try:
                                s.put(k, v, attachment=seal)
                            except Exception:  # noqa: BLE001 - the router refused it (too large): not sent
                                continue
                            self.sent[what] += 1
                            self.by_phase[(self.phase, what)] += 1
                time.sleep(0.02)
            for t in tokens:
                t.undeclare()
            sub.undeclare()
