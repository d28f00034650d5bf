"""The live view's server with a real WebSocket client: it advertises its channels, sends each
message as a binary frame (opcode 1, subscription id, log time, payload), and gives a client that
subscribes late the whole scene; its options are checked before it starts."""

from __future__ import annotations

import json
import socket
import struct

import pytest
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.sync.client import connect

from swarm.core.errors import ConfigError
from swarm.recorder.scene import RESIDUALS_CHANNEL, SCENE_CHANNEL, SCENE_TOPIC, VizMessage
from swarm.recorder.viewer import SUBPROTOCOL, VizServer, check_serve


def _scene(ids: list[str], t: int) -> VizMessage:
    c = SCENE_CHANNEL
    return VizMessage(c.topic, c.encoding, c.schema_name, c.schema_encoding, c.schema_data, SceneUpdate(entities=[SceneEntity(id=i, frame_id=f"f{t}") for i in ids]).SerializeToString(), t)


def _frame(ws) -> tuple[int, int, SceneUpdate]:
    """The next message-data frame: (subscription id, log time, decoded scene update)."""
    while True:
        m = ws.recv(timeout=10)
        if isinstance(m, bytes) and m[0] == 0x01:
            sid, t = struct.unpack_from("<IQ", m, 1)
            return sid, t, SceneUpdate.FromString(m[13:])


def test_a_late_subscriber_gets_the_whole_scene_then_the_changes():
    srv = VizServer("127.0.0.1", 0, channels=(SCENE_CHANNEL, RESIDUALS_CHANNEL))
    try:
        srv.log(_scene(["goals", "robot/0", "robot/1"], 10))
        srv.log(_scene(["robot/1"], 20))  # only what changed
        # the foxglove.websocket.v1 name alone is refused by this server; clients offer both
        with connect(f"ws://127.0.0.1:{srv.port}", subprotocols=["foxglove.websocket.v1", SUBPROTOCOL]) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            ops = [json.loads(ws.recv(timeout=10)) for _ in range(2)]
            assert [o["op"] for o in ops] == ["serverInfo", "advertise"]
            chans = {c["topic"]: c for c in ops[1]["channels"]}
            assert set(chans) == {SCENE_TOPIC, RESIDUALS_CHANNEL.topic}
            assert chans[SCENE_TOPIC]["encoding"] == "protobuf" and chans[SCENE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 5, "channelId": chans[SCENE_TOPIC]["id"]}]}))
            assert srv.first_subscription.wait(10)
            srv.tick()
            sid, t, upd = _frame(ws)
            assert sid == 5 and t == 20
            got = {e.id: e.frame_id for e in upd.entities}
            assert got == {"goals": "f10", "robot/0": "f10", "robot/1": "f20"}  # every entity, each at its newest
            srv.log(_scene(["robot/0"], 30))
            sid, t, upd = _frame(ws)
            assert t == 30 and [e.id for e in upd.entities] == ["robot/0"]
        assert srv.clients_gone.wait(10)  # the client closed: its subscription ended
    finally:
        srv.stop()
        srv.stop()  # idempotent


def test_port_and_host_are_checked_before_starting():
    for bad in (0, 65536, -1):
        with pytest.raises(ConfigError, match="1..65535"):
            check_serve("127.0.0.1", bad)
    with pytest.raises(ConfigError, match="--foxglove-host='no.such.host.invalid'"):
        check_serve("no.such.host.invalid", 8765)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=f"{port} is in use"):
            check_serve("127.0.0.1", port)
        with pytest.raises(RuntimeError):  # what the server itself would say, later and less clearly
            VizServer("127.0.0.1", port)
