"""`swarm up --secure`: the router admits only the run's credentials, each process may use only its
own keys (ACL), TLS works with the run's CA, and the secured run computes what the engine does.

Two small trajopt runs on loopback (3 agents, K=12, 3 iterations), each waiting for a third agent
so the attacks happen against a live router before the run starts; a joiner then completes it.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
from collections import Counter

import numpy as np
import pytest
import zenoh

from swarm.cli import main as cli_main
from swarm.core.seal import RunKey
from swarm.core.secure import generate, load_credentials, needs_tls, role_keys
from swarm.core.transport import client_config
from swarm.core.wire import Stamper, decode
from swarm.recorder import iter_recording
from swarm.recorder.reader import ARRIVAL
from swarm.run.inproc import run_plan
from swarm.run.spec import RunSpec
from tests.integration.util import Proc, start_up, wait_for

ARGS = ["--agents", "2", "--wait-for", "3", "--iterations", "3", "--horizon", "12", "--period-ms", "400", "--wait-timeout", "60"]


def _up(tmp_path, run: str, *extra: str) -> tuple[Proc, str, str]:
    return start_up(tmp_path, run, "--secure", *ARGS, *extra)


def _wait_router(p: Proc, out: str, role: str = "agent-2") -> str:
    """Wait until the router listens (the supervisor spawned its agents) and return a credentials path."""
    p.wait_line("pids:", 60)
    path = os.path.join(out, "secure", f"{role}.json")
    assert os.path.exists(path), os.listdir(os.path.join(out, "secure"))
    return path


def _refused(conf: zenoh.Config) -> str:
    with pytest.raises(zenoh.ZError) as e:
        zenoh.open(conf).close()
    return str(e.value)


def _raw_client(ep: str, user: str | None, password: str | None, ca_pem: str | None = None) -> zenoh.Config:
    """A client config built by hand, so a test can leave out what swarm's own checks insist on."""
    conf = client_config(ep.replace("tls/", "tcp/"))
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if ca_pem is not None:
        import base64

        conf.insert_json5("transport/link/tls/root_ca_certificate_base64", json.dumps(base64.b64encode(ca_pem.encode()).decode()))
    return conf


def _recording(out: str, run: str):
    env, live = [], []
    for m in iter_recording(os.path.join(out, "run.mcap")):
        if m.fmt in ("envelope", ARRIVAL):  # an arrival: a delivery that repeats a recorded out message
            env.append((m.topic, m.data))
        elif m.fmt == "liveliness":
            live.append(m.topic)
    return env, live


def _engine_equal(out: str) -> dict:
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    c = s["config"]
    plan = RunSpec.from_dict({"one_shot": {k: c[k] for k in ("scenario", "admm", "delay", "iterations", "goal_tol")}}).schedule
    ref = run_plan(plan)
    tr = np.load(os.path.join(out, "trajectories.npz"))
    np.testing.assert_allclose(tr["x"], ref.x, atol=1e-6, rtol=0)
    return s


def test_generated_credentials_are_private_and_the_acl_is_per_role(tmp_path):
    ep = "tcp/127.0.0.1:7447"
    sec = generate("r1", tmp_path / "secure", ep, ep, range(3), tls=True)
    assert stat.S_IMODE(os.stat(sec.folder).st_mode) == 0o700
    files = sorted(os.listdir(sec.folder))
    assert files == sorted(["agent-0.json", "agent-1.json", "agent-2.json", "proxy.json", "recorder.json", "sim.json", "router-users.txt",
                            "router-acl.json", "router-cert.pem", "router-key.pem", "ca.pem"])
    for f in files:
        assert stat.S_IMODE(os.stat(sec.folder / f).st_mode) == 0o600, f
    creds = {r: load_credentials(sec.credentials(r)) for r in sec.roles}
    assert len({c.password for c in creds.values()}) == len(creds)  # one password per role
    users = dict(line.split(":", 1) for line in (sec.folder / "router-users.txt").read_text().split())
    assert users == {c.user: c.password for c in creds.values()}
    assert sec.listen == "tls/127.0.0.1:7447" and creds["agent-1"].connect == sec.listen and creds["agent-1"].agent_id == 1
    # the router certificate is signed by the CA in every credentials file and names 127.0.0.1
    from cryptography import x509

    ca = x509.load_pem_x509_certificate(creds["proxy"].ca_pem.encode())
    cert = x509.load_pem_x509_certificate(sec.cert.read_bytes())
    cert.verify_directly_issued_by(ca)
    assert "127.0.0.1" in [str(a) for a in cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value.get_values_for_type(x509.IPAddress)]
    assert "PRIVATE KEY" not in creds["proxy"].ca_pem and not (sec.folder / "ca-key.pem").exists()  # the CA key is never written
    # agent 1 may put on exactly its own keys; nobody may put on control (that is the router's own session)
    acl = sec.acl
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    puts = {r["id"].split(":")[0]: r["key_exprs"] for r in acl["rules"] if r["flows"] == ["ingress"] and r["messages"] == ["put"]}
    assert puts["agent-1"] == ["swarm/r1/out/1/**", "swarm/r1/cmd/1", "swarm/r1/metrics/1"]
    assert "recorder" not in puts and not any("control" in k for ks in puts.values() for k in ks)
    assert role_keys("r1", "agent-1").sub == ("swarm/r1/in/1/**", "swarm/r1/control", "swarm/r1/sim/state")
    # TLS is forced beyond loopback; a 0.0.0.0 router's certificate also names this host
    assert [needs_tls(e) for e in ("tcp/127.0.0.1:1", "tcp/localhost:1", "tcp/[::1]:1", "tcp/0.0.0.0:1", "tcp/10.1.2.3:1", "tcp/robot-host:1")] == [False, False, False, True, True, True]
    wide = generate("r1", tmp_path / "wide", "tcp/0.0.0.0:7447", ep, range(2), tls=True)
    sans = x509.load_pem_x509_certificate(wide.cert.read_bytes()).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert socket.gethostname() in sans.get_values_for_type(x509.DNSName) and wide.listen == "tls/0.0.0.0:7447" and wide.connect == "tls/127.0.0.1:7447"
    # the router accepts the generated block (zenoh parses it: message names, flows, subjects)
    conf = zenoh.Config()
    sec.apply_router(conf)


def test_bad_credentials_are_refused_in_one_line(tmp_path, capsys):
    ep = "tcp/127.0.0.1:7447"
    sec = generate("r2", tmp_path / "secure", ep, ep, range(2), tls=False)
    (tmp_path / "junk.json").write_text("not json")
    cases = [
        (["--credentials", str(tmp_path / "missing.json")], "does not exist"),
        (["--credentials", str(tmp_path)], "cannot be read"),
        (["--credentials", str(tmp_path / "junk.json")], "not JSON"),
        (["--credentials", str(sec.credentials("proxy"))], "an agent's credentials"),
        (["--credentials", str(sec.credentials("agent-1")), "--id", "0"], "--id=0 is invalid: allowed 1, the id of the credentials"),
        (["--credentials", str(sec.credentials("agent-1")), "--run", "other"], "credentials of run 'other'"),
        (["--credentials", str(sec.credentials("agent-1")), "--connect", "tls/127.0.0.1:7447"], "holds no CA"),
        (["--connect", "tls/127.0.0.1:7447"], "with --credentials"),
    ]
    for extra, fragment in cases:
        args = ["agent", "--run", "r2", *extra] if "--run" not in extra else ["agent", *extra]
        assert cli_main(args) == 2, extra
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and fragment in err and "allowed" in err, (extra, err)
    assert cli_main(["up", "--tls", "--iterations", "2", "--agents", "2"]) == 2
    assert "TLS only with --secure" in capsys.readouterr().err


def test_secure_run_refuses_strangers_and_blocks_spoofing(tmp_path):
    run = "sec"
    p, ep, out = _up(tmp_path, run)
    observed: Counter = Counter()
    eaves: Counter = Counter()
    sessions = []
    try:
        joiner_creds = _wait_router(p, out)
        good = load_credentials(joiner_creds)
        # --- strangers: no credentials, a wrong password, an unknown user: the router closes the link
        why = {
            "no credentials": _refused(client_config(ep)),
            "wrong password": _refused(_raw_client(ep, good.user, good.password + "x")),
            "unknown user": _refused(_raw_client(ep, "agent-9", good.password)),
        }
        assert all("Unable to connect" in w for w in why.values()), why
        nocred = Proc(["-m", "swarm.cli", "agent", "--connect", ep, "--run", run])
        # --- an observer with the recorder's rights sees everything the ACL lets through
        seen = threading.Event()
        obs = zenoh.open(client_config(ep, load_credentials(os.path.join(out, "secure", "recorder.json")), run))
        sessions.append(obs)

        def on_obs(s):
            k = str(s.key_expr)
            observed[k] += 1
            if k == f"swarm/{run}/cmd/1":
                seen.set()

        sessions.append(obs.declare_subscriber(f"swarm/{run}/**", on_obs))
        live: list[str] = []
        sessions.append(obs.liveliness().declare_subscriber(f"swarm/{run}/roster/**", lambda s: live.append(str(s.key_expr)), history=True))
        # --- agent 1's credentials, used as agent 0, as the supervisor, as the proxy
        a1 = load_credentials(os.path.join(out, "secure", "agent-1.json"))
        att, spy = zenoh.open(client_config(ep, a1, run)), zenoh.open(client_config(ep, a1, run))  # a session sees its own puts locally: spy apart
        sessions += [att, spy]
        for key in (f"swarm/{run}/in/0/**", f"swarm/{run}/out/**", f"swarm/{run}/control"):
            sessions.append(spy.declare_subscriber(key, lambda s, k=key: eaves.__setitem__(k, eaves[k] + 1)))
        as0, as_up = Stamper(run, 0), Stamper(run, "up")
        spoofs = {
            f"swarm/{run}/metrics/0": as0.make("status", "up", -1, {"state": "error", "detail": "spoofed by agent 1"}),  # would abort the run
            f"swarm/{run}/control": as_up.make("control", "all", -1, {"cmd": "stop", "reason": "spoofed by agent 1"}),  # would stop it
            f"swarm/{run}/cmd/0": as0.make("cmd", "sim", 0, {"u": np.zeros(2), "t": 0.0}),
            f"swarm/{run}/out/0/1/lg": b"spoofed copy",
            f"swarm/{run}/in/0/1/gl": b"spoofed delivery",
            f"swarm/{run}/decision/0/1/lg": b"spoofed decision",
        }
        seal = RunKey.from_hex(a1.run_key)  # agent 1's credentials hold the run's key: its puts open; the ACL is what must stop them
        for key, data in spoofs.items():
            att.put(key, data, attachment=seal.tag(key, data))
        sessions.append(att.liveliness().declare_token(f"swarm/{run}/roster/7"))  # would break the roster (ids 0..n-1)
        # the positive control, last: one session's puts reach a subscriber in order, so once this
        # one is in, every earlier put that the router let through would be in too
        att.put(f"swarm/{run}/cmd/1", b"agent 1 on its own key", attachment=seal.tag(f"swarm/{run}/cmd/1", b"agent 1 on its own key"))
        wait_for(seen.is_set, 15, "agent 1's put on its own key at the observer")
        assert {k: observed[k] for k in spoofs} == {k: 0 for k in spoofs}
        assert nocred.wait(30) == 3 and "a secure run (swarm up --secure) admits only clients with --credentials" in nocred.text, nocred.text
        # --- the joiner with its own credentials completes the run
        joiner = Proc(["-m", "swarm.cli", "agent", "--connect", ep, "--run", run, "--credentials", joiner_creds])
        rc = p.wait(90)
        assert joiner.wait(30) == rc, joiner.text  # a joined agent exits with the run's verdict
    finally:
        for s in reversed(sessions):
            try:
                s.undeclare() if hasattr(s, "undeclare") else s.close()
            except Exception:
                pass
        p.kill_tree()
    assert rc in (0, 1), p.text  # 1: the 3-iteration plan itself fails; the run completed
    s = _engine_equal(out)  # the secured run computes exactly what the engine does
    d = s["config"]["deploy"]
    assert d["secure"]["tls"] is False and d["secure"]["auth"] == "usrpwd" and d["listen"] == ep
    env, live_rec = _recording(out, run)
    topics = Counter(t for t, _ in env)
    # nothing the attacker sent on another's key was recorded; its own key was
    assert topics[f"swarm/{run}/cmd/1"] == 1 and topics[f"swarm/{run}/cmd/0"] == 0
    assert not any(d in set(spoofs.values()) for _, d in env)
    ctl = [decode(d, run=run, key=t) for t, d in env if t == f"swarm/{run}/control"]
    assert ctl and not any(e.payload.get("reason") == "spoofed by agent 1" for e in ctl)
    statuses = [decode(d, run=run, key=t).payload for t, d in env if t == f"swarm/{run}/metrics/0"]
    assert not any(st.get("detail") == "spoofed by agent 1" for st in statuses)
    assert f"swarm/{run}/roster/7" not in live_rec + live
    # the attacker's subscriptions outside its rights got nothing, though the traffic was there
    assert topics[f"swarm/{run}/in/0/1/gl"] > 0 and sum(n for t, n in topics.items() if "/out/" in t) > 0
    assert eaves[f"swarm/{run}/in/0/**"] == 0 and eaves[f"swarm/{run}/out/**"] == 0
    assert eaves[f"swarm/{run}/control"] > 0  # its own subscription works


def test_tls_run_on_loopback(tmp_path):
    run = "tls"
    p, ep, out = _up(tmp_path, run, "--tls")
    tls_ep = ep.replace("tcp/", "tls/")
    try:
        joiner_creds = _wait_router(p, out)
        good = load_credentials(joiner_creds)
        assert good.connect == tls_ep and good.ca_pem is not None
        other = generate("elsewhere", tmp_path / "other", tls_ep, tls_ep, range(1), tls=True)
        why = {
            "no CA": _refused(_raw_client(tls_ep, good.user, good.password)),
            "another run's CA": _refused(_raw_client(tls_ep, good.user, good.password, load_credentials(other.credentials("agent-0")).ca_pem)),
            "plain tcp to the TLS port": _refused(_raw_client(ep, good.user, good.password)),
            "the CA but a wrong password": _refused(_raw_client(tls_ep, good.user, "wrong", good.ca_pem)),
        }
        assert all("Unable to connect" in w for w in why.values()), why
        # the right CA and password: admitted (the session can declare what agent 2 may)
        with zenoh.open(client_config(tls_ep, good, run)) as s:
            assert s.info.routers_zid()  # connected to the router
        joiner = Proc(["-m", "swarm.cli", "agent", "--connect", tls_ep, "--run", run, "--credentials", joiner_creds])
        rc = p.wait(90)
        assert joiner.wait(30) == rc, joiner.text  # a joined agent exits with the run's verdict
    finally:
        p.kill_tree()
    assert rc in (0, 1), p.text
    s = _engine_equal(out)
    d = s["config"]["deploy"]
    assert d["secure"]["tls"] is True and d["listen"] == tls_ep


def test_secure_mpc_run_completes(tmp_path):
    """The sim's rules too: it subscribes to every cmd/<i> and the roster, publishes sim/state."""
    run = "secmpc"
    p, _, out = start_up(tmp_path, run, "--secure", "--agents", "3", "--backend", "kinematic", "--time-limit", "0.75", "--admm-iters", "2", "--period-ms", "60", "-q")
    try:
        rc = p.wait(90)
    finally:
        p.kill_tree()
    assert rc in (0, 1), p.text  # 1: 10 steps do not reach the goals; the run completed
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    assert s["steps"] == 10 and s["end"] == "time limit" and s["deploy"]["secure"]["roles"][:3] == ["proxy", "recorder", "sim"]
    assert s["messages"]["recorded"] == s["messages"]["sent"] > 0 and s["messages"]["rejected"] == 0
    assert s["fallbacks"] < s["steps"] * 3  # the sim saw the agents on the roster and got their commands
    env, _ = _recording(out, run)
    topics = Counter(t for t, _ in env)
    assert topics[f"swarm/{run}/sim/state"] >= s["steps"]
    assert all(topics[f"swarm/{run}/cmd/{i}"] >= s["steps"] - 1 for i in range(3)), topics
