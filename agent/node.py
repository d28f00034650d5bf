"""One robot as its own OS process: the transport-free Agent driven by a wall clock over Zenoh.

The run's control message gives the epoch t0 and period T; the agent's iteration counter
is floor((now - t0) / T) and every message it sends carries it. Within a period the
phases run at: local update at t0 + tT, global update once every fresh copy is in (at the
latest at `global_at`·T), dual update once every fresh z is in (at the latest at
`dual_at`·T). An agent whose local update overruns its period really is late: its
messages arrive stale and it skips to the current counter. Messages to itself never
leave the process (own links are never delayed, docs/architecture.md §2).
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time

import zenoh

from agent.admm import ADMMAgent, FCAgent
from agent.horizon import StepTopology, begin_step, build_agent, fallback_rollout, step_command
from agent.messages import Message, from_envelope
from agent.safety import make_filter, outcome_fields
from agent.schedule import IterationReport, Phases, PhaseScheduler
from swarm.core.clock import Clock, RunClock, WallClock
from swarm.core.errors import ConfigError, MessageError
from swarm.core.keys import (
    SUPERVISOR,
    cmd_key,
    sealed_key,
    control_key,
    in_pattern,
    metrics_key,
    out_key,
    parse_key,
    roster_key,
    roster_pattern,
    sim_state_key,
)
from swarm.core.lifecycle import (
    EXIT_TREE_FAILED,
    InboxLoop,
    ShutdownFlag,
    Stopped,
    guarded,
    node_main,
    node_parser,
    run_lifecycle,
)
from swarm.core.seal import Replays, RunKey
from swarm.core.secure import agent_join
from swarm.core.transport import Bus, ZenohBus, client_config
from swarm.core.wire import FUTURE_SLACK, MAX_AGE, RejectCounter, Shapes, Stamper, decode, outside_window
from swarm.run.build import build_one, build_scenario, problem_of
from swarm.run.spec import OneShot, RecedingHorizon, RunSpec, is_receding

__all__ = ["AgentNode", "run_node", "main", "FUTURE_SLACK", "MAX_AGE"]

# The iteration-counter policy (swarm/core/wire.py FUTURE_SLACK / MAX_AGE) on this agent's
# clock; MPC: a peer may be one whole step ahead (it waits in _held).


class AgentNode(InboxLoop):
    """The loop around one Agent: transport callbacks only decode and enqueue; every agent call is
    on the node's thread. The iterations themselves are a PhaseScheduler's."""

    def __init__(self, bus: Bus, run: str, agent_id: int, stop: ShutdownFlag, parent_pid: int | None = None, clock: Clock | None = None, incarnation: int = 0) -> None:
        self.bus, self.run, self.id = bus, run, agent_id
        self.stop, self.parent_pid = stop, parent_pid
        self.clock = clock or WallClock()
        self.inbox: queue.Queue = queue.Queue()
        self.rejected = RejectCounter()
        self.replays = Replays()  # a sealed message repeated by a stranger is taken once
        self.sealed = getattr(bus, "seal", None) is not None  # then every setup is the supervisor's (swarm/core/lifecycle.py wait_setup)
        self.stamper = Stamper(run, agent_id, incarnation)
        self.shapes: Shapes | None = None
        self.agent: ADMMAgent | FCAgent | None = None
        self.sched: PhaseScheduler | None = None  # the iterations under way
        self.run_clock: RunClock | None = None  # trajopt: the run's, from the start message
        self.sent = self.received = self.late = self.done = self.sent_cmds = 0  # done: iterations completed
        self.late_messages = 0  # agent messages that arrived after the phase that was to use them
        self.stop_cmd = False
        # MPC: agent messages of a step this agent has not re-based for yet wait here (a faster
        # peer may start step s+1 first); trajopt has one step, so nothing ever waits
        self._it_end = math.inf
        self._held: list[tuple[Message, int, int]] = []  # (message, received, sent)
        self.states: dict[int, dict] = {}  # MPC: sim states not consumed yet, by step
        self._state_max = -1  # MPC: newest sim step seen
        self.mpc: RecedingHorizon | None = None
        self.safety = None  # MPC: the safety filter of this robot (agent/safety.py), when the run has it on
        self.dead: set[int] = set()  # agents whose roster token went: never waited for
        self.join_cmds = 0  # MPC: steps this agent joined (or rejoined) without planning
        self.verdict: dict | None = None  # the supervisor's `verdict` control, once the run is judged

    # ---- transport ------------------------------------------------------------------------
    def open(self) -> None:
        # subscriptions first, token last: whoever sees the token can already reach us
        b, q = self.bus, self.inbox
        b.subscribe(in_pattern(self.run, self.id), guarded(self._on_in, q))
        b.subscribe(control_key(self.run), guarded(self._on_control, q))
        b.subscribe(sim_state_key(self.run), guarded(self._on_state, q))
        # with history: a liveliness subscriber without it is still told when a token older than
        # itself goes, and Zenoh (1.10) logs each such undeclaration, of a token it never declared
        # to this session, as `ERROR ... Unknown token id=0` (the run's end, in every agent's log)
        b.roster(roster_pattern(self.run), guarded(self._on_roster, q), history=True)
        b.token(roster_key(self.run, self.id))

    def close(self) -> None:
        self.bus.close()

    def await_verdict(self, timeout_s: float) -> dict | None:
        """After the run: the supervisor's verdict (exit code and reason), or None by `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while self.verdict is None and time.monotonic() < deadline:
            try:
                self._handle(self.inbox.get(timeout=0.1), None)
            except queue.Empty:
                pass
            except (KeyError, TypeError, ValueError):
                pass  # a message that makes no sense after the run: the verdict is what is waited for
        return self.verdict

    def _on_in(self, key: str, data: bytes) -> None:
        now = self.clock.now_ns()
        shapes = self.shapes
        if shapes is None:
            self.rejected.add(MessageError("early", "agent message before setup"))
            return
        try:
            env = decode(data, run=self.run, key=key, shapes=shapes)
            self.replays.check(env.src, env.seq)
            msg = from_envelope(env)
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("msg", now, env.sent, msg))

    def _on_state(self, key: str, data: bytes) -> None:
        shapes = self.shapes
        if shapes is None or shapes.n is None:
            self.rejected.add(MessageError("early", "sim state before an MPC setup"))
            return
        try:
            env = decode(data, run=self.run, key=key, shapes=shapes)
            self.replays.check(env.src, env.seq)
            p = env.payload
            missing = [k for k in ("step", "goals", "done", "epoch_ns") if k not in p]
            if missing:
                raise MessageError("schema", f"sim state lacks {missing}")
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("state", self.clock.now_ns(), env.sent, p))

    def _on_roster(self, key: str, alive: bool) -> None:
        k = parse_key(key)
        who = k.agent_id if k is not None else None
        if who is not None and who != self.id:
            self.inbox.put(("roster", self.clock.now_ns(), 0, (who, alive)))

    def _on_control(self, key: str, data: bytes) -> None:
        try:
            env = decode(data, run=self.run, key=key)
            self.replays.check(env.src, env.seq)
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("control", self.clock.now_ns(), env.sent, env.payload))

    def publish(self, kind: str, payload: dict, it: int = -1) -> None:
        self.bus.put(metrics_key(self.run, self.id), self.stamper.make(kind, SUPERVISOR, it, payload))

    def command(self, it: int, payload: dict) -> None:
        self.bus.put(cmd_key(self.run, self.id), self.stamper.make("cmd", "sim", it, payload))
        self.sent_cmds += 1

    def send(self, msgs: list[Message]) -> None:
        for m in msgs:
            if m.dst == self.id:
                self.agent.receive(m)
                continue
            self.bus.put(out_key(self.run, m.src, m.dst, m.round), self.stamper.message(m))
            self.sent += 1

    # ---- waiting ------------------------------------------------------------------------------
    def now_ns(self) -> int:
        return self.clock.now_ns()

    def _handle(self, item, control: list | None) -> None:
        kind, recv, sent, body = item
        if kind == "control":
            if body.get("cmd") == "verdict":
                self.verdict = body
            elif body.get("cmd") in ("stop", "finish"):
                self.stop_cmd = True
            elif control is not None and body.get("to", self.id) == self.id:
                control.append(body)
            return
        if kind == "roster":
            who, alive = body
            (self.dead.discard if alive else self.dead.add)(who)
            return
        if kind == "state":
            s = body["step"]
            # the first state anchors the window: a (re)joining agent meets the run at any step
            why = outside_window(s, self._state_max) if self._state_max >= 0 else None
            if why is not None:
                self.rejected.add(MessageError(why, f"sim step {s}, newest seen {self._state_max}"))
                return
            self._state_max = max(self._state_max, s)
            self.states[s] = body
            return
        if self.agent is None:
            return
        lo, hi = self._it_window()
        if not lo <= body.it <= hi:
            self.rejected.add(MessageError("future" if body.it > hi else "stale", f"{body.kind} from {body.src} at it={body.it}, accepted {lo}..{hi}"))
            return
        self.received += 1
        if body.it >= self._it_end:
            self._held.append((body, recv, sent))
        elif self.sched is not None:
            self.sched.deliver(body, recv, sent)
        else:
            # MPC between steps: every phase of the message's iteration is over (trajopt has no
            # iteration outside its scheduler)
            self.late_messages += int(self.agent.receive(body) and self.mpc is not None)

    def _it_window(self) -> tuple[int, int]:
        """The iteration counters this agent accepts now (see FUTURE_SLACK / MAX_AGE)."""
        if self.mpc is not None:
            I = self.mpc.iters_per_step
            now = max(0, self._it_end - I)
            return now - MAX_AGE, self._it_end - 1 + I
        now = self.run_clock.counter(self.now_ns()) if self.run_clock is not None else 0
        return now - MAX_AGE, max(now, 0) + FUTURE_SLACK

    # ---- the run ------------------------------------------------------------------------------
    def setup(self, body: dict) -> None:
        if is_receding(body.get("config")):
            return self.setup_mpc(body)
        cfg = RunSpec.from_dict(body.get("config", {}), expect=OneShot).schedule
        n = body.get("n_agents", cfg.scenario.n_agents)
        if not (0 <= self.id < n):
            raise ConfigError("agent id", self.id, f"0..{n - 1} for a run of {n} agents")
        problem = problem_of(cfg)
        self.agent = build_one(problem, cfg.admm, self.id)
        self.problem, self.cfg, self.n_robots = problem, cfg, n
        self.shapes = Shapes(problem.K, problem.model.nx, problem.model.nu)

    def setup_mpc(self, body: dict) -> None:
        """An MPC run: the scenario from the config, this agent as run_mpc builds it."""
        spec = RunSpec.from_dict(body["config"], expect=RecedingHorizon)
        mpc = spec.schedule
        sc = build_scenario(mpc, body.get("n_agents", mpc.n_agents))
        if not (0 <= self.id < sc.n):
            raise ConfigError("agent id", self.id, f"0..{sc.n - 1} for a run of {sc.n} agents")
        self.mpc, self.sc, self.sim_opts = mpc, sc, spec.sim
        self.safety = make_filter(mpc.safety, sc.model, sc.r_min)
        self.admm_cfg = mpc.admm(sc)
        topo = StepTopology(sc.x0, sc.model.pos_idx, mpc.k_neighbours)
        self.agent = build_agent(self.id, sc, self.admm_cfg, sc.x0, topo.nbrs, topo.holders, sc.goals[self.id])
        self.shapes = Shapes(sc.K, sc.model.nx, sc.model.nu, n=sc.n)
        self._it_end = 0

    def warmup(self, body: dict, n: int) -> list[float]:
        """`warm_up` this agent, then build it again from the setup: the run starts as if none had run."""
        ms = warm_up(self.agent, n)
        self.setup(body)
        return ms

    def scheduler(self, clock: RunClock, phases: Phases, iterations: int, t_first: int = 0) -> PhaseScheduler:
        """The agent's iterations t_first .. iterations-1 on `clock` (from the current counter on)."""
        if self.mpc is None:  # trajopt: the counter window follows the run's clock
            self.run_clock = clock
        self.sched = PhaseScheduler(self.agent, clock, phases, iterations, max(t_first, clock.counter(self.now_ns())),
                                    self.now_ns, self.send, self._metrics, self.dead)
        return self.sched

    def iterate(self, clock: RunClock, phases: Phases, iterations: int, t_first: int = 0, early: list = ()) -> int:
        """Run iterations until the budget is spent; returns how many this agent completed.
        `early`: (message, received, sent) of these iterations that came before them."""
        sched = self.scheduler(clock, phases, iterations, t_first)
        for h in early:
            sched.deliver(*h)
        try:
            while (wake := sched.advance()) is not None:
                self.pump(wake, sched.ready)
        finally:  # also when the run is stopped mid-iteration: the counts reach the final
            self.sched = None
            self.done += sched.done
            self.late += sched.late
            self.late_messages += sched.late_messages
        return sched.done

    def _metrics(self, r: IterationReport) -> None:
        self.publish("metrics", r.payload(self.sent, self.received), it=r.t)

    def wait_state(self, after: int, timeout_s: float) -> dict:
        """The newest sim state of a step after `after` (older ones are history in realtime)."""
        ok = self.pump(self.now_ns() + int(timeout_s * 1e9), lambda: any(k > after for k in self.states))
        if not ok:
            raise Stopped(f"no sim state after step {after} within {timeout_s:.0f} s")
        s = max(self.states)
        body = self.states[s]
        self.states = {k: v for k, v in self.states.items() if k > s}
        return body

    def mpc_steps(self, period_ns: int, phases: Phases) -> int:
        """Every sim state: re-choose the neighbourhood from the observed states (every agent
        computes the same), re-base, run the step's ADMM iterations on the clock, send the
        command. Ends on the sim's `done` state. Returns the iterations completed."""
        a, sc, I = self.agent, self.sc, self.mpc.iters_per_step
        timeout = max(60.0, 3 * self.sim_opts.cmd_timeout_s + 2 * I * period_ns / 1e9)
        last, done = -1, 0
        planned = False
        while True:
            st = self.wait_state(last, timeout)
            if st["done"]:
                return done
            s = int(st["step"])
            it0 = s * I
            # robots whose agents plan this step, as the sim saw it when it published the state
            # (every agent reads the same list), less the peers this agent has seen leave since
            active = set(st.get("active", range(sc.n))) - self.dead
            if self.id not in active:
                # (re)joining mid-run: the others hold this robot to its fallback this step and
                # expect nothing from it; tell the sim to count it in from the next step
                xf, uf = fallback_rollout(sc.model, st["x"][self.id], sc.K)
                self.command(it0, {"u": uf[0], "x": xf, "t": float(st["t"]), "step": s, "ok": False, "join": True})
                self.join_cmds += 1
                last = s
                continue
            if not planned and it0 > 0:
                a.restart_at(it0)  # a late joiner's initial guesses are not messages of iteration -1
            planned = True
            begin_step(a, sc, it0, StepTopology(st["x"], sc.model.pos_idx, self.mpc.k_neighbours, active), st["goals"][self.id])
            self._it_end = it0 + I
            # the messages of this step that came before it go to its scheduler, which hands each
            # to the agent in the phase that uses it, as for a message that comes now
            due = [h for h in self._held if h[0].it < self._it_end]
            self._held = [h for h in self._held if h[0].it >= self._it_end]
            p_ns = int(st.get("period_ns") or period_ns)  # the sim's states carry the period (lengthened in lock-step when agents fall behind)
            done += self.iterate(RunClock(int(st["epoch_ns"]) - it0 * p_ns, p_ns), phases, it0 + I, t_first=it0, early=due)
            # the safety filter sees the sensed states of this step, as in-process (swarm/run/inproc.py)
            cmd, ok, out = step_command(self.safety, a, st["x"])
            x, u = a.plan()
            self.command(self._it_end - 1, {"u": cmd, "x": x, "t": float(st["t"]), "step": s, "ok": ok, **outcome_fields(out, u[0])})
            last = s

    def final(self, iterations_done: int) -> None:
        x, u = self.agent.plan()
        rejected = self.rejected.as_dict()
        refused = self.agent.qp.refused
        if refused:  # local solves refused at the QP boundary because their data was not finite
            rejected["qp_non_finite"] = refused
        self.publish("final", {
            "x": x, "u": u, "sent": self.sent, "received": self.received, "rejected": rejected, "iterations": iterations_done,
            "late": self.late, "failures": int(self.agent.failures), "capped": int(self.agent.qp.capped),
            "late_messages": self.late_messages,
        })


def warm_up(a, n: int) -> list[float]:
    """`n` iterations (at most 50) of agent `a` alone (local, global and dual update on its own
    data, no messages), wall ms each, while the other agents do theirs on the same cores; what it
    timed if one fails (the warm-up is a measurement: a failure costs the numbers, not the run)."""
    ms: list[float] = []
    try:
        for t in range(min(max(n, 0), 50)):
            t0 = time.perf_counter()
            a.local_update(t)
            a.global_update(t)  # FC-Opt's are no-ops: it has no consensus rounds
            a.dual_update(t)
            ms.append(1e3 * (time.perf_counter() - t0))
    except Exception as e:  # noqa: BLE001
        print(f"warm-up failed after {len(ms)} iterations: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
    return ms


def _free_id(session: zenoh.Session, run: str, timeout_s: float = 2.0) -> int:
    """Lowest agent id neither on the roster nor reserved by the supervisor for an agent it spawns
    (one not on the roster yet). Best effort: two joiners at once may collide; use --id."""
    tokens = [k.split("/")[2:] for k in _roster_has(session, f"swarm/{run}/*/*", timeout_s, first=False)]  # roster/<who>, reserve/<id>
    taken = {int(who) for section, who in tokens if section in ("roster", "reserve") and who.isdigit()}
    i = 0
    while i in taken:
        i += 1
    return i


VERDICT_WAIT_S = 60.0  # a joined agent waits this long after the run for the supervisor's verdict
FIND_RUN_S = 8.0  # ... and this long for the run's supervisor to answer on the roster


def _roster_has(session: zenoh.Session, key: str, wait_s: float, first: bool = True) -> set[str]:
    """The liveliness tokens matching `key` (a subscriber with history: what the secure run's ACL
    lets an agent do; a denied one sees none). Returns at the first with `first`, else after `wait_s`."""
    found: set[str] = set()
    seen = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            found.add(str(sample.key_expr))
            seen.set()

    sub = session.liveliness().declare_subscriber(key, on, history=True)
    try:
        if first:
            seen.wait(wait_s)
        else:
            time.sleep(wait_s)
    finally:
        sub.undeclare()
    return set(found)


def _find_run(session: zenoh.Session, run: str, connect: str, seal: RunKey | None) -> None:
    """A joiner's first check: the run's supervisor is on this router, or one clear line naming
    the runs that are; a joiner without the run's key is refused here (everyone would drop its
    messages)."""
    if not _roster_has(session, roster_key(run, SUPERVISOR), FIND_RUN_S):
        runs = sorted({k.split("/")[1] for k in _roster_has(session, f"swarm/*/roster/{SUPERVISOR}", 2.0, first=False)})
        raise ConfigError("--run", run, f"a run on the router at {connect} (runs seen there: {', '.join(runs) or 'none'})")
    if seal is None and _roster_has(session, sealed_key(run), 1.0):
        raise ConfigError("--key", None, f"the run's key: run {run} seals its messages; use the exact join command swarm up printed (it has --key)")


def joiner_incarnation() -> int:
    """The seq incarnation of an agent that joins by hand (swarm/core/wire.py Stamper): its start
    time in ms (mod 2^30), so a rejoin of a lost id never repeats the seqs of its earlier life."""
    return max(1, (time.time_ns() // 1_000_000) % (1 << 30))


def _describe_run(node: AgentNode, run: str) -> str:
    if node.mpc is not None:
        m = node.mpc
        return f"joined run {run} as agent {node.id}: {m.scenario} MPC, {m.method}, {node.sc.n} robots"
    s = node.cfg
    return f"joined run {run} as agent {node.id}: trajopt, {s.admm.method}, {node.n_robots} robots, {s.iterations} iterations"


def run_node(connect: str, run: str, agent_id: int | None = None, parent_pid: int | None = None, setup_timeout_s: float = 600.0, stop: ShutdownFlag | None = None, credentials=None,
             seal: RunKey | None = None) -> int:
    """Join run `run` through the router at `connect` and plan until the budget is spent. Exit code:
    an agent of `swarm up` (parent_pid set) its own; a joined agent (`swarm agent`) the run's, as the
    supervisor judged it (EXIT_TREE_FAILED when no verdict comes). `seal`: the run's key (a secure
    run's credentials hold it too)."""
    stop = stop or ShutdownFlag()
    joined = parent_pid is None
    credentials, agent_id = agent_join(credentials, agent_id)  # a secure run's agent is the id its credentials name
    if seal is None and credentials is not None and credentials.run_key:
        seal = RunKey.from_hex(credentials.run_key, "--credentials")
    with zenoh.open(client_config(connect, credentials, run)) as session:
        if joined:
            _find_run(session, run, connect, seal)
        if agent_id is None:
            agent_id = _free_id(session, run)
        bus = ZenohBus(session, seal)
        node = AgentNode(bus, run, agent_id, stop, parent_pid, incarnation=joiner_incarnation() if joined else 0)
        bus.reject = lambda key, err: node.rejected.add(err)
        node.open()

        def work() -> str:
            node.publish("status", {"state": "joined", "detail": f"agent {agent_id}"})
            body = node.wait_setup(node.setup, setup_timeout_s)
            if joined:
                print(_describe_run(node, run), flush=True)
            ready = {"state": "ready", "detail": f"neighbours {node.agent.nbrs}"}
            if body.get("warmup"):  # --period-ms auto: time iterations on this machine first
                ready["warmup_ms"] = node.warmup(body, int(body["warmup"]))
            node.publish("status", ready)
            start = node.wait_control("start", 60.0)
            phases = Phases(*start.get("phases", Phases().as_list()))
            if node.mpc is not None:
                done = node.mpc_steps(int(start["period_ns"]), phases)
            else:
                node.run_clock = RunClock(int(start["epoch_ns"]), int(start["period_ns"]))
                done = node.iterate(node.run_clock, phases, int(start["iterations"]))
            node.final(done)
            return f"{done} iterations, {node.late} late"

        def on_stopped() -> None:  # what was planned so far still reaches the supervisor
            if node.agent is not None:
                node.final(len(node.agent.history))

        code = run_lifecycle(node, stop, work, on_stopped=on_stopped, on_close=(lambda: node.await_verdict(VERDICT_WAIT_S)) if joined else None)
    if not joined:
        return code
    v = node.verdict
    if v is None:
        print(f"run {run}: no verdict from the supervisor within {VERDICT_WAIT_S:.0f} s after the run", flush=True)
        return EXIT_TREE_FAILED
    print(f"run {run} ended: {v.get('reason', '?')} (exit code {v.get('code')})", flush=True)
    code = v.get("code")
    return code if isinstance(code, int) and not isinstance(code, bool) and 0 <= code < 256 else EXIT_TREE_FAILED


def main(argv: list[str] | None = None) -> int:
    ap = node_parser("swarm-agent", __doc__)
    ap.add_argument("--id", type=int, default=None)
    ap.add_argument("--setup-timeout", type=float, default=600.0)

    def body(a) -> int:
        if a.id is not None and a.id < 0:
            raise ConfigError("id", a.id, "an integer >= 0")
        return run_node(a.connect, a.run, a.id, a.parent_pid, a.setup_timeout, credentials=a.credentials, seal=a.seal)

    return node_main(ap, argv, body)


if __name__ == "__main__":
    sys.exit(main())
