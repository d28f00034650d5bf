"""What each --record mode keeps, and the recorder's account of it (kinds kept, messages left out)."""

from __future__ import annotations

import pytest

from swarm.core.errors import ConfigError
from swarm.core.keys import (
    cmd_key,
    control_key,
    decision_key,
    in_key,
    metrics_key,
    out_key,
    roster_key,
    sim_state_key,
    state_key,
)
from swarm.recorder.modes import Contents, check_record_mode, keeps

RUN = "m"


def test_viz_keeps_what_the_verdict_needs_and_nothing_of_the_traffic():
    kept = [control_key(RUN), metrics_key(RUN, 0), metrics_key(RUN, "sim"), decision_key(RUN, 0, 1, "lg"), roster_key(RUN, 2)]
    left = [out_key(RUN, 0, 1, "lg"), in_key(RUN, 1, 0, "gl"), cmd_key(RUN, 0), state_key(RUN, 0), sim_state_key(RUN), "not/a/swarm/key"]
    assert all(keeps("viz", k) for k in kept)
    assert not any(keeps("viz", k) for k in left)
    assert all(keeps("all", k) for k in kept + left)
    assert not any(keeps("none", k) for k in kept + left)


def test_a_bad_mode_names_the_value_and_the_allowed_ones():
    assert check_record_mode("--record", "viz") == "viz"
    with pytest.raises(ConfigError, match=r"--record='raw' is invalid: allowed one of all, viz, none"):
        check_record_mode("--record", "raw")


def test_contents_round_trip_through_the_metadata_strings():
    c = Contents()
    for k in ("metrics", "metrics", "final"):
        c.kept(k)
    c.left_out(out_key(RUN, 0, 1, "lg"))
    md = c.metadata()
    assert all(isinstance(v, str) for rec in md.values() for v in rec.values())  # MCAP metadata: strings only
    assert Contents.parse(md["kinds"], "kinds") == {"metrics": 2, "final": 1}
    assert Contents.parse(md["not_kept"], "counts") == {out_key(RUN, 0, 1, "lg"): 1}
    assert Contents.parse({"kinds": "not json"}, "kinds") is None and Contents.parse({}, "kinds") is None
