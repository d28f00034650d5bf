"""What a deployed run's messages say, for either schedule: one `RunLog`, filled live by the
supervisor or read back from the recording by `read_log` (the source of truth), and turned into
summary.json by `swarm.recorder.summary.summarize`.

Common to both schedules: the setup (the RunSpec), the supervisor's start and finish facts, every
agent's per-iteration metrics and final, the proxy's counters, the delay decisions when they were
logged, the recorded message counts and the sequence tally. One-shot runs add each agent's own
plan and link data (for plots); receding-horizon runs every `sim/state`, every `cmd` and the
sim's `sim_final`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from swarm.core.errors import ConfigError, MessageError, RecordingError
from swarm.core.keys import SIM, SUPERVISOR, control_key, is_proxy, parse_key, sim_state_key
from swarm.core.wire import decode
from swarm.recorder.iteration import MetricsRecord, metrics_record
from swarm.recorder.reader import RecordedMessage, open_recording
from swarm.recorder.seqs import INCARNATION_SHIFT, SeqTally, seq_report
from swarm.run.build import build_scenario
from swarm.run.spec import RunSpec

__all__ = ["PROGRESS_EVERY", "LogBuilder", "RunLog", "is_receding_recording", "merge_proxy_stats", "read_log", "read_results", "setup_of_recording"]

PROGRESS_EVERY = 500  # messages between two calls of a progress callback


@dataclass
class RunLog:
    spec: RunSpec  # the run's schedule (robot count as run) and sim options
    n: int
    run: str
    deploy: dict = field(default_factory=dict)  # the supervisor's `finish` facts (+ start's period and phases)
    metrics: dict[int, dict[int, MetricsRecord]] = field(default_factory=dict)  # agent -> t -> compact record
    finals: dict[int, dict] = field(default_factory=dict)
    proxy_stats: dict = field(default_factory=dict)  # merged over the proxy's incarnations
    decisions: int = 0  # delay decisions recorded (only with --log-decisions)
    dropped_decisions: int = 0
    counts: Counter = field(default_factory=Counter)  # raw messages per topic that reached the recorder
    record: str = "all"  # what the recording kept (swarm.recorder.modes); "none": there is no recording
    seq: dict = field(default_factory=dict)  # swarm.recorder.seqs.seq_report of the recording
    skipped: Counter = field(default_factory=Counter)  # messages not used, by reason (bad or hostile ones)
    start_ns: int = 0
    end_ns: int = 0
    # one-shot, for plots: each agent's latest own plan (z_i, or FC's plan); agent -> t -> (stale_gl_src, rho)
    plans: dict[int, np.ndarray] = field(default_factory=dict)
    links: dict[int, dict[int, tuple[tuple[int, ...], tuple[float, ...]]]] = field(default_factory=dict)
    # receding horizon: (log ns, sim/state payload) in log order, (log ns, robot, cmd payload), the sim's final
    states: list[tuple[int, dict]] = field(default_factory=list)
    cmds: list[tuple[int, int, dict]] = field(default_factory=list)
    sim_final: dict | None = None

    @property
    def schedule(self):
        return self.spec.schedule

    @property
    def receding(self) -> bool:
        return self.spec.receding

    @property
    def scenario(self):
        """A receding-horizon run's scenario, as the sim built it."""
        return build_scenario(self.schedule, self.n)


def merge_proxy_stats(by_incarnation: dict[tuple[str, int], dict]) -> dict:
    """The proxy's counts over all its incarnations (swarm up restarts a dead proxy; each one
    counts from zero and is told apart by its seq's upper bits) and, on a run across hosts, over
    its shards: keyed by (proxy, incarnation)."""
    if not by_incarnation:
        return {}
    out: dict = {k: 0 for k in ("received", "forwarded", "dropped", "delayed")}
    rej: Counter = Counter()
    for _, p in sorted(by_incarnation.items()):
        for k in out:
            out[k] += int(p.get(k, 0))
        rej.update(p.get("rejected", {}))
    out["rejected"] = dict(sorted(rej.items()))
    out["incarnations"] = len(by_incarnation)
    return out


def setup_of_recording(rec) -> dict | None:
    """The config of the first valid setup control message, or None."""
    key = control_key(rec.run)
    for m in rec.messages(topics=[key]):
        try:
            env = decode(m.data, run=rec.run, key=m.topic)
        except MessageError:
            continue
        p = env.payload
        if p.get("cmd") == "setup" and isinstance(p.get("config"), dict):
            return {"config": p["config"], "n_agents": p.get("n_agents")}
    return None


def is_receding_recording(rec) -> bool:
    s = setup_of_recording(rec)
    if s is None:
        return False
    try:
        return RunSpec.from_dict(s["config"]).receding
    except ConfigError:
        return False


def _wanted(topic: str, run: str, own_round: str) -> bool:
    """What the log reads: control, metrics, decisions, the sim's state, commands, and each
    agent's own message of its round (z_i, or FC's plan); every other agent-to-agent message is
    counted, never decoded."""
    k = parse_key(topic)
    if k is None or k.run != run:
        return False
    if k.section == "out":
        return len(k.rest) == 3 and k.rest[2] == own_round
    return k.section in ("control", "metrics", "decision", "cmd") or (k.section == "sim" and k.rest == ("state",))


def _new_log(path, run: str, setup: dict | None, connect: str | None) -> tuple[RunLog, str]:
    """The empty log of a run from its setup, and the round on which each agent sends its own plan."""
    if setup is None:
        raise RecordingError(f"{path}: no setup message from {SUPERVISOR!r} in the recording, so no run configuration")
    try:
        spec = RunSpec.from_dict(setup["config"])
    except ConfigError as e:
        raise RecordingError(f"{path}: the setup message holds no valid run configuration ({e})") from None
    s = spec.schedule
    if spec.receding:
        n = setup["n_agents"] if isinstance(setup["n_agents"], int) and setup["n_agents"] >= 1 else s.n_agents
        spec = replace(spec, schedule=replace(s, n_agents=n))
    else:
        n = s.scenario.n_agents
    own_round = "lg" if s.method == "fc" else "gl"  # FC-Opt's plans go out in the lg round; ADMM's consensus in gl
    return RunLog(spec, n, run, deploy={"run": run, "listen": connect}), own_round


def _feed(log: RunLog, m: RecordedMessage, lo: int, hi: int, proxy_by_inc: dict) -> None:
    """One recorded envelope into the log; one that does not decode or make sense is counted as skipped."""
    try:
        env = decode(m.data, run=log.run, key=m.topic)
    except MessageError as e:
        log.skipped[e.reason] += 1  # recorded as sent; the live receivers dropped it too
        return
    try:
        _apply(log, env, parse_key(m.topic), m.log_time, lo <= m.log_time < hi, proxy_by_inc)
    except (KeyError, ValueError, TypeError, IndexError, AttributeError):
        log.skipped[f"bad_{env.kind}"] += 1  # decodes, but makes no sense for this run: skipped, never a crash


def read_log(path: Path, start_ns: int | None = None, end_ns: int | None = None, progress=None) -> RunLog:
    """The supervisor's view of a run from its MCAP alone. With a window, only metrics, plans,
    states and commands logged in [start_ns, end_ns) count; the setup, the finals and the end
    facts are read wherever they are. `progress(messages read, messages to read)` is called as it
    goes (the total from the summary section)."""
    rec = open_recording(path)
    run = rec.run
    log, own_round = _new_log(path, run, setup_of_recording(rec), rec.metadata.get("connect"))
    log.counts, log.record = rec.raw_counts(), rec.record
    lo = start_ns if start_ns is not None else -1
    hi = end_ns if end_ns is not None else 1 << 63
    topics = [c.topic for c in rec.channels if c.fmt == "envelope" and _wanted(c.topic, run, own_round)]
    total = rec.topic_count(topics)
    proxy_by_inc: dict[tuple[str, int], dict] = {}
    for k, m in enumerate(rec.messages(topics=topics)):
        if progress is not None and k % PROGRESS_EVERY == 0:
            progress(k, total)
        _feed(log, m, lo, hi, proxy_by_inc)
    if progress is not None:
        progress(total, total)
    log.start_ns, log.end_ns = max(lo, rec.start_ns), min(hi, rec.end_ns)
    log.proxy_stats = merge_proxy_stats(proxy_by_inc)
    log.seq = seq_report(path, run)
    return log


def read_results(path: Path) -> RunLog:
    """A run's results without reading its messages through: the setup and the supervisor's facts
    (the control channel: the few chunks that hold it), then the metrics channels (and the sim's
    state stream) from the end, newest first, only until every agent and the sim has had its last
    word (a final, or else its newest iteration or state: nothing it sent later is missing). What
    the verdict needs (finals, sim_final, setup, start and finish facts, the newest sim state); no
    per-iteration metrics, no sequence tally, and `skipped` counts only the bad messages among those read."""
    rec = open_recording(path)
    run = rec.run
    log, _ = _new_log(path, run, setup_of_recording(rec), rec.metadata.get("connect"))
    log.counts, log.record = rec.raw_counts(), rec.record
    proxy_by_inc: dict[tuple[str, int], dict] = {}
    everything = (-1, 1 << 63)
    for m in rec.messages(topics=[control_key(run)]):
        _feed(log, m, *everything, proxy_by_inc)
    waiting = {str(i) for i in range(log.n)} | ({SIM} if log.receding else set())
    tail = [c.topic for c in rec.channels if c.fmt == "envelope" and (k := parse_key(c.topic)) is not None and k.section == "metrics"]
    if log.receding:
        tail.append(sim_state_key(run))
    for m in rec.messages(topics=tail, reverse=True):
        try:
            env = decode(m.data, run=run, key=m.topic)
        except MessageError:
            continue
        who, k = str(env.src), env.kind
        newer_seen = (k == "final" and int(env.src) in log.finals) or (k == "sim_final" and log.sim_final is not None) or \
            (k == "proxy_stats" and (who, env.seq >> INCARNATION_SHIFT) in proxy_by_inc) or (k == "state" and log.states)
        if k in ("final", "sim_final", "proxy_stats", "state") and not newer_seen:
            _feed(log, m, *everything, proxy_by_inc)
        if k in ("final", "metrics", "sim_final", "state"):
            waiting.discard(who)
        if not waiting:
            break
    log.start_ns, log.end_ns = rec.start_ns, rec.end_ns
    log.proxy_stats = merge_proxy_stats(proxy_by_inc)
    return log  # without the sequence tally (read_log reads it; an older file's is counted by a scan)


class LogBuilder:
    """A RunLog built from a file's messages fed in file order, for a file without a summary section
    (its writer was killed): nothing is known until the setup arrives; it is the first control message."""

    def __init__(self, path, run: str, connect: str | None) -> None:
        self.path, self.run, self.connect = path, run, connect
        self.log: RunLog | None = None
        self.error: str | None = None
        self._own_round = ""
        self._proxy: dict[tuple[str, int], dict] = {}
        self._tally = SeqTally(run)

    def feed(self, m: RecordedMessage) -> None:
        if m.fmt != "envelope":
            return
        self._tally.add(m.topic, m.data)
        if self.error is not None:
            return
        if self.log is None:
            if m.topic != control_key(self.run):
                return
            try:
                p = decode(m.data, run=self.run, key=m.topic).payload
            except MessageError:
                return
            if p.get("cmd") != "setup" or not isinstance(p.get("config"), dict):
                return
            try:
                self.log, self._own_round = _new_log(self.path, self.run, {"config": p["config"], "n_agents": p.get("n_agents")}, self.connect)
            except RecordingError as e:
                self.error = str(e)
            return
        if _wanted(m.topic, self.run, self._own_round):
            _feed(self.log, m, -1, 1 << 63, self._proxy)

    def finish(self, counts: Counter, start_ns: int, end_ns: int) -> RunLog | None:
        if self.log is not None:
            self.log.counts = Counter({k: v for k, v in counts.items() if k.startswith("swarm/")})
            self.log.start_ns, self.log.end_ns = start_ns, end_ns
            self.log.proxy_stats = merge_proxy_stats(self._proxy)
            self.log.seq = {**self._tally.report(), "files": 1}
        return self.log


def _apply(log: RunLog, env, key, t: int, inside: bool, proxy_by_inc: dict) -> None:
    """One decoded message into the log. Raises KeyError / ValueError ... for one that decodes but
    makes no sense for the run."""
    k, p, n = env.kind, env.payload, log.n
    if not log.receding and not inside and k != "control":
        return  # a one-shot log's window holds every message but the run's configuration
    if k == "control":
        if p["cmd"] == "start":
            log.deploy.setdefault("period_ms", p.get("period_ns", 0) / 1e6)
            log.deploy.setdefault("phases", p.get("phases"))
            if not log.receding:
                log.deploy.setdefault("wait_for", p.get("n_agents"))
        elif p["cmd"] == "finish" and isinstance(p.get("deploy"), dict):
            log.deploy.update(p["deploy"])
    elif k == "decision":
        log.decisions += 1
        log.dropped_decisions += int(p["dropped"])
    elif k == "metrics":
        i = int(env.src)
        if inside:
            log.metrics.setdefault(i, {})[p["t"]] = metrics_record(p)
            if not log.receding:
                log.links.setdefault(i, {})[p["t"]] = (tuple(p["stale_gl_src"]), tuple(p["rho"]))
    elif k == "final":
        log.finals[int(env.src)] = p
    elif k == "proxy_stats" and is_proxy(str(env.src)):
        proxy_by_inc[(str(env.src), env.seq >> INCARNATION_SHIFT)] = p
    elif k in ("consensus", "plan") and key.section == "out" and not log.receding:
        if inside:
            log.plans[int(env.src)] = p["z"] if k == "consensus" else p["x"]
    elif k == "state" and key.section == "sim":
        if env.src != SIM or p["x"].ndim != 2 or p["x"].shape[0] != n:
            raise ValueError(f"state x of shape {p['x'].shape}, {n} robots")
        if inside:
            log.states.append((t, p))
    elif k == "cmd":
        i = int(env.src)
        if not 0 <= i < n:
            raise ValueError(f"cmd from robot {i}, robots are 0..{n - 1}")
        if inside:
            log.cmds.append((t, i, p))
    elif k == "sim_final" and env.src == SIM:
        mm = p["metrics"]
        if not isinstance(mm.get("steps"), int) or not isinstance(mm.get("config"), dict):
            raise ValueError("sim_final metrics without steps / config")
        log.sim_final = p
