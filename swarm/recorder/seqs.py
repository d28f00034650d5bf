"""Nothing lost: which of every publisher's sequence numbers reached the recording.

Every sender stamps its messages with one `seq` counter across all its keys (envelope.Stamper),
so the numbers a publisher used are 1..max and every one missing from the recording is a
message lost on the way (a dead proxy, a recorder restart, an overrun). A sender restarted by
`swarm up` stamps seq = incarnation << 32 | counter, so each incarnation counts on its own
(`proxy`, `proxy#1`, ...). Messages on `in/` are the proxy's forwarded copies of `out/` ones (the
sender's seq, recorded twice by design) and are not counted here. Messages that do not decode
are counted by reason. The recorder tallies live and stores the tally in the file's metadata
at finish(); a file whose recorder was killed is tallied again from its messages.
"""

from __future__ import annotations

import bisect
import json
from collections import Counter
from pathlib import Path

from swarm.core.errors import MessageError
from swarm.core.wire import decode
from swarm.recorder.reader import MAGIC, READ_ERRORS, iter_recording, recording_parts

__all__ = ["INCARNATION_SHIFT", "TALLY_METADATA", "SeqTally", "recording_parts", "seq_report", "tally_of_recording"]

INCARNATION_SHIFT = 32
TALLY_METADATA = "seq_tally"


class _Ranges:
    """A set of positive ints as sorted disjoint [lo, hi] ranges (in-order arrivals stay O(1))."""

    def __init__(self) -> None:
        self.lo: list[int] = []
        self.hi: list[int] = []

    def add_range(self, lo: int, hi: int) -> int:
        """Adds lo..hi; returns how many of them were in already."""
        i = bisect.bisect_left(self.hi, lo - 1)  # first range that ends at or after lo - 1
        j = i
        overlap = 0
        new_lo, new_hi = lo, hi
        while j < len(self.lo) and self.lo[j] <= hi + 1:
            overlap += max(0, min(hi, self.hi[j]) - max(lo, self.lo[j]) + 1)
            new_lo, new_hi = min(new_lo, self.lo[j]), max(new_hi, self.hi[j])
            j += 1
        self.lo[i:j], self.hi[i:j] = [new_lo], [new_hi]
        return overlap

    def __contains__(self, v: int) -> bool:
        i = bisect.bisect_right(self.lo, v) - 1
        return i >= 0 and v <= self.hi[i]

    def add(self, v: int) -> bool:
        """Adds v; False if it was already in (a duplicate)."""
        i = bisect.bisect_right(self.lo, v) - 1
        if i >= 0 and v <= self.hi[i]:
            return False
        left = i >= 0 and self.hi[i] == v - 1
        right = i + 1 < len(self.lo) and self.lo[i + 1] == v + 1
        if left and right:
            self.hi[i] = self.hi[i + 1]
            del self.lo[i + 1], self.hi[i + 1]
        elif left:
            self.hi[i] = v
        elif right:
            self.lo[i + 1] = v
        else:
            self.lo.insert(i + 1, v)
            self.hi.insert(i + 1, v)
        return True

    @property
    def count(self) -> int:
        return sum(h - l + 1 for l, h in zip(self.lo, self.hi))

    @property
    def max(self) -> int:
        return self.hi[-1] if self.hi else 0

    def as_list(self) -> list[list[int]]:
        return [[l, h] for l, h in zip(self.lo, self.hi)]


class SeqTally:
    """Per source: the sequence numbers seen, duplicates; and messages that did not decode, by reason."""

    def __init__(self, run: str) -> None:
        self.run = run
        self.seen: dict[str, _Ranges] = {}
        self.duplicates: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()

    @staticmethod
    def source(src: int | str, seq: int) -> tuple[str, int]:
        inc, n = seq >> INCARNATION_SHIFT, seq & ((1 << INCARNATION_SHIFT) - 1)
        return (str(src) if inc == 0 else f"{src}#{inc}"), n

    def add(self, key: str, data: bytes) -> str | None:
        """Tallies one recorded envelope; returns its kind when it decodes (None for a message that
        does not, and for an `in` copy, which is not decoded here)."""
        parts = key.split("/")
        if len(parts) >= 3 and parts[2] == "in":
            return None  # the proxy's copy of an out/ message: the sender's seq once more
        try:
            env = decode(data, run=self.run, key=key)
        except MessageError as e:
            self.rejected[e.reason] += 1
            return None
        if env.seq < 1:
            self.rejected["seq"] += 1  # senders count from 1
            return env.kind
        who, n = self.source(env.src, env.seq)
        if n < 1:
            self.rejected["seq"] += 1
            return env.kind
        r = self.seen.get(who)
        if r is None:
            r = self.seen[who] = _Ranges()
        if not r.add(n):
            self.duplicates[who] += 1
        return env.kind

    def merge(self, other: SeqTally) -> None:
        for who, r in other.seen.items():
            mine = self.seen.setdefault(who, _Ranges())
            for lo, hi in r.as_list():
                self.duplicates[who] += mine.add_range(lo, hi)
        self.duplicates.update(other.duplicates)
        self.rejected.update(other.rejected)

    def to_json(self) -> str:
        return json.dumps({"run": self.run, "seen": {w: r.as_list() for w, r in self.seen.items()}, "duplicates": dict(self.duplicates), "rejected": dict(self.rejected)}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> SeqTally:
        d = json.loads(text)
        t = cls(d["run"])
        for w, ranges in d["seen"].items():
            r = t.seen[w] = _Ranges()
            for lo, hi in ranges:
                r.add_range(lo, hi)
        t.duplicates.update(d["duplicates"])
        t.rejected.update(d["rejected"])
        return t

    def report(self) -> dict:
        """summary.json's `messages.seq`: per source received / max seq / missing / duplicates."""
        per = {}
        for who in sorted(self.seen):
            r = self.seen[who]
            per[who] = {"received": r.count, "max_seq": r.max, "missing": r.max - r.count, "duplicates": int(self.duplicates.get(who, 0))}
        return {
            "per_source": per,
            "missing": int(sum(v["missing"] for v in per.values())),
            "duplicates": int(sum(v["duplicates"] for v in per.values())),
            "undecodable_by_reason": dict(sorted(self.rejected.items())),
        }


def tally_of_recording(path: Path, run: str) -> SeqTally:
    """The recorder's tally from the file's metadata; a file without it (killed recorder) is tallied from its messages."""
    from mcap.reader import make_reader


    def finished(p: Path) -> bool:
        with open(p, "rb") as fh:
            fh.seek(max(0, p.stat().st_size - len(MAGIC)))
            return fh.read() == MAGIC

    found = None
    try:
        with open(path, "rb") as fh:
            if finished(path):
                for m in make_reader(fh).iter_metadata():
                    if m.name == TALLY_METADATA:
                        found = m.metadata.get("tally")
    except READ_ERRORS:
        found = None
    if found is not None:
        return SeqTally.from_json(found)
    t = SeqTally(run)
    for m in iter_recording(path):
        if m.fmt == "envelope":
            t.add(m.topic, m.data)
    return t


def seq_report(path: Path, run: str) -> dict:
    """The merged tally of a run's recording and its continuation files, as summary.json reports it."""
    parts = recording_parts(path)
    t = SeqTally(run)
    for p in parts:
        t.merge(tally_of_recording(p, run))
    rep = t.report()
    rep["files"] = len(parts)
    return rep
