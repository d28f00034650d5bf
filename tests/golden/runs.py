"""The golden in-process runs: one trajectory optimisation and one MPC run, small enough for CI."""

from __future__ import annotations

from dataclasses import replace

GOLDEN_RUNS = ("trajopt", "mpc")


def run_golden(name: str, backend: str) -> dict:
    """Outcome of golden run `name` with the local-QP solver `backend` (the family's settings)."""
    from agent.safety import SafetyConfig
    from bridge.delay import DelayConfig
    from swarm.bench.solvers import family_solver

    if name == "trajopt":
        from swarm.run.inproc import run_plan
        from swarm.run.shared import SHARED
        from swarm.run.spec import OneShot

        d = DelayConfig(0.4, 2, 0.0, 0)
        cfg = OneShot(scenario=replace(SHARED.scenario, n_agents=6), admm=replace(SHARED.admm, d_max=2, solver=family_solver("trajopt", backend)), delay=d)
        s = run_plan(cfg).summary
        return {"config": "circle swap N=6 da P_delay=0.4 d_max=2 seed=0, 30 iterations", "success": s["success"], "cost": s["cost"],
                "min_separation": s["min_separation"], "collisions": s["collisions"]}
    if name == "mpc":
        from swarm.run.inproc import run_mpc
        from swarm.run.spec import RecedingHorizon

        cfg = RecedingHorizon(scenario="circle", n_agents=4, method="da", delay=DelayConfig(0.2, 2, 0.0, 0), backend="kinematic", solver=family_solver("mpc", backend), safety=SafetyConfig())
        s = run_mpc(cfg).summary
        return {"config": "MPC circle N=4 da P_delay=0.2 d_max=2 seed=0, kinematic", "success": s["success"], "cost": s["cost"],
                "makespan_s": s["makespan_s"], "min_separation": s["min_separation"], "collisions": s["collisions"]}
    raise ValueError(name)
