"""One robot as its own OS process: the transport-free Agent driven by a wall clock over Zenoh.

The run's control message gives the epoch t0 and period T; the agent's iteration counter
is floor((now - t0) / T) and every message it sends carries it. Within a period the
phases run at: local update at t0 + tT, global update once every fresh copy is in (at the
latest at `global_at`·T), dual update once every fresh z is in (at the latest at
`dual_at`·T). An agent whose local update overruns its period really is late: its
messages arrive stale and it skips to the current counter. Messages to itself never
leave the process (own links are never delayed, DESIGN §2).
"""

from __future__ import annotations

import math
import queue
import sys
import time
from dataclasses import dataclass

import zenoh

from agent.admm import ADMMAgent, FCAgent
from agent.messages import Message
from agent.messages import from_envelope
from swarm.core.keys import SUPERVISOR, cmd_key, control_key, metrics_key, out_key, roster_key, sim_state_key
from swarm.core.wire import FUTURE_SLACK, MAX_AGE, RejectCounter, Shapes, Stamper, decode, outside_window
from swarm.core.errors import ConfigError, MessageError
from swarm.core.lifecycle import InboxLoop, ShutdownFlag, Stopped, node_main, node_parser, run_lifecycle
from swarm.core.transport import client_config, undeclare_all
from swarm.run.build import build_one
from swarm.run.spec import OneShot, Phases, RecedingHorizon, RunSpec, is_receding
from swarm.core.secure import agent_join

__all__ = ["Clock", "AgentNode", "run_node", "main", "FUTURE_SLACK", "MAX_AGE"]

# The iteration-counter policy (swarm/envelope.py FUTURE_SLACK / MAX_AGE) on this agent's
# wall-clock counter; MPC: a peer may be one whole step ahead (it waits in _held).


@dataclass(frozen=True)
class Clock:
    """The run's wall clock: epoch (ns since the Unix epoch) and period (ns)."""

    epoch_ns: int
    period_ns: int
    phases: Phases

    def counter(self, now_ns: int | None = None) -> int:
        now = time.time_ns() if now_ns is None else now_ns
        return math.floor((now - self.epoch_ns) / self.period_ns)

    def at(self, t: int, frac: float = 0.0) -> int:
        return self.epoch_ns + int(round((t + frac) * self.period_ns))


class AgentNode(InboxLoop):
    """The loop around one Agent. Zenoh callbacks only enqueue; all agent calls are on one thread."""

    def __init__(self, session: zenoh.Session, run: str, agent_id: int, stop: ShutdownFlag, parent_pid: int | None = None) -> None:
        self.session, self.run, self.id = session, run, agent_id
        self.stop, self.parent_pid = stop, parent_pid
        self.inbox: queue.Queue = queue.Queue()
        self.rejected = RejectCounter()
        self.stamper = Stamper(run, agent_id)
        self.shapes: Shapes | None = None
        self.agent: ADMMAgent | FCAgent | None = None
        self.sent = 0
        self.received = 0
        self.late = 0
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs: list = []
        self._token = None
        self._last_arrival: dict[str, tuple[int, int]] = {}  # round -> (recv ns, sent ns) of the newest fresh message
        self.stop_cmd = False
        self.sent_cmds = 0
        # MPC: agent messages of a step this agent has not re-based for yet wait here (a faster
        # peer may start step s+1 first); trajopt has one step, so nothing ever waits
        self._it_end = math.inf
        self._held: list[Message] = []
        self.states: dict[int, dict] = {}  # MPC: sim states not consumed yet, by step
        self._state_max = -1  # MPC: newest sim step seen
        self.mpc = None
        self.clock: Clock | None = None  # trajopt: set at start
        self.dead: set[int] = set()  # agents whose roster token went: never waited for
        self.join_cmds = 0  # MPC: steps this agent joined (or rejoined) without planning

    # ---- transport ------------------------------------------------------------------------
    def open(self) -> None:
        # subscriptions first, token last: whoever sees the token can already reach us
        self._subs.append(self.session.declare_subscriber(f"swarm/{self.run}/in/{self.id}/**", self._on_in))
        self._subs.append(self.session.declare_subscriber(control_key(self.run), self._on_control))
        self._subs.append(self.session.declare_subscriber(sim_state_key(self.run), self._on_state))
        self._subs.append(self.session.liveliness().declare_subscriber(f"swarm/{self.run}/roster/*", self._on_roster))
        self._token = self.session.liveliness().declare_token(roster_key(self.run, self.id))

    def close(self) -> None:
        undeclare_all([self._token], self._subs, self._pubs.values())
        self._token = None
        self._subs.clear()
        self._pubs.clear()

    def _on_in(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        shapes = self.shapes
        if shapes is None:
            self.rejected.add(MessageError("early", "agent message before setup"))
            return
        try:
            env = decode(sample.payload.to_bytes(), run=self.run, key=key, shapes=shapes)
            msg = from_envelope(env)
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("msg", now, env.sent, msg))

    def _on_state(self, sample: zenoh.Sample) -> None:
        shapes = self.shapes
        if shapes is None or shapes.n is None:
            self.rejected.add(MessageError("early", "sim state before an MPC setup"))
            return
        try:
            env = decode(sample.payload.to_bytes(), run=self.run, key=str(sample.key_expr), shapes=shapes)
            p = env.payload
            missing = [k for k in ("step", "goals", "done", "epoch_ns") if k not in p]
            if missing:
                raise MessageError("schema", f"sim state lacks {missing}")
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("state", time.time_ns(), env.sent, p))

    def _on_roster(self, sample: zenoh.Sample) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if who.isdigit() and int(who) != self.id:
            self.inbox.put(("roster", time.time_ns(), 0, (int(who), sample.kind == zenoh.SampleKind.PUT)))

    def _on_control(self, sample: zenoh.Sample) -> None:
        try:
            env = decode(sample.payload.to_bytes(), run=self.run, key=str(sample.key_expr))
        except MessageError as e:
            self.rejected.add(e)
            return
        self.inbox.put(("control", time.time_ns(), env.sent, env.payload))

    def _pub(self, key: str) -> zenoh.Publisher:
        p = self._pubs.get(key)
        if p is None:
            p = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._pubs[key] = p
        return p

    def publish(self, kind: str, payload: dict, it: int = -1) -> None:
        self._pub(metrics_key(self.run, self.id)).put(self.stamper.make(kind, SUPERVISOR, it, payload))

    def send(self, msgs: list[Message]) -> None:
        for m in msgs:
            if m.dst == self.id:
                self.agent.receive(m)
                continue
            self._pub(out_key(self.run, m.src, m.dst, m.round)).put(self.stamper.message(m))
            self.sent += 1

    # ---- waiting ------------------------------------------------------------------------------
    def _handle(self, item, control: list | None) -> None:
        kind, recv, sent, body = item
        if kind == "control":
            if body.get("cmd") in ("stop", "finish"):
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
            self._held.append(body)
            return
        t = getattr(self, "_t", None)
        if t is not None and body.it >= t:
            self._last_arrival[body.round] = (recv, sent)
        self.agent.receive(body)

    def _it_window(self) -> tuple[int, int]:
        """The iteration counters this agent accepts now (see FUTURE_SLACK / MAX_AGE)."""
        if self.mpc is not None:
            I = self.mpc.iters_per_step
            now = max(0, self._it_end - I)
            return now - MAX_AGE, self._it_end - 1 + I
        now = self.clock.counter() if self.clock is not None else 0
        return now - MAX_AGE, max(now, 0) + FUTURE_SLACK

    # ---- the run ------------------------------------------------------------------------------
    def setup(self, body: dict) -> None:
        if is_receding(body.get("config")):
            return self.setup_mpc(body)
        from sim.scenarios.trajopt import circle_swap

        cfg = RunSpec.from_dict(body.get("config", {}), expect=OneShot).schedule
        n = body.get("n_agents", cfg.scenario.n_agents)
        if not (0 <= self.id < n):
            raise ConfigError("agent id", self.id, f"0..{n - 1} for a run of {n} agents")
        problem = circle_swap(cfg.scenario, seed=cfg.seed)
        self.agent = build_one(problem, cfg.admm, self.id)
        self.problem, self.cfg = problem, cfg
        self.shapes = Shapes(problem.K, problem.model.nx, problem.model.nu)

    def _fresh_lg(self, t: int) -> bool:
        """Every fresh message of the round is in; a peer whose token went is not waited for."""
        a, dead = self.agent, self.dead
        if isinstance(a, FCAgent):
            return all(s >= t or j in dead for j, s in zip(a.nbrs[1:], a.pred_stamp[1:]))
        return all(s >= t or j in dead for j, s in zip(a.holders, a.c_stamp))

    def _fresh_gl(self, t: int) -> bool:
        a, dead = self.agent, self.dead
        if isinstance(a, FCAgent):
            return True
        return all(s >= t or j in dead for j, s in zip(a.nbrs, a.z_stamp))

    def _lat(self, rnd: str, wait_start_ns: int) -> float:
        """Transport time this agent waited on: from max(sent, wait start) to the arrival of the
        last fresh message of the round. Zero if everything was in before it began to wait."""
        v = self._last_arrival.get(rnd)
        if v is None or v[0] <= wait_start_ns:
            return 0.0
        return (v[0] - max(v[1], wait_start_ns)) / 1e6

    def setup_mpc(self, body: dict) -> None:
        """An MPC run: the scenario from the config, this agent as run_mpc builds it."""
        from agent.horizon import build_agent, holders_of, neighbourhoods
        from swarm.run.build import build_scenario

        spec = RunSpec.from_dict(body["config"], expect=RecedingHorizon)
        mpc, opts = spec.schedule, spec.sim
        sc = build_scenario(mpc, body.get("n_agents", mpc.n_agents))
        if not (0 <= self.id < sc.n):
            raise ConfigError("agent id", self.id, f"0..{sc.n - 1} for a run of {sc.n} agents")
        self.mpc, self.sc, self.sim_opts = mpc, sc, opts
        self.admm_cfg = mpc.admm(sc)
        nbrs = neighbourhoods(sc.x0, sc.model.pos_idx, mpc.k_neighbours)
        self.agent = build_agent(self.id, sc, self.admm_cfg, sc.x0, nbrs, holders_of(nbrs), sc.goals[self.id])
        self.shapes = Shapes(sc.K, sc.model.nx, sc.model.nu, n=sc.n)
        self._it_end = 0

    def wait_state(self, after: int, timeout_s: float) -> dict:
        """The newest sim state of a step after `after` (older ones are history in realtime)."""
        deadline = time.time_ns() + int(timeout_s * 1e9)
        ok = self.pump(deadline, lambda: any(k > after for k in self.states))
        if not ok:
            raise Stopped(f"no sim state after step {after} within {timeout_s:.0f} s")
        s = max(self.states)
        body = self.states[s]
        self.states = {k: v for k, v in self.states.items() if k > s}
        return body

    def mpc_steps(self, period_ns: int, phases: Phases) -> int:
        """Every sim state: re-choose the neighbourhood from the observed states (every agent
        computes the same), re-base, run the step's ADMM iterations on the wall clock, send
        the command. Ends on the sim's `done` state. Returns the iterations completed."""
        from agent.horizon import fallback_rollout, holders_of, neighbourhoods, rebase_agent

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
                self._pub(cmd_key(self.run, self.id)).put(self.stamper.make("cmd", "sim", it0, {"u": uf[0], "x": xf, "t": float(st["t"]), "step": s, "ok": False, "join": True}))
                self.sent_cmds += 1
                self.join_cmds += 1
                last = s
                continue
            if not planned and it0 > 0:
                a.restart_at(it0)  # a late joiner's initial guesses are not messages of iteration -1
            planned = True
            nbrs = neighbourhoods(st["x"], sc.model.pos_idx, self.mpc.k_neighbours)
            pinned = frozenset(j for j in nbrs[self.id][1:] if j not in active)
            rebase_agent(a, sc, it0, st["x"], nbrs[self.id], holders_of(nbrs, active)[self.id], st["goals"][self.id], pinned)
            self._it_end = it0 + I
            held, self._held = self._held, []
            for m in held:
                if m.it < self._it_end:
                    a.receive(m)
                else:
                    self._held.append(m)
            clock = Clock(int(st["epoch_ns"]) - it0 * period_ns, period_ns, phases)
            done += self.iterate(clock, it0 + I, t_first=it0)
            x, u = a.plan()
            self._pub(cmd_key(self.run, self.id)).put(self.stamper.make("cmd", "sim", self._it_end - 1, {"u": u[0], "x": x, "t": float(st["t"]), "step": s, "ok": bool(a.last_ok)}))
            self.sent_cmds += 1
            last = s

    def iterate(self, clock: Clock, iterations: int, t_first: int = 0) -> int:
        """Run iterations until the budget is spent; returns how many this agent completed."""
        a = self.agent
        holders_src = [j for j in getattr(a, "holders", []) if j != self.id]
        nbr_src = list(a.nbrs[1:])
        t = max(t_first, clock.counter())
        done = 0
        ph = clock.phases
        while t < iterations:
            self.pump(clock.at(t))
            self._t = t
            self._last_arrival.clear()
            w0 = time.perf_counter()
            if ph.solve_by is not None:  # the local solves end by this point of the period
                a.qp.deadline = w0 + (clock.at(t, ph.solve_by) - time.time_ns()) / 1e9
            msgs = a.local_update(t)
            self.send(msgs)
            c_local = time.perf_counter() - w0
            w1 = time.perf_counter()
            ws_lg = time.time_ns()
            self.pump(clock.at(t, ph.global_at), lambda: self._fresh_lg(t))
            wait_lg = time.perf_counter() - w1
            w2 = time.perf_counter()
            self.send(a.global_update(t))
            c_global = time.perf_counter() - w2
            w3 = time.perf_counter()
            ws_gl = time.time_ns()
            if not isinstance(a, FCAgent):
                self.pump(clock.at(t, ph.dual_at), lambda: self._fresh_gl(t))
            wait_gl = time.perf_counter() - w3
            w4 = time.perf_counter()
            a.dual_update(t)
            c_dual = time.perf_counter() - w4
            st = a.end_iteration()
            done += 1
            now = time.time_ns()
            late = now > clock.at(t + 1)
            self.late += int(late)
            t_next = max(t + 1, clock.counter(now))
            self.publish(
                "metrics",
                {
                    "t": t,
                    "primal": st.primal,
                    "dual": st.dual,
                    "stale_gl": st.stale_gl,
                    "stale_gl_src": nbr_src,
                    "stale_lg": st.stale_lg,
                    "stale_lg_src": holders_src,
                    "solve_ms": st.solve_ms,
                    "rho": st.rho,
                    "compute_ms": 1e3 * (c_local + c_global + c_dual),
                    "comm_ms": self._lat("lg", ws_lg) + self._lat("gl", ws_gl),
                    "wait_ms": 1e3 * (wait_lg + wait_gl),
                    "late": late,
                    "skipped": t_next - t - 1,
                    "sent": self.sent,
                    "received": self.received,
                },
                it=t,
            )
            t = t_next
        self._t = None
        return done

    def final(self, iterations_done: int) -> None:
        x, u = self.agent.plan()
        rejected = self.rejected.as_dict()
        refused = int(getattr(self.agent.qp, "refused", 0))
        if refused:  # local solves refused at the QP boundary because their data was not finite
            rejected["qp_non_finite"] = refused
        self.publish(
            "final",
            {
                "x": x,
                "u": u,
                "sent": self.sent,
                "received": self.received,
                "rejected": rejected,
                "iterations": iterations_done,
                "late": self.late,
                "failures": int(self.agent.failures),
                "capped": int(self.agent.qp.capped),
            },
        )


def _free_id(session: zenoh.Session, run: str, timeout_s: float = 2.0) -> int:
    """Lowest agent id without a roster token (best effort: two joiners at once may collide; use --id)."""
    taken: set[int] = set()
    for reply in session.liveliness().get(f"swarm/{run}/roster/*", timeout=timeout_s):
        try:
            chunk = str(reply.ok.key_expr).rsplit("/", 1)[-1]
        except Exception:  # an error reply carries no key
            continue
        if chunk.isdigit():
            taken.add(int(chunk))
    i = 0
    while i in taken:
        i += 1
    return i


def run_node(connect: str, run: str, agent_id: int | None = None, parent_pid: int | None = None, setup_timeout_s: float = 600.0, stop: ShutdownFlag | None = None, credentials=None) -> int:
    """Join run `run` through the router at `connect` and plan until the budget is spent. Exit code."""
    stop = stop or ShutdownFlag()
    credentials, agent_id = agent_join(credentials, agent_id)  # a secure run's agent is the id its credentials name
    with zenoh.open(client_config(connect, credentials, run)) as session:
        if agent_id is None:
            agent_id = _free_id(session, run)
        node = AgentNode(session, run, agent_id, stop, parent_pid)
        node.open()

        def work() -> str:
            node.publish("status", {"state": "joined", "detail": f"agent {agent_id}"})
            node.wait_setup(node.setup, setup_timeout_s, fatal=("agent id",))
            node.publish("status", {"state": "ready", "detail": f"neighbours {node.agent.nbrs}"})
            start = node.wait_control("start", 60.0)
            phases = Phases(*start.get("phases", Phases().as_list()))
            if node.mpc is not None:
                done = node.mpc_steps(int(start["period_ns"]), phases)
            else:
                node.clock = Clock(int(start["epoch_ns"]), int(start["period_ns"]), phases)
                done = node.iterate(node.clock, int(start["iterations"]))
            node.final(done)
            return f"{done} iterations, {node.late} late"

        def on_stopped() -> None:  # what was planned so far still reaches the supervisor
            if node.agent is not None:
                node.final(len(node.agent.history))

        return run_lifecycle(node, stop, work, on_stopped=on_stopped)


def main(argv: list[str] | None = None) -> int:
    ap = node_parser("swarm-agent", __doc__)
    ap.add_argument("--id", type=int, default=None)
    ap.add_argument("--setup-timeout", type=float, default=600.0)

    def body(a) -> int:
        if a.id is not None and a.id < 0:
            raise ConfigError("id", a.id, "an integer >= 0")
        return run_node(a.connect, a.run, a.id, a.parent_pid, a.setup_timeout, credentials=a.credentials)

    return node_main(ap, argv, body)


if __name__ == "__main__":
    sys.exit(main())
