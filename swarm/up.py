"""`swarm up`: the supervisor that owns a whole deployed run (DESIGN §4).

It opens the embedded Zenoh router (this process's session, router mode), spawns the
recorder, the proxy, for MPC runs the sim process (sim/node.py), and N agent processes (fresh interpreters, never a fork after
zenoh.open), waits for the roster, sends setup and start on the control key, shows live
progress, collects the agents' final plans (trajectory optimisation) or the sim's executed
trajectories (MPC) and writes summary.json + trajectories.npz beside run.mcap. The tree ends on completion, on SIGINT / SIGTERM and when any child or
agent dies — except, with `on_agent_loss="continue"` (MPC), an agent lost after the start: it is
reported and counted, its robot held in fallback by the sim, and an agent that rejoins under its id
is served the setup and start; every wait has a deadline and stubborn children are killed.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import zenoh

from bridge.delay import DelayConfig
from swarm.envelope import PROXY, RECORDER, SIM, SUPERVISOR, Stamper, control_key, decode, outside_window, sim_state_key
from swarm.errors import ConfigError, MessageError
from swarm.metrics import staleness_stats
from swarm.plan import PlanConfig, to_jsonable, write_outputs
from swarm.procs import ShutdownFlag, check_endpoint, check_run_id, router_config
from swarm.recorder.iteration import IterationRecord, iteration_record, stale_values
from swarm.recorder.reader import recording_counts
from swarm.recorder.seqs import INCARNATION_SHIFT, seq_report
from swarm.recorder.summary import merge_proxy_stats
from swarm.runconfig import Phases, SimOptions, mpc_setup_to_dict, plan_config_to_dict

__all__ = ["UpConfig", "UpResult", "Supervisor", "run_up", "AGENT_LOSS", "EXIT_OK", "EXIT_PLAN_FAILED", "EXIT_TREE_FAILED", "EXIT_INTERRUPTED"]

EXIT_OK = 0  # run completed, plan successful
EXIT_PLAN_FAILED = 1  # run completed, but the plan collides or misses a goal
EXIT_TREE_FAILED = 3  # a process died, a wait timed out, the router could not listen
EXIT_INTERRUPTED = 130

REPO_ROOT = Path(__file__).resolve().parent.parent
AGENT_LOSS = ("abort", "continue")


@dataclass(frozen=True)
class UpConfig:
    plan: PlanConfig | None  # trajectory optimisation (circle swap); None for an MPC run
    run: str
    out: Path
    agents: int = 8  # agent processes spawned here (ids 0..agents-1)
    wait_for: int | None = None  # agents (local + joined) present before the clock starts; None: `agents`
    listen: str = "tcp/127.0.0.1:7447"
    period_s: float = 1.0
    phases: Phases = field(default_factory=Phases)
    wait_timeout_s: float = 120.0  # for the roster (joiners) and for readiness
    start_lead_s: float = 0.5  # epoch = start message + this, so every agent has it in time
    progress: bool = True
    mpc: object | None = None  # swarm.mpc.MPCConfig: receding-horizon run with a sim process
    sim: SimOptions = field(default_factory=SimOptions)
    gui: bool = False  # the sim opens a PyBullet window
    render: Path | None = None  # the sim writes a GIF of the run here
    on_agent_loss: str = "abort"  # abort: an agent that dies ends the tree; continue (MPC): held in fallback, may rejoin
    secure: bool = False  # user/password auth + per-role ACL (swarm/secure.py); credentials in <out>/secure
    tls: bool = False  # TLS on the router endpoint also on loopback (always with --secure beyond loopback)

    def __post_init__(self) -> None:
        if (self.plan is None) == (self.mpc is None):
            raise ConfigError("plan/mpc", (self.plan, self.mpc), "exactly one of a trajopt plan or an MPC config")
        if self.on_agent_loss not in AGENT_LOSS:
            raise ConfigError("on_agent_loss", self.on_agent_loss, f"one of {', '.join(AGENT_LOSS)}")
        if self.on_agent_loss == "continue" and self.mpc is None:
            # one plan, fixed neighbourhoods, every agent's final is the result: a hole in it is no result
            raise ConfigError("on_agent_loss", self.on_agent_loss, "abort for trajectory optimisation (continue needs an MPC scenario: circle, warehouse, drones)")
        check_run_id(self.run)
        check_endpoint("listen", self.listen)
        if self.agents < 0:
            raise ConfigError("agents", self.agents, ">= 0 local agent processes")
        if self.n_expected < 2:
            raise ConfigError("wait_for", self.wait_for, ">= 2 agents in the run")
        if self.wait_for is not None and self.wait_for < self.agents:
            raise ConfigError("wait_for", self.wait_for, f">= --agents ({self.agents})")
        if not self.period_s > 0:
            raise ConfigError("period", self.period_s, "> 0")
        if not self.wait_timeout_s > 0:
            raise ConfigError("wait_timeout", self.wait_timeout_s, "> 0")
        if (self.tls or self.listen.startswith("tls/")) and not self.secure:
            raise ConfigError("--tls" if self.tls else "--listen", True if self.tls else self.listen, "TLS only with --secure (its certificates are generated per run)")

    @property
    def n_expected(self) -> int:
        return self.agents if self.wait_for is None else self.wait_for

    @property
    def connect(self) -> str:
        """Where local children connect: the listen endpoint, 0.0.0.0 replaced by loopback."""
        return self.listen.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


@dataclass
class UpResult:
    code: int
    reason: str
    summary: dict | None = None
    paths: list[Path] = field(default_factory=list)
    pids: dict[str, int] = field(default_factory=dict)


@dataclass
class _Child:
    role: str
    proc: subprocess.Popen
    log: Path
    expected_exit: bool = False
    module: str = ""
    args: list[str] = field(default_factory=list)


MAX_RESTARTS = 3  # of the proxy, and of the recorder, in one run; one that keeps dying is a tree failure


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


def _tail(path: Path, n: int = 5) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(lines[-n:])


class TreeFailure(Exception):
    pass


class Interrupted(Exception):
    pass


class Supervisor:
    def __init__(self, cfg: UpConfig, stop: ShutdownFlag | None = None, console=None) -> None:
        self.cfg = cfg
        self.stop = stop or ShutdownFlag()
        self.children: dict[str, _Child] = {}
        self.events: queue.Queue = queue.Queue()
        self.roster: set[str] = set()
        self.ever: set[str] = set()
        self.status: dict[str, str] = {}
        self.metrics: dict[int, dict[int, IterationRecord]] = defaultdict(dict)  # agent -> t -> compact record of its metrics
        self.finals: dict[int, dict] = {}
        self.proxy_stats: dict = {}  # merged over the proxy's incarnations
        self.proxy_stats_by_inc: dict[int, dict] = {}
        self.restarts: dict[str, int] = {}
        self.decisions = 0
        self.dropped_decisions = 0
        self.rejected: dict[str, int] = defaultdict(int)
        self.stamper = Stamper(cfg.run, SUPERVISOR)
        self.console = console
        self.session: zenoh.Session | None = None
        self.t_start = time.monotonic()
        self.log_dir = cfg.out / "logs"
        self.expected_roster: set[str] = set()  # agents in the run, once it has started
        self.plan = cfg.plan
        self.n = cfg.n_expected
        self.live = None  # rich Live display when on a terminal
        self._printed = 0
        self.wall_s: float | None = None  # set when the run is over (sent on `finish`)
        self.mpc = cfg.mpc
        self.sim_state: dict | None = None  # MPC: the newest sim state
        self.sim_final: dict | None = None
        self.state_msgs = 0
        self._printed_step = -1
        # --on-agent-loss continue: agents lost after the start (by id), every loss / rejoin in
        # order, and the setup / start that a rejoining agent is served until the sim counts it in
        self.started = False
        self.lost: dict[str, dict] = {}
        self.loss_log: list[dict] = []
        self.rejoining: dict[str, dict] = {}
        self._setup_msg: dict | None = None
        self._start_msg: dict | None = None
        self.security = None  # swarm.secure.SecureSetup of a --secure run
        self._state_shapes = None  # MPC: swarm.envelope.Shapes of the sim's state, once the scenario is known
        self.recordings: list[Path] = [cfg.out / "run.mcap"]  # run.mcap, then run.K.mcap of each restarted recorder

    # ---- zenoh ---------------------------------------------------------------------------------
    def _on_metrics(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            env = decode(sample.payload.to_bytes(), run=self.cfg.run, key=key)
        except MessageError as e:
            self.events.put(("rejected", e.reason, None))
            return
        self.events.put(("metrics", env.src, env))

    def _on_decision(self, sample: zenoh.Sample) -> None:
        try:
            env = decode(sample.payload.to_bytes(), run=self.cfg.run, key=str(sample.key_expr))
        except MessageError as e:
            self.events.put(("rejected", e.reason, None))
            return
        self.events.put(("decision", env.src, env.payload["dropped"]))

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            # shapes pinned (robot count, state size) once the scenario is known, as the agents do
            env = decode(sample.payload.to_bytes(), run=self.cfg.run, key=str(sample.key_expr), shapes=self._state_shapes)
            if not isinstance(env.payload.get("step"), int):
                raise MessageError("schema", "sim state without a step")
        except MessageError as e:
            self.events.put(("rejected", e.reason, None))
            return
        self.events.put(("state", SIM, env.payload))

    def _on_roster(self, sample: zenoh.Sample) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        self.events.put(("roster", who, sample.kind == zenoh.SampleKind.PUT))

    def control(self, cmd: str, **payload) -> None:
        self.session.put(control_key(self.cfg.run), self.stamper.make("control", "all", -1, {"cmd": cmd, **payload}), congestion_control=zenoh.CongestionControl.BLOCK)

    # ---- children -------------------------------------------------------------------------------
    def spawn(self, role: str, module: str, args: list[str], log_name: str | None = None) -> _Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_dir / f"{log_name or role}.log"
        env = dict(os.environ)
        # one BLAS thread per process: N agents already share the cores, and idle OpenBLAS
        # workers spin-wait, which costs the solves several times their CPU time
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        connect, creds = (self.cfg.connect, []) if self.security is None else (self.security.connect, ["--credentials", str(self.security.credentials(role))])
        cmd = [sys.executable, "-m", module, "--connect", connect, "--run", self.cfg.run, "--parent-pid", str(os.getpid()), *creds, *args]
        with open(log, "wb") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, cwd=str(REPO_ROOT))
        c = _Child(role, proc, log, module=module, args=list(args))
        self.children[role] = c
        return c

    def _check_children(self) -> None:
        for c in list(self.children.values()):
            rc = c.proc.poll()
            if rc is not None and not c.expected_exit:
                why = _describe_exit(rc)
                tail = _tail(c.log)
                if c.role == PROXY and self.restarts.get(PROXY, 0) < MAX_RESTARTS:
                    self._restart_proxy(c, why)
                    continue
                if c.role == RECORDER and self.restarts.get(RECORDER, 0) < MAX_RESTARTS:
                    self._restart_recorder(c, why)
                    continue
                what = f"{c.role} (pid {c.proc.pid}) {why}" + (f": {tail}" if tail and rc > 0 else "")
                if self._continues(c.role.removeprefix("agent-")) and c.role.startswith("agent-"):
                    c.expected_exit = True
                    self._agent_lost(c.role.removeprefix("agent-"), what)
                    continue
                raise TreeFailure(what)

    # ---- agent loss and rejoin (--on-agent-loss continue) ------------------------------------------
    def _continues(self, who: str) -> bool:
        """An agent of the running MPC run that is lost does not end the tree."""
        return self.cfg.on_agent_loss == "continue" and self.started and who in self.expected_roster and who.isdigit()

    def _step(self) -> int | None:
        return (self.sim_state or {}).get("step")

    def _agent_lost(self, who: str, cause: str) -> None:
        if who in self.lost:  # token gone and exit status: one loss, both causes (or a rejoiner that died)
            if cause not in self.lost[who]["cause"]:
                self.lost[who]["cause"] += f"; {cause}"
            if self.rejoining.pop(who, None) is not None:
                self.status[who] = "lost"
                print(f"agent {who} failed to rejoin: {cause}", flush=True)
            return
        m = self.metrics.get(int(who), {})
        ev = {
            "agent": int(who), "event": "lost", "step": self._step(), "wall_s": round(time.monotonic() - self.t_start, 3), "cause": cause,
            # what this life of the agent sent up to its last reported iteration; its final never comes
            "sent_reported": int(max((p.sent for p in m.values()), default=0)),
            "received_reported": int(max((p.received for p in m.values()), default=0)), "last_iteration": max(m) if m else None,
        }
        self.lost[who] = ev
        self.loss_log.append(ev)
        self.rejoining.pop(who, None)
        self.status[who] = "lost"
        self.finals.pop(int(who), None)
        print(f"agent {who} lost at step {ev['step']}: {cause}; the run continues (--on-agent-loss continue), robot {who} held in fallback", flush=True)

    def _agent_back(self, who: str) -> None:
        ev = {"agent": int(who), "event": "token_back", "step": self._step(), "wall_s": round(time.monotonic() - self.t_start, 3)}
        self.loss_log.append(ev)
        self.rejoining[who] = {"t_setup": 0.0, "t_start": 0.0}
        self.status[who] = "rejoining"
        print(f"agent {who} is back on the roster at step {ev['step']}: serving it the run's setup", flush=True)
        self._serve_rejoiners()

    def _serve_rejoiners(self) -> None:
        """Setup (until it is ready), then start (until the sim counts it in), once a second each."""
        now = time.monotonic()
        active = set((self.sim_state or {}).get("active", []))
        for who, r in list(self.rejoining.items()):
            i = int(who)
            if i in active and self.status.get(who) in ("ready", "running"):
                del self.rejoining[who]
                self.lost.pop(who, None)
                self.status[who] = "running"
                ev = {"agent": i, "event": "rejoined", "step": self._step(), "wall_s": round(now - self.t_start, 3)}
                self.loss_log.append(ev)
                print(f"agent {who} rejoined at step {ev['step']}: its commands are applied again", flush=True)
            elif self.status.get(who) == "ready":
                if now - r["t_start"] >= 1.0:
                    self.control("start", **self._start_msg, to=i)
                    r["t_start"] = now
            elif now - r["t_setup"] >= 1.0:
                self.control("setup", **self._setup_msg, to=i)
                r["t_setup"] = now

    def _restart_proxy(self, c: _Child, why: str) -> None:
        """A dead proxy is replaced, not fatal: agents keep iterating on stale data meanwhile. The
        messages it held or that were sent while it was down are lost; the recording counts them
        (messages.not_delivered, and the seq gaps of a restarted recorder). The new one stamps a new incarnation (seq upper bits)
        and, with the same seed, takes the same delay decisions per message."""
        k = self.restarts.get(PROXY, 0) + 1
        self.restarts[PROXY] = k
        args = [a for i, a in enumerate(c.args) if a != "--incarnation" and (i == 0 or c.args[i - 1] != "--incarnation")]
        n = self.spawn(PROXY, c.module, [*args, "--incarnation", str(k)], log_name=f"{PROXY}.{k}")
        self.say(f"restarted proxy: pid {c.proc.pid} {why}; new pid {n.proc.pid} (restart {k})")

    def _restart_recorder(self, c: _Child, why: str) -> None:
        """A dead recorder is replaced, not fatal: the new one writes the continuation file run.K.mcap
        beside run.mcap (readers take them in order as one recording). What the dead one held
        unwritten and what was published until the new one subscribed is lost: the seq gaps count it
        (messages.seq.missing). The dead one's torn file is repaired when the run ends."""
        k = self.restarts.get(RECORDER, 0) + 1
        self.restarts[RECORDER] = k
        path = self.cfg.out / f"run.{k}.mcap"
        self.recordings.append(path)
        n = self.spawn(RECORDER, c.module, ["--out", str(path)], log_name=f"{RECORDER}.{k}")
        self.say(f"restarted recorder: pid {c.proc.pid} {why}; new pid {n.proc.pid} (restart {k}) writing {path.name}")

    def _repair_recordings(self) -> None:
        """Every recording part whose recorder was killed gets its summary section back (swarm recover,
        in place), so the run's files read as one finished recording."""
        from swarm.recorder.reader import is_finished
        from swarm.recorder.recover import recover

        for p in self.recordings:
            if p.exists() and not is_finished(p):
                tmp = p.with_name(p.name + ".recovering")
                r = recover(p, tmp)
                os.replace(tmp, p)
                self.say(f"repaired {p.name} (its recorder was killed): {r.messages} messages kept, torn tail of {r.bytes_lost} bytes dropped")

    def pump(self, timeout_s: float) -> None:
        """Handle events for up to `timeout_s`; raises on child death, agent error or a signal."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.stop.is_set():
                raise Interrupted(f"signal {self.stop.signal}")
            self._check_children()
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                ev = self.events.get(timeout=min(left, 0.1))
            except queue.Empty:
                ev = None
            if ev is not None:
                self._handle(ev)
            if self.rejoining:
                self._serve_rejoiners()

    def _exit_cause(self, role: str) -> None:
        # a liveliness token often goes before the exit status is in: wait a moment for a local
        # child's exit, so that _check_children names the cause (it raises for a failed child)
        c = self.children.get(role)
        if c is not None:
            try:
                c.proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
            self._check_children()

    def _handle(self, ev) -> None:
        kind, who, body = ev
        if kind == "roster":
            if body:
                self.roster.add(who)
                self.ever.add(who)
                if who in self.lost and self._continues(who):
                    self._agent_back(who)
            else:
                self.roster.discard(who)
                if who == SIM and who in self.expected_roster and self.sim_final is None and self.status.get(SIM) not in ("finished", "stopped"):
                    self._exit_cause(SIM)
                    raise TreeFailure("the sim left the roster before the run ended (liveliness token gone)")
                if who.isdigit() and int(who) not in self.finals and self.status.get(who) not in ("finished", "stopped"):
                    if self._continues(who):
                        self._agent_lost(who, "liveliness token gone")
                    elif who in self.expected_roster:
                        self._exit_cause(f"agent-{who}")
                        raise TreeFailure(f"agent {who} left the roster before finishing (liveliness token gone)")
        elif kind == "rejected":
            self.rejected[who] += 1
        elif kind == "state":
            newest = (self.sim_state or {}).get("step")
            # the agents' window on the sim's steps: a forged far step is not the run's progress
            why = outside_window(body["step"], newest) if newest is not None else None
            if why is not None:
                self.rejected[why] += 1
                return
            self.state_msgs += 1
            self.sim_state = body
            self.on_progress()
        elif kind == "decision":
            self.decisions += 1
            self.dropped_decisions += int(body)
        elif kind == "metrics":
            env = body
            if env.kind == "status":
                if str(who) in self.lost and str(who) not in self.rejoining:
                    return  # the last words of a life already counted as lost
                self.status[str(who)] = env.payload["state"]
                if env.payload["state"] == "error" and self._continues(str(who)):
                    self._agent_lost(str(who), f"reported an error: {env.payload.get('detail', '')}")
                elif env.payload["state"] == "error":
                    raise TreeFailure(f"{'agent ' if str(who).isdigit() else ''}{who} reported an error: {env.payload.get('detail', '')}")
            elif env.kind == "metrics":
                self.metrics[int(who)][env.payload["t"]] = iteration_record(env.payload)  # what the summaries read, not the whole payload
                self.on_progress()
            elif env.kind == "final":
                self.finals[int(who)] = env.payload
            elif env.kind == "proxy_stats":
                self.proxy_stats_by_inc[env.seq >> INCARNATION_SHIFT] = env.payload
                self.proxy_stats = merge_proxy_stats(self.proxy_stats_by_inc)
            elif env.kind == "sim_final":
                self.sim_final = env.payload

    def wait_until(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() >= deadline:
                raise TreeFailure(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.pump(0.1)

    def agents_present(self) -> list[int]:
        return sorted(int(w) for w in self.roster if w.isdigit())

    # ---- progress ---------------------------------------------------------------------------------
    def on_progress(self) -> None:
        if self.live is not None:
            self.live.update(self.render())
        elif self.cfg.progress and self.mpc is not None:
            st = self.sim_state
            if st is not None and "step" in st and (st["step"] // 10 > self._printed_step // 10 or st.get("done")) and st["step"] != self._printed_step:
                self._printed_step = st["step"]
                print(f"step {st['step']}  t={st['t']:.2f}s  reached {st.get('reached', 0)}/{self.n}  fallbacks {st.get('fallbacks', 0)}", flush=True)
        elif self.cfg.progress:
            t_done = self.iteration_done()
            if t_done > self._printed:
                self._printed = t_done
                pr = self.residual_at(t_done - 1)
                print(f"iteration {t_done}/{self.plan.iterations}  primal {pr:.3g}", flush=True)

    def iteration_done(self) -> int:
        if not self.metrics:
            return 0
        return min((max(m) + 1 if m else 0) for m in (self.metrics.get(i, {}) for i in range(self.n)))

    def residual_at(self, t: int) -> float:
        vals = [m[t].primal for m in self.metrics.values() if t in m]
        return float(np.sqrt(np.sum(np.square(vals)))) if vals else float("nan")

    def render(self):
        from rich.table import Table

        t_done = self.iteration_done()
        if self.mpc is not None:
            st = self.sim_state or {}
            title = (
                f"swarm up  run={self.cfg.run}  {self.mpc.scenario}  {self.mpc.method}  N={self.n}  step {st.get('step', '-')}  "
                f"t={st.get('t', 0.0):.2f}s  reached {st.get('reached', 0)}/{self.n}  fallbacks {st.get('fallbacks', 0)}"
            )
        else:
            title = f"swarm up  run={self.cfg.run}  {self.plan.admm.method}  N={self.n}  iteration {t_done}/{self.plan.iterations}  primal {self.residual_at(t_done - 1):.3g}"
        tab = Table(title=title)
        for col in ("agent", "pid", "state", "it", "primal", "dual", "stale mean", "solve ms", "late", "sent"):
            tab.add_column(col, justify="right")
        for i in range(self.n):
            m = self.metrics.get(i, {})
            last = m[max(m)] if m else None
            st = stale_values(m.values())
            c = self.children.get(f"agent-{i}")
            tab.add_row(
                str(i),
                str(c.proc.pid) if c else "remote",
                ("running" if m and self.status.get(str(i)) == "ready" else self.status.get(str(i), "?")),
                str(last.t) if last else "-",
                f"{last.primal:.3g}" if last else "-",
                f"{last.dual:.3g}" if last else "-",
                f"{np.mean(st):.2f}" if st else "-",
                f"{sum(last.solve_ms):.0f}" if last else "-",
                str(sum(int(p.late) for p in m.values())),
                str(last.sent) if last else "-",
            )
        ps = self.proxy_stats
        tab.caption = f"proxy: forwarded {ps.get('forwarded', 0)}  delayed {ps.get('delayed', 0)}  dropped {ps.get('dropped', 0)}   decisions {self.decisions}"
        return tab

    # ---- the run -------------------------------------------------------------------------------------
    def run(self) -> UpResult:
        cfg = self.cfg
        cfg.out.mkdir(parents=True, exist_ok=True)
        self.plan = cfg.plan
        self.n = cfg.n_expected
        try:
            self.session = zenoh.open(self._router_config())
        except Exception as e:  # zenoh raises a plain ZError when the port is taken
            return UpResult(EXIT_TREE_FAILED, f"cannot open the router on {cfg.listen}: {e}")
        reason, code = "", EXIT_OK
        try:
            s = self.session
            # held for the whole run: zenoh undeclares a subscriber or token when it is dropped
            self._declared = [
                s.declare_subscriber(f"swarm/{cfg.run}/metrics/*", self._on_metrics),
                s.declare_subscriber(f"swarm/{cfg.run}/decision/**", self._on_decision),
                s.liveliness().declare_subscriber(f"swarm/{cfg.run}/roster/*", self._on_roster, history=True),
                s.liveliness().declare_token(f"swarm/{cfg.run}/roster/{SUPERVISOR}"),
            ]
            code, reason = self._run_phases()
        except Interrupted as e:
            code, reason = EXIT_INTERRUPTED, f"interrupted ({e})"
        except TreeFailure as e:
            code, reason = EXIT_TREE_FAILED, str(e)
        finally:
            self.shutdown()
            try:
                self.session.close()
            except Exception:
                pass
        try:
            self._repair_recordings()
        except Exception as e:  # a part that cannot be repaired is reported; the summary reads what it can
            print(f"could not repair a recording part: {type(e).__name__}: {e}", file=sys.stderr)
        summary, paths = None, []
        if self.mpc is not None and self.sim_final is not None and code in (EXIT_OK,):
            summary, paths = self.write_mpc_outputs()
            if not summary["success"]:
                code, reason = EXIT_PLAN_FAILED, "run failed: " + self._mpc_verdict(summary)
        elif self.mpc is not None and code == EXIT_OK:
            code, reason = EXIT_TREE_FAILED, "the sim reported no final result"
        elif self.finals and len(self.finals) == self.n and code in (EXIT_OK,):
            summary, paths = self.write_outputs()
            if not summary["success"]:
                code, reason = EXIT_PLAN_FAILED, "plan failed: " + self._verdict(summary)
        elif code == EXIT_OK:
            code, reason = EXIT_TREE_FAILED, f"only {len(self.finals)}/{self.n} agents reported a final plan"
        mcap = cfg.out / "run.mcap"
        if summary is None:
            paths = [self.write_failure(reason)]
        if mcap.exists() and mcap not in paths:
            paths.insert(0, mcap)
        return UpResult(code, reason or "completed", summary, paths, {r: c.proc.pid for r, c in self.children.items()})

    def _router_config(self) -> zenoh.Config:
        cfg = self.cfg
        if not cfg.secure:
            return router_config(cfg.listen)
        from swarm.secure import generate, needs_tls

        tls = cfg.tls or cfg.listen.startswith("tls/") or needs_tls(cfg.listen)
        self.security = sec = generate(cfg.run, cfg.out / "secure", cfg.listen, cfg.connect, range(cfg.n_expected), tls)
        conf = router_config(sec.listen)
        sec.apply_router(conf)
        self.say(f"secure: user/password + ACL{' + TLS' if tls else ''} on {sec.listen}; credentials in {sec.folder} "
                 f"(join: swarm agent --connect {sec.listen} --run {cfg.run} --credentials {sec.folder}/agent-<id>.json)")
        return conf

    def _run_phases(self) -> tuple[int, str]:
        if self.mpc is not None:
            return self._run_mpc_phases()
        cfg, plan = self.cfg, self.cfg.plan
        self._spawn_recorder()
        self._spawn_proxy(plan.delay)
        self.wait_until(lambda: {RECORDER, PROXY} <= self.roster, 30.0, "the recorder and the proxy")
        ids = self._spawn_agents()
        self.plan = plan = replace(plan, scenario=replace(plan.scenario, n_agents=self.n))
        conf = plan_config_to_dict(plan)
        ready = lambda: all(self.status.get(str(i)) in ("ready", "finished") or i in self.metrics for i in ids)  # noqa: E731
        self._setup_until(ready, conf, lambda: f"agents not ready within {cfg.wait_timeout_s:.0f} s: {[i for i in ids if self.status.get(str(i)) != 'ready']}")
        epoch = time.time_ns() + int(cfg.start_lead_s * 1e9)
        period_ns = int(round(cfg.period_s * 1e9))
        start = dict(epoch_ns=epoch, period_ns=period_ns, iterations=plan.iterations, phases=cfg.phases.as_list(), n_agents=self.n)
        self.control("start", **start)
        self.say(f"started: {self.n} agents, period {cfg.period_s * 1e3:.0f} ms, {plan.iterations} iterations")
        self._start_live()
        end = epoch / 1e9 + plan.iterations * cfg.period_s
        while len(self.finals) < self.n:
            if not self.metrics and time.time_ns() < epoch + 3 * period_ns:
                self.control("start", **start)  # idempotent: late receivers simply begin late
            self.pump(0.2)
            if time.time() > end + max(10.0, 5 * cfg.period_s):
                missing = [i for i in ids if i not in self.finals]
                raise TreeFailure(f"no final plan from agents {missing} {max(10.0, 5 * cfg.period_s):.0f} s after the last iteration")
        return EXIT_OK, ""

    def _spawn_recorder(self) -> None:
        # the recorder first: every other process's first message (seq 1) must reach the recording,
        # or the seq tally would count it as lost
        self.spawn(RECORDER, "swarm.recorder.node", ["--out", str(self.cfg.out / "run.mcap")])
        self.wait_until(lambda: RECORDER in self.roster, 30.0, "the recorder")

    def _spawn_proxy(self, pd: DelayConfig) -> None:
        self.spawn(
            PROXY,
            "bridge.proxy",
            ["--delay-prob", repr(pd.delay_prob), "--max-delay", str(pd.max_delay), "--drop-prob", repr(pd.drop_prob), "--seed", str(pd.seed), "--period-ms", repr(self.cfg.period_s * 1e3)],
        )

    def _setup_until(self, ready, conf: dict, not_ready) -> None:
        """Repeat the setup until `ready()`: a process that came late, or dropped one, gets the next;
        after the wait timeout, fail with the message `not_ready()` makes."""
        deadline = time.monotonic() + self.cfg.wait_timeout_s
        while not ready():
            self.control("setup", config=conf, n_agents=self.n)
            if time.monotonic() >= deadline:
                raise TreeFailure(not_ready())
            self.pump(1.0)

    def _spawn_agents(self) -> list[int]:
        cfg = self.cfg
        for i in range(cfg.agents):
            self.spawn(f"agent-{i}", "agent.node", ["--id", str(i)])
        self.say("pids: " + ", ".join(f"{r}={c.proc.pid}" for r, c in self.children.items()) + f"  (supervisor/router {os.getpid()})")
        self.wait_until(lambda: len(self.agents_present()) >= cfg.n_expected, cfg.wait_timeout_s, f"{cfg.n_expected} agents on the roster")
        ids = self.agents_present()
        if ids != list(range(len(ids))):
            raise TreeFailure(f"agent ids {ids} are not 0..{len(ids) - 1}")
        self.n = len(ids)
        self.expected_roster = {str(i) for i in ids}
        return ids

    def _run_mpc_phases(self) -> tuple[int, str]:
        """Receding horizon: the sim publishes every step's state, agents plan and command."""
        cfg = self.cfg
        self.session.declare_subscriber(sim_state_key(cfg.run), self._on_state)
        self._spawn_recorder()
        self._spawn_proxy(cfg.mpc.delay)
        sim_args = (["--gui"] if cfg.gui else []) + (["--render", str(Path(cfg.render).resolve())] if cfg.render is not None else [])
        self.spawn(SIM, "sim.node", sim_args)
        self.wait_until(lambda: {RECORDER, PROXY, SIM} <= self.roster, 30.0, "the recorder, the proxy and the sim")
        ids = self._spawn_agents()
        self.expected_roster.add(SIM)
        self.mpc = mpc = replace(cfg.mpc, n_agents=self.n)
        from sim.scenarios.mpc import make_scenario
        from swarm.envelope import Shapes

        sc = make_scenario(mpc.scenario, self.n, mpc.delay.seed)
        self._state_shapes = Shapes(sc.K, sc.model.nx, sc.model.nu, n=sc.n)
        conf = mpc_setup_to_dict(mpc, cfg.sim)
        self._setup_msg = dict(config=conf, n_agents=self.n)
        ready = lambda: self.status.get(SIM) == "ready" and all(self.status.get(str(i)) == "ready" for i in ids)  # noqa: E731
        late = lambda: [w for w in [SIM, *map(str, ids)] if self.status.get(w) != "ready"]  # noqa: E731
        self._setup_until(ready, conf, lambda: f"not ready within {cfg.wait_timeout_s:.0f} s: {late()}")
        period_ns = int(round(cfg.period_s * 1e9))
        start = dict(epoch_ns=time.time_ns(), period_ns=period_ns, iterations=mpc.iters_per_step, phases=cfg.phases.as_list(), n_agents=self.n)
        self._start_msg = start
        self.control("start", **start)
        self.started = True
        mode = "realtime" if cfg.sim.realtime else "lock-step"
        self.say(f"started: {mpc.scenario} MPC, {self.n} agents, {mpc.method}, {mpc.iters_per_step} iterations per step, period {cfg.period_s * 1e3:.1f} ms, {mode}, {mpc.backend}")
        self._start_live()
        # a lock-step is bounded by its iterations plus the command timeout; anything longer is a hang
        stall_s = 30.0 + cfg.sim.cmd_timeout_s + 2 * mpc.iters_per_step * cfg.period_s
        last_seen, last_t = -1, time.monotonic()
        while self.sim_final is None:
            self.pump(0.2)
            step = (self.sim_state or {}).get("step", -1)
            if step != last_seen:
                last_seen, last_t = step, time.monotonic()
            elif time.monotonic() - last_t > stall_s:
                raise TreeFailure(f"the sim made no progress for {stall_s:.0f} s (last step {step})")
        # the agents send their finals once they see the last (done) state; a lost one never does
        deadline = time.monotonic() + 10.0
        while not {i for i in ids if str(i) not in self.lost} <= set(self.finals) and time.monotonic() < deadline:
            self.pump(0.1)
        return EXIT_OK, ""

    def _start_live(self) -> None:
        if not self.cfg.progress:
            return
        from rich.console import Console
        from rich.live import Live

        console = self.console or Console()
        if console.is_terminal:
            self.live = Live(self.render(), console=console, refresh_per_second=4, transient=False)
            self.live.start()

    def say(self, text: str) -> None:
        if self.cfg.progress:
            print(text, flush=True)

    # ---- shutdown ----------------------------------------------------------------------------------
    def shutdown(self) -> None:
        """Stop everything in order (agents + proxy, then the recorder); at most ~4.5 s in all."""
        if self.live is not None:
            self.live.stop()
            self.live = None
        for c in self.children.values():
            c.expected_exit = True
        others = [c for r, c in self.children.items() if r != RECORDER]
        rec = self.children.get(RECORDER)
        try:
            self.control("stop", reason="run over")
        except Exception:
            pass
        self._reap(others, grace_s=2.0)
        self.wall_s = time.monotonic() - self.t_start
        try:
            self.control("finish", reason="run over", deploy=self.deploy_facts())
        except Exception:
            pass
        # let the last messages (finals, proxy stats) reach us before the router goes: every agent
        # that joined sends one final (also when stopped), the proxy its stats; the recorder gets
        # the same messages, so the live summary must wait for them to equal the recorded one
        t_min, t_end = time.monotonic() + 0.3, time.monotonic() + 3.0
        while time.monotonic() < t_end and (time.monotonic() < t_min or not self._last_words_in()):
            try:
                ev = self.events.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                self._handle(ev)
            except TreeFailure:
                pass
        if rec is not None:
            self._drain_recorder(rec)

    def _drain_recorder(self, rec: _Child, idle_s: float = 10.0, limit_s: float = 600.0) -> None:
        """Let the recorder write what it has queued: on a loaded machine it can be many seconds of
        traffic behind, and a kill would lose it. It is waited for as long as its file grows (up
        to `limit_s`); only a recorder that makes no progress for `idle_s` is stopped."""
        path = self.recordings[-1]  # the live recorder's part (run.K.mcap after a restart)
        size = lambda: path.stat().st_size if path.exists() else -1  # noqa: E731
        last, t_last, t_end = size(), time.monotonic(), time.monotonic() + limit_s
        while rec.proc.poll() is None and time.monotonic() < t_end:
            try:
                rec.proc.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                pass
            now_size = size()
            if now_size != last:
                last, t_last = now_size, time.monotonic()
            elif time.monotonic() - t_last > idle_s:
                break
        if rec.proc.poll() is None:
            self._reap([rec], grace_s=0.0)  # SIGTERM: it writes what already arrived and finishes

    def _last_words_in(self) -> bool:
        joined = {int(w) for w in self.ever if w.isdigit() and w not in self.lost}
        proxy_ok = PROXY not in self.children or bool(self.proxy_stats)
        return proxy_ok and joined <= set(self.finals)

    def _reap(self, children: list[_Child], grace_s: float) -> None:
        deadline = time.monotonic() + grace_s
        for c in children:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        alive = [c for c in children if c.proc.poll() is None]
        for c in alive:
            c.proc.terminate()
        deadline = time.monotonic() + 0.7
        for c in alive:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait(timeout=2.0)

    # ---- outputs ------------------------------------------------------------------------------------
    @staticmethod
    def _verdict(s: dict) -> str:
        return f"collisions={s['collisions']} min_sep={s['min_separation']:.3f} max_goal_err={max(s['goal_errors']):.3f}"

    def write_failure(self, reason: str) -> Path:
        """summary.json of a run that did not complete: what is known, `success` false, and why."""
        cfg, plan = self.cfg, self.plan
        allm = [p for m in self.metrics.values() for p in m.values()]
        mcap = cfg.out / "run.mcap"
        counts = recording_counts(mcap) if mcap.exists() else {}
        if self.mpc is not None:
            mpc = self.mpc
            head = {"method": mpc.method, "seed": mpc.delay.seed, "scenario": mpc.scenario, "config": to_jsonable({"mpc": mpc, "sim": cfg.sim, "deploy": {"run": cfg.run, "period_ms": cfg.period_s * 1e3}})}
            st = self.sim_state or {}
            head["progress"] = {"step": st.get("step"), "sim_time_s": st.get("t"), "reached": st.get("reached"), "fallbacks": st.get("fallbacks")}
        else:
            head = {
                "method": plan.admm.method,
                "seed": plan.seed,
                "scenario": "circle_swap",
                "config": to_jsonable({"scenario": plan.scenario, "admm": plan.admm, "delay": plan.delay, "iterations": plan.iterations, "deploy": {"run": cfg.run, "period_ms": cfg.period_s * 1e3}}),
            }
        summary = {
            **head,
            "success": False,
            "failure": reason,
            "staleness": staleness_stats(stale_values(allm)),
            "messages": {
                "sent": int(sum(max((p.sent for p in m.values()), default=0) for m in self.metrics.values())),
                "recorded": int(sum(n for k, n in counts.items() if k.startswith(f"swarm/{cfg.run}/out/"))),
                "recorded_total": int(sum(counts.values())),
                "decisions": self.decisions,
                "seq": seq_report(mcap, cfg.run) if mcap.exists() else {},
            },
            "restarts": dict(self.restarts),
            "iterations_reported": {str(i): len(m) for i, m in sorted(self.metrics.items())},
            "pids": {r: c.proc.pid for r, c in self.children.items()} | {"supervisor": os.getpid()},
        }
        sp = cfg.out / "summary.json"
        sp.write_text(json.dumps(to_jsonable(summary), indent=2))
        return sp

    @staticmethod
    def _mpc_verdict(s: dict) -> str:
        return f"end={s.get('end')} collisions={s['collisions']} min_sep={s['min_separation']:.3f} reached={s.get('reached', '-')} fallbacks={s['fallbacks']}"

    def mpc_summary(self) -> dict:
        """summary.json of an MPC run, computed by the function that recomputes it from the
        recording (swarm replay --summary), fed with the recording itself whenever it can give one.

        The recording is the source of truth: `swarm replay --summary` must equal summary.json.
        The supervisor's own subscription can miss messages the recorder got (a loaded machine,
        Zenoh dropping for a slow subscriber), and after a recorder restart the recording lacks
        what none recorded (counted: messages.seq.missing). What this supervisor received live
        is used only if the recording cannot give a summary at all."""
        from collections import Counter

        from swarm.recorder.mpc_summary import MpcLog, mpc_summary, mpclog_from_recording
        from swarm.recorder.summary import summary_differences

        mcap = self.cfg.out / "run.mcap"
        live = MpcLog(
            mpc=self.mpc, sim=self.cfg.sim, n=self.n, run=self.cfg.run, deploy=self.deploy_facts(),
            metrics=self.metrics, finals=self.finals, proxy_stats=self.proxy_stats, decisions=self.decisions,
            dropped_decisions=self.dropped_decisions, sim_final=self.sim_final,
        )
        log = self._from_recording(mpclog_from_recording, mcap, live, lambda r: r.sim_final is not None and set(r.finals) == set(self.finals)) if mcap.exists() else live
        if log is live:  # the file's own facts (counts, sequence tally) still come from the file
            live.counts, live.seq = Counter(recording_counts(mcap) if mcap.exists() else {}), seq_report(mcap, self.cfg.run)
            return mpc_summary(live)
        # the same file facts for both, so that a difference is in the messages received
        live.counts, live.seq = log.counts, log.seq
        s = mpc_summary(log)
        if not self.restarts.get(RECORDER):
            diff = summary_differences(s, mpc_summary(live))
            if diff:
                print(f"summary from the recording; the supervisor's live data differs in {', '.join(diff)} (messages one of them did not receive)", file=sys.stderr)
        return s

    def _from_recording(self, read, mcap: Path, live, complete):
        """The run's log read from the recording, the source of truth, so that `swarm replay
        --summary` equals summary.json (for trajopt only after a recorder restart, whose recording
        lacks what was published while none listened: messages.seq.missing). `live` if the
        recording cannot give a summary at all (the end of the run itself was lost)."""
        from swarm.errors import SwarmError

        try:
            log = read(mcap)
        except SwarmError as e:
            print(f"summary from live data: the recording cannot give one ({e})", file=sys.stderr)
            return live
        if not complete(log):
            print("summary from live data: the recording lost the end of the run (a final result)", file=sys.stderr)
            return live
        return log

    def write_mpc_outputs(self) -> tuple[dict, list[Path]]:
        from sim.scenarios.mpc import make_scenario

        fin = self.sim_final
        summary = self.mpc_summary()
        sc = make_scenario(self.mpc.scenario, self.n, self.mpc.delay.seed)
        out = self.cfg.out
        sp, tp = out / "summary.json", out / "trajectories.npz"
        sp.write_text(json.dumps(summary, indent=2))
        goals = fin["goals"]
        np.savez(
            tp, x=fin["x"], u=fin["u"], dt=sc.model.dt, r_min=sc.r_min, u_max=sc.model.u_max, model=sc.model.name,
            goals=goals[-1], goals_per_step=goals,
        )
        paths = [out / "run.mcap", sp, tp]
        if self.cfg.render is not None and Path(self.cfg.render).exists():
            paths.append(Path(self.cfg.render))
        return summary, paths

    def deploy_facts(self) -> dict:
        """What summary.json says about the deployment; sent on `finish` so the recording has it too."""
        cfg = self.cfg
        return {
            "run": cfg.run,
            "listen": cfg.listen if self.security is None else self.security.listen,
            "period_ms": cfg.period_s * 1e3,
            "phases": cfg.phases.as_list(),
            "agents_local": cfg.agents,
            "wait_for": cfg.n_expected,
            "pids": {r: c.proc.pid for r, c in self.children.items()} | {"supervisor": os.getpid()},
            "wall_s": self.wall_s if self.wall_s is not None else time.monotonic() - self.t_start,
            "restarts": dict(self.restarts),
            "rejected": dict(sorted(self.rejected.items())),  # what this supervisor dropped (metrics, decisions, states)
            "agent_loss": {"policy": cfg.on_agent_loss, "events": list(self.loss_log), "not_rejoined": sorted(int(w) for w in self.lost)},
        } | ({"secure": self.security.facts()} if self.security is not None else {})

    def write_outputs(self) -> tuple[dict, list[Path]]:
        # the same function recomputes this summary from the MCAP alone (swarm replay --summary)
        from swarm.recorder.summary import RunLog, deployed_summary

        mcap = self.cfg.out / "run.mcap"
        counts = recording_counts(mcap)
        log = RunLog(self.plan, self.deploy_facts(), dict(self.metrics), self.finals, self.proxy_stats, self.decisions, self.dropped_decisions, counts, seq=seq_report(mcap, self.cfg.run))
        if self.restarts.get(RECORDER):
            from swarm.recorder.summary import runlog_from_recording

            log = self._from_recording(runlog_from_recording, mcap, log, lambda r: set(r.finals) == set(self.finals))
        result = deployed_summary(log)
        sp, tp = write_outputs(self.cfg.out, result)
        return result.summary, [mcap, sp, tp]


def run_up(cfg: UpConfig, stop: ShutdownFlag | None = None) -> UpResult:
    return Supervisor(cfg, stop).run()
