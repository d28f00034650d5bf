"""`swarm replay --summary` equals the live summary.json for the ways an MPC run ends by itself:
done (every robot home), collision (the sim's judge, safety filter off), and the filter's own
row set (on, same run: no collision). The time-limit ending is covered by test_replay_mpc.py.
Small kinematic runs of FC-Opt (one iteration per step), started together."""

from __future__ import annotations

import pytest

from tests.integration.util import recomputed_summary, up_side_by_side

COMMON = ["--method", "fc", "--backend", "kinematic", "--seed", "0", "-q", "--solve-by", "off"]
RUNS = {
    "done": ["--agents", "2", "--period-ms", "60"],  # two cars swap across the circle: about 6 s of sim time
    # FC-Opt's 8-car swap collides at 2.5 s when every agent has its neighbours' plans of the step
    # (as in-process); a period the three runs side by side can keep: late agents plan with older
    # plans, and then the swap can end otherwise (it once did: done, min separation 0.598)
    "collision": ["--agents", "8", "--safety", "off", "--period-ms", "400"],
    "saved": ["--agents", "8", "--time-limit", "4", "--period-ms", "60"],  # the same with the filter (default on)
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    outs = up_side_by_side(tmp_path_factory.mktemp("endings"), {f"end-{name}": [*args, *COMMON] for name, args in RUNS.items()}, 240)
    return {name: outs[f"end-{name}"] for name in RUNS}


@pytest.mark.parametrize("name, end", [("done", "done"), ("collision", "collision"), ("saved", "time limit")])
def test_replay_summary_equals_live_for_each_ending(runs, name, end, capsys):
    live, again = recomputed_summary(runs[name], capsys)
    assert live["end"] == again["end"] == end
    if end == "done":
        assert live["success"] and live["reached"] == 2
    if end == "collision":
        assert live["late_commands"] == 0 and live["timings"]["late_iterations"] == 0, "the run fell behind its period"
        assert live["collisions"] > 0 and not live["success"] and live["safety"]["filtered"] == 0
    if name == "saved":
        # (a robot the filter holds at the 4 s limit mid-swap counts as deadlocked: not asserted)
        assert live["collisions"] == 0 and live["safety"]["interventions"] > 0


def test_an_interrupted_run_keeps_the_world_so_far_and_replay_agrees(tmp_path, capsys):
    """Ctrl-C (SIGINT to swarm up) mid-run: exit 130; the sim's last word is the world so far (end:
    stopped), the summary says why the run ended, and replay --summary computes the same."""
    import signal
    import threading

    import zenoh

    from swarm.core.keys import sim_state_key
    from swarm.core.transport import client_config
    from swarm.core.wire import decode
    from tests.integration.util import finish, start_up, wait_for

    run = "end-interrupted"
    p, ep, out = start_up(tmp_path, run, "--agents", "3", "--time-limit", "120", "--period-ms", "60", *COMMON)
    seen = threading.Event()

    def on(sample) -> None:
        if decode(sample.payload.to_bytes(), run=run, key=str(sample.key_expr)).payload["step"] >= 8:
            seen.set()

    def session():  # once swarm up's router listens
        box: list = []

        def opened() -> bool:
            try:
                box.append(zenoh.open(client_config(ep)))
            except Exception:  # noqa: BLE001 - not listening yet
                return False
            return True

        wait_for(opened, 30, "the router to listen")
        return box[0]

    try:
        with session() as s:
            sub = s.declare_subscriber(sim_state_key(run), on)
            wait_for(seen.is_set, 120, "the run to reach step 8")
            # at once, mid-run: closing this session first takes time in which a quiet machine's
            # lock-step run (a step as long as its slowest agent) gets far past step 8
            p.p.send_signal(signal.SIGINT)
            sub.undeclare()
        rc = finish(p, 60)
    finally:
        p.kill_tree()
    assert rc == 130, p.text
    live, again = recomputed_summary(tmp_path / run, capsys)
    assert live["end"] == "stopped" and live["steps"] >= 8 and live["success"] is False
    assert live["failure"].startswith("interrupted") and again["failure"] == live["failure"]
