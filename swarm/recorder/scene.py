"""Foxglove visualisation channels derived from a run's raw messages (docs/architecture.md §6).

`SceneBuilder` sees the recorded envelopes one by one (live in the recorder, or offline
from a file) and returns the messages to add beside them:

* `/viz/scene` — `foxglove.SceneUpdate`: every robot (footprint of diameter r_min, heading,
  id), its goal, its planned horizon (its consensus trajectory z_i, FC's own plan, the plan
  of its latest `cmd`, and at the end its exported plan), the neighbour predictions it has
  received (z_j, or FC plans), and one
  line per link coloured by the staleness of the latest message on it. Poses come from the
  simulator's `state` messages when the run has them, otherwise from the first knot of the
  agent's own plan (trajectory optimisation: the robots do not move while they plan).
  Only entities that changed are re-sent, at most every `scene_period_ns`. MPC runs (sim
  process): every robot's pose and the current goals from `sim/state`, the horizon from the
  robot's latest `cmd`, the scenery boxes; links and received predictions restart every step.
* `/viz/agent/<i>`, `/viz/link/<i>/<j>`, `/viz/residuals`, `/viz/safety/<i>` — JSON (with a JSON schema) for
  Foxglove's Plot panel: residuals, solve time, ρ and staleness per link, what the safety filter did.

Everything is computed from the messages' log times, so rebuilding the channels offline
from the raw ones gives the same result as the live recorder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.schema import build_file_descriptor_set

from sim.scenarios.trajopt import circle_swap
from swarm.core.errors import MessageError
from swarm.core.wire import decode
from swarm.recorder.channels import VizChannel
from swarm.recorder.reader import ARRIVAL, RecordedMessage, arrival
from swarm.run.build import build_scenario, model_view
from swarm.run.spec import OneShot, RecedingHorizon, RunSpec, is_receding

__all__ = ["PALETTE", "RESIDUALS_CHANNEL", "RESIDUALS_TOPIC", "SCENE_CHANNEL", "SCENE_TOPIC", "SceneBuilder", "VizChannel", "VizMessage", "agent_topic", "link_topic", "safety_topic", "staleness_color"]

SCENE_TOPIC = "/viz/scene"
RESIDUALS_TOPIC = "/viz/residuals"
FRAME = "world"
_SCENE_SCHEMA = build_file_descriptor_set(SceneUpdate).SerializeToString()

# tab10: one colour per agent id (modulo 10)
PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]
# staleness 0, 1, 2, >= 3 iterations: green, yellow, orange, red
_STALE = [(0.1, 0.75, 0.2), (0.95, 0.85, 0.1), (1.0, 0.5, 0.0), (0.85, 0.05, 0.05)]


def agent_topic(i: int) -> str:
    return f"/viz/agent/{i}"


def link_topic(i: int, j: int) -> str:
    return f"/viz/link/{i}/{j}"


def safety_topic(i: int) -> str:
    """Robot i's safety filter, one message per control step (plot `.delta`, `.intervened`)."""
    return f"/viz/safety/{i}"


def staleness_color(d: int) -> tuple[float, float, float]:
    return _STALE[min(max(int(d), 0), len(_STALE) - 1)]


def _json_schema(title: str, props: dict[str, str]) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": {k: {"type": v} for k, v in props.items()}}).encode()


_AGENT_PROPS = {"it": "integer", "primal": "number", "dual": "number", "solve_ms": "number", "solve_ms_max": "number", "compute_ms": "number", "comm_ms": "number", "wait_ms": "number", "late": "boolean", "staleness_mean": "number"}
_LINK_PROPS = {"it": "integer", "rho": "number", "staleness": "integer"}
_RES_PROPS = {"it": "integer", "primal": "number", "dual": "number", "agents": "integer"}
_SAFETY_PROPS = {"step": "integer", "mode": "string", "intervened": "boolean", "delta": "number", "ms": "number"}
_SCHEMAS = {
    "swarm.SafetyStep": _json_schema("swarm.SafetyStep", _SAFETY_PROPS),
    "swarm.AgentIteration": _json_schema("swarm.AgentIteration", _AGENT_PROPS),
    "swarm.LinkIteration": _json_schema("swarm.LinkIteration", _LINK_PROPS),
    "swarm.Residuals": _json_schema("swarm.Residuals", _RES_PROPS),
}


@dataclass(frozen=True)
class VizMessage:
    topic: str
    encoding: str  # "protobuf" | "json"
    schema_name: str
    schema_encoding: str  # "protobuf" | "jsonschema"
    schema_data: bytes
    data: bytes
    log_time: int

    @property
    def channel(self) -> VizChannel:
        return VizChannel(self.topic, self.encoding, self.schema_name, self.schema_encoding, self.schema_data)


# the channels every run has from its start (the per-agent and per-link ones come with the agents)
SCENE_CHANNEL = VizChannel(SCENE_TOPIC, "protobuf", "foxglove.SceneUpdate", "protobuf", _SCENE_SCHEMA)
RESIDUALS_CHANNEL = VizChannel(RESIDUALS_TOPIC, "json", "swarm.Residuals", "jsonschema", _SCHEMAS["swarm.Residuals"])


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _p3(p: np.ndarray) -> Point3:
    return Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)


def _v3(p: np.ndarray) -> Vector3:
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)


def _yaw_quat(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))


@dataclass
class _Geometry:
    n: int | None = None
    r_min: float = 0.5
    pos_idx: tuple[int, ...] | None = None
    heading_idx: int | None = None  # state index of the heading angle (dubins)
    vel_idx: tuple[int, ...] | None = None  # state indices of the velocity (double integrator, drone)
    goals: np.ndarray | None = None
    mpc: bool = False  # a receding-horizon run: poses from sim/state, horizons from cmd
    boxes: list = None  # static scenery (sim.scenarios.mpc.Box)

    def infer(self, nx: int) -> None:
        """For runs whose setup this build cannot read (a scenario plug-in not installed here):
        positions from the first two state entries."""
        if self.pos_idx is None:
            self.pos_idx = (0, 1)

    def use_view(self, view: dict) -> None:
        """The robots' look as a recorded config holds it: {pos_idx, heading_idx, vel_idx}."""
        self.pos_idx = tuple(view["pos_idx"])
        self.heading_idx = view.get("heading_idx")
        self.vel_idx = tuple(view["vel_idx"]) if view.get("vel_idx") is not None else None

    def use_model(self, m) -> None:
        """Positions from the dynamics model `m`; its heading, else its velocity, which the arrow follows."""
        self.use_view(model_view(m))


def _geometry_from_mpc(config: dict, n_agents: int | None) -> _Geometry:
    """An MPC run's geometry: the scenario as the sim builds it (robots, r_min, goals, scenery)."""

    mpc = RunSpec.from_dict(config, expect=RecedingHorizon).schedule
    sc = build_scenario(mpc, n_agents if isinstance(n_agents, int) and n_agents > 0 else None)
    g = _Geometry(n=sc.n, r_min=float(sc.r_min), goals=np.asarray(sc.goals), mpc=True, boxes=list(sc.boxes))
    g.use_model(sc.model)
    return g


def _geometry_from_config(config: dict, n_agents: int | None) -> _Geometry:
    if is_receding(config):
        try:
            return _geometry_from_mpc(config, n_agents)
        except Exception:  # an MPC setup this build cannot read (a scenario plug-in not installed here)
            return _Geometry(n=n_agents, mpc=True)
    g = _Geometry(n=n_agents)
    admm = config.get("admm", {}) if isinstance(config, dict) else {}
    sc = config.get("scenario", {}) if isinstance(config, dict) else {}
    for src in (sc, admm):
        if isinstance(src, dict) and isinstance(src.get("r_min"), (int, float)):
            g.r_min = float(src["r_min"])
    try:

        plan = RunSpec.from_dict(config, expect=OneShot).schedule
        prob = circle_swap(plan.scenario, seed=plan.seed)
    except Exception:  # another scenario's config: positions are guessed from the state size
        return g
    g.n = prob.n
    g.r_min = float(prob.r_min)
    g.goals = np.asarray(prob.goals)
    g.use_model(prob.model)
    return g


class SceneBuilder:
    """Turns recorded envelopes into visualisation messages; `feed` one message, `flush` at the end."""

    def __init__(self, run: str, scene_period_ns: int = 100_000_000) -> None:
        self.run = run
        self.period = scene_period_ns
        self.geo = _Geometry()
        self.pose: dict[int, np.ndarray] = {}  # latest observed state (sim) per agent
        self.has_state: set[int] = set()
        self.method = "da"
        self.plan: dict[int, np.ndarray] = {}  # planned horizon (K+1, nx): z_i, FC's own plan, cmd's plan, the final plan
        self.plan_it: dict[int, int] = {}
        self.received: dict[int, dict[int, np.ndarray]] = {}  # i -> j -> latest prediction of j at i
        # (j, iteration) -> what j sent its holders then (z_j, or FC's plan): an `in` record is only
        # the arrival of that message, its payload is the `out` one's
        self.sent: dict[tuple[int, int], np.ndarray] = {}
        self.link_stale: dict[tuple[int, int], int] = {}  # (i, j): staleness at i of the latest z_j
        self.iter_metrics: dict[int, dict[int, tuple[float, float]]] = {}  # t -> agent -> (primal, dual)
        self.dirty: set[str] = set()
        self.last_scene = None
        self.scenes = 0
        self.ignored = 0
        self.step: int | None = None  # MPC: the step of the latest sim state

    # ---- input ----------------------------------------------------------------------------------
    def feed(self, topic: str, data: bytes, log_time: int, fmt: str = "envelope") -> list[VizMessage]:
        out: list[VizMessage] = []
        if fmt == ARRIVAL:
            a = arrival(RecordedMessage(topic, log_time, log_time, data, fmt))
            if a is not None and a.src != a.dst and a.round == ("lg" if self.method == "fc" else "gl") and (a.src, a.it) in self.sent:
                self.received.setdefault(a.dst, {})[a.src] = self.sent[(a.src, a.it)]
                self.dirty.add(f"received/{a.dst}")
        elif fmt == "envelope":
            parts = topic.split("/")
            if len(parts) >= 3 and parts[0] == "swarm" and parts[1] == self.run and self._wanted(parts[2:]):
                try:
                    env = decode(data, run=self.run, key=topic)
                except MessageError:
                    self.ignored += 1
                else:
                    try:
                        self._apply(parts[2:], env, log_time, out)
                    except (KeyError, ValueError, TypeError, IndexError, AttributeError):
                        self.ignored += 1  # decodes, but makes no sense for this run: skipped, counted
        out.extend(self.poll(log_time))
        return out

    def _wanted(self, rest: list[str]) -> bool:
        sec = rest[0]
        if sec == "out":  # what agent i sends about itself: z_i (ADMM) or its own plan (FC), what its holders receive
            return len(rest) == 4 and rest[3] == ("lg" if self.method == "fc" else "gl")
        if sec == "in":  # a delivery recorded in full (seen before its `out`, or an older recording): what an agent received
            return len(rest) == 4 and rest[1] != rest[2] and rest[3] == ("lg" if self.method == "fc" else "gl")
        return sec in ("metrics", "state", "cmd", "control") or rest == ["sim", "state"]

    def _apply(self, rest: list[str], env, t: int, out: list[VizMessage]) -> None:
        k, p = env.kind, env.payload
        if k == "control" and p["cmd"] == "setup" and "config" in p:
            self.geo = _geometry_from_config(p["config"], p.get("n_agents"))
            admm = p["config"].get("admm", p["config"].get("mpc", {}))
            self.method = admm.get("method", self.method) if isinstance(admm, dict) else self.method
            self.dirty.add("goals")
            if self.geo.boxes:
                self.dirty.add("scenery")
        elif k == "state" and rest == ["sim", "state"]:
            self._sim_state(p)
        elif rest[0] == "out" and k in ("consensus", "plan"):
            i = int(env.src)
            if env.it > self.plan_it.get(i, -2):  # z_i goes to every holder: take each iteration's once
                self.plan_it[i] = env.it
                self.sent[(i, env.it)] = v = p["z"] if k == "consensus" else p["x"]
                if not self.geo.mpc:  # MPC: the plan drawn is the cmd's
                    self._set_plan(i, v)
                for key in [key for key in self.sent if key[0] == i and key[1] < env.it - 64]:  # older than any delivery
                    del self.sent[key]
        elif k in ("cmd", "final") and "x" in p:
            self._set_plan(int(env.src), p["x"])
            if k == "cmd" and p.get("safety") in ("pass", "filter", "brake"):
                out.append(self._json(safety_topic(int(env.src)), "swarm.SafetyStep", {
                    "step": int(p["step"]), "mode": p["safety"], "intervened": p["safety"] != "pass",
                    "delta": float(p.get("safety_delta", 0.0)), "ms": float(p.get("safety_ms", 0.0))}, t))
        elif k == "state":
            i = int(env.dst)
            self.geo.infer(p["x"].shape[-1])
            self.pose[i] = p["x"]
            self.has_state.add(i)
            self.dirty.add(f"robot/{i}")
            self.dirty.add("links")
        elif rest[0] == "in" and k in ("consensus", "plan"):
            i, j = int(env.dst), int(env.src)
            self.received.setdefault(i, {})[j] = p["z"] if k == "consensus" else p["x"]
            self.dirty.add(f"received/{i}")
        elif k == "metrics":
            self._metrics(int(env.src), p, t, out)

    def _sim_state(self, p: dict) -> None:
        """Every robot's observed state (MPC sim), the goals as they are now, a new step."""
        x = p["x"]
        n = self.geo.n if self.geo.n is not None else len(x)
        if x.ndim != 2 or len(x) != n:
            raise ValueError(f"sim state of shape {x.shape} for {n} robots")
        self.geo.infer(x.shape[-1])
        step = p.get("step")
        if step is not None and step != self.step:
            # neighbourhoods are re-chosen every step: last step's links and predictions are gone
            self.step = step
            self.dirty.update(f"received/{i}" for i in self.received)
            self.received.clear()
            self.link_stale.clear()
        for i in range(n):
            self.pose[i] = x[i]
            self.has_state.add(i)
            self.dirty.add(f"robot/{i}")
        self.dirty.add("links")
        g = p.get("goals")
        if g is not None and g.shape == x.shape and (self.geo.goals is None or self.geo.goals.shape != g.shape or not np.array_equal(self.geo.goals, g)):
            self.geo.goals = g
            self.dirty.add("goals")

    def _set_plan(self, i: int, x: np.ndarray) -> None:
        self.geo.infer(x.shape[-1])
        self.plan[i] = x
        self.dirty.add(f"plan/{i}")
        if i not in self.has_state:
            self.dirty.add(f"robot/{i}")
            self.dirty.add("links")

    def _metrics(self, i: int, p: dict, t: int, out: list[VizMessage]) -> None:
        it = p["t"]
        st = p["stale_gl"] + p["stale_lg"]
        out.append(
            self._json(
                agent_topic(i),
                "swarm.AgentIteration",
                {
                    "it": it,
                    "primal": p["primal"],
                    "dual": p["dual"],
                    "solve_ms": float(sum(p["solve_ms"])),
                    "solve_ms_max": float(max(p["solve_ms"], default=0.0)),
                    "compute_ms": p["compute_ms"],
                    "comm_ms": p["comm_ms"],
                    "wait_ms": p["wait_ms"],
                    "late": p["late"],
                    "staleness_mean": float(np.mean(st)) if st else 0.0,
                },
                t,
            )
        )
        # rho is over the agent's neighbourhood, itself first (stale_gl_src lists the others)
        srcs = [i] + list(p["stale_gl_src"])
        stale = dict(zip(p["stale_gl_src"], p["stale_gl"]))
        for j, rho in zip(srcs, p["rho"]):
            if j == i:
                continue
            d = int(stale.get(j, 0))
            self.link_stale[(i, j)] = d
            out.append(self._json(link_topic(i, j), "swarm.LinkIteration", {"it": it, "rho": rho, "staleness": d}, t))
        self.dirty.add("links")
        row = self.iter_metrics.setdefault(it, {})
        row[i] = (p["primal"], p["dual"])
        n = self.geo.n
        if n is not None and len(row) == n:
            prim = float(np.sqrt(sum(a * a for a, _ in row.values())))
            dual = float(np.sqrt(sum(b * b for _, b in row.values())))
            out.append(self._json(RESIDUALS_TOPIC, "swarm.Residuals", {"it": it, "primal": prim, "dual": dual, "agents": n}, t))
            del self.iter_metrics[it]

    @staticmethod
    def _json(topic: str, schema: str, obj: dict, t: int) -> VizMessage:
        return VizMessage(topic, "json", schema, "jsonschema", _SCHEMAS[schema], json.dumps(obj, separators=(",", ":")).encode(), t)

    # ---- output -----------------------------------------------------------------------------------
    def poll(self, now: int) -> list[VizMessage]:
        """The scene update due at log time `now` (changed entities only), if any."""
        if not self.dirty or (self.last_scene is not None and now - self.last_scene < self.period):
            return []
        return [self._scene(now)]

    def flush(self, now: int) -> list[VizMessage]:
        return [self._scene(now)] if self.dirty else []

    def _scene(self, now: int) -> VizMessage:
        ts = Timestamp(seconds=now // 1_000_000_000, nanos=now % 1_000_000_000)
        ents = [e for name in sorted(self.dirty) if (e := self._entity(name, ts)) is not None]
        self.dirty.clear()
        self.last_scene = now
        self.scenes += 1
        data = SceneUpdate(entities=ents).SerializeToString()
        return VizMessage(SCENE_TOPIC, "protobuf", "foxglove.SceneUpdate", "protobuf", _SCENE_SCHEMA, data, now)

    def position(self, i: int) -> np.ndarray | None:
        g = self.geo
        if g.pos_idx is None:
            return None
        if i in self.pose:
            return self.pose[i][list(g.pos_idx)]
        if i in self.plan:
            return self.plan[i][0, list(g.pos_idx)]
        return None

    def _heading(self, i: int) -> float | None:
        g = self.geo
        x = self.pose[i] if i in self.pose else (self.plan[i][0] if i in self.plan else None)
        if x is None:
            return None
        if g.heading_idx is not None:
            return float(x[g.heading_idx])
        if i not in self.pose and i in self.plan and len(self.plan[i]) > 1:
            v = self.plan[i][1, list(g.pos_idx)] - self.plan[i][0, list(g.pos_idx)]  # direction of the plan's first step
        elif g.vel_idx is not None:
            v = x[list(g.vel_idx)]
        else:
            return None
        return float(np.arctan2(v[1], v[0])) if np.hypot(v[0], v[1]) > 1e-9 else None

    def _entity(self, name: str, ts: Timestamp) -> SceneEntity | None:
        kind, _, rest = name.partition("/")
        g = self.geo
        if kind == "goals":
            if g.goals is None or g.pos_idx is None:
                return None
            spheres = [SpherePrimitive(pose=Pose(position=_v3(gl[list(g.pos_idx)]), orientation=Quaternion(w=1.0)), size=Vector3(x=0.15, y=0.15, z=0.15), color=_color(PALETTE[i % 10], 0.9)) for i, gl in enumerate(g.goals)]
            return SceneEntity(timestamp=ts, frame_id=FRAME, id="goals", spheres=spheres)
        if kind == "scenery":
            cubes = [CubePrimitive(pose=Pose(position=Vector3(x=float(b.center[0]), y=float(b.center[1]), z=float(b.center[2])), orientation=Quaternion(w=1.0)), size=Vector3(x=2 * b.half[0], y=2 * b.half[1], z=2 * b.half[2]), color=_color(b.color[:3], 0.5)) for b in (g.boxes or [])]
            return SceneEntity(timestamp=ts, frame_id=FRAME, id="scenery", cubes=cubes)
        if kind == "robot":
            i = int(rest)
            p = self.position(i)
            if p is None:
                return None
            c = PALETTE[i % 10]
            yaw = self._heading(i)
            pose = Pose(position=_v3(p), orientation=_yaw_quat(yaw or 0.0))
            cyl = CylinderPrimitive(pose=pose, size=Vector3(x=g.r_min, y=g.r_min, z=0.05), bottom_scale=1.0, top_scale=1.0, color=_color(c, 0.6))
            arrows = [] if yaw is None else [ArrowPrimitive(pose=pose, shaft_length=0.6 * g.r_min, shaft_diameter=0.04, head_length=0.15, head_diameter=0.1, color=_color(c))]
            text = TextPrimitive(pose=Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=0.3), orientation=Quaternion(w=1.0)), billboard=True, font_size=14, scale_invariant=True, color=_color((1, 1, 1)), text=str(i))
            return SceneEntity(timestamp=ts, frame_id=FRAME, id=f"robot/{i}", cylinders=[cyl], arrows=arrows, texts=[text])
        if kind == "plan":
            i = int(rest)
            pts = [_p3(q) for q in self.plan[i][:, list(g.pos_idx)]]
            line = LinePrimitive(type=LinePrimitive.LINE_STRIP, pose=Pose(orientation=Quaternion(w=1.0)), thickness=0.05, points=pts, color=_color(PALETTE[i % 10]))
            return SceneEntity(timestamp=ts, frame_id=FRAME, id=f"plan/{i}", lines=[line])
        if kind == "received":
            i = int(rest)
            lines = []
            for j, xj in sorted(self.received.get(i, {}).items()):
                q = xj[:, list(g.pos_idx)]
                q = np.concatenate([q[::2], q[-1:]]) if len(q) % 2 == 0 else q[::2]  # every 2nd knot and the last
                lines.append(LinePrimitive(type=LinePrimitive.LINE_STRIP, pose=Pose(orientation=Quaternion(w=1.0)), thickness=0.02, points=[_p3(v) for v in q], color=_color(PALETTE[j % 10], 0.35)))
            return SceneEntity(timestamp=ts, frame_id=FRAME, id=f"received/{i}", lines=lines)
        if kind == "links":
            lines = []
            for (i, j), d in sorted(self.link_stale.items()):
                pi, pj = self.position(i), self.position(j)
                if pi is None or pj is None:
                    continue
                lines.append(LinePrimitive(type=LinePrimitive.LINE_LIST, pose=Pose(orientation=Quaternion(w=1.0)), thickness=0.02, points=[_p3(pi), _p3(pj)], color=_color(staleness_color(d), 0.8)))
            return SceneEntity(timestamp=ts, frame_id=FRAME, id="links", lines=lines)
        return None
