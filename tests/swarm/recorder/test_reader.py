"""A delivery on an `in` key reads back as the same Arrival whether the recorder kept it as an
arrival header (the usual case) or in full (it saw the delivery before its `out` message)."""

from __future__ import annotations

import msgpack

from swarm.recorder.reader import ARRIVAL, Arrival, RecordedMessage, arrival, delivery_ref, mirror_out_topic

RUN = "rd"
IN = f"swarm/{RUN}/in/1/0/gl"  # agent 0's gl message to agent 1


def _envelope(it: int = 4, seq: int = 9) -> bytes:
    return msgpack.packb({"v": 1, "run": RUN, "src": 0, "dst": 1, "it": it, "seq": seq, "sent": 123, "kind": "gl", "payload": {}})


def test_a_delivery_in_full_reads_as_its_arrival_header():
    data = _envelope()
    ref = delivery_ref(mirror_out_topic(IN), data)
    header = RecordedMessage(IN, 50, 50, msgpack.packb({"it": 4, "seq": 9, "sent": 123, "ref": ref}), ARRIVAL)
    full = RecordedMessage(IN, 50, 50, data, "envelope")
    want = Arrival(0, 1, "gl", 4, 9, 123, 50, ref)
    assert arrival(header) == want
    assert arrival(full) == want


def test_no_arrival_from_other_records_or_garbage():
    assert arrival(RecordedMessage(f"swarm/{RUN}/out/0/1/gl", 1, 1, _envelope(), "envelope")) is None
    assert arrival(RecordedMessage(IN, 1, 1, b"\xc1garbage", "envelope")) is None
    assert arrival(RecordedMessage(IN, 1, 1, msgpack.packb({"it": "x"}), "envelope")) is None
    assert arrival(RecordedMessage(IN, 1, 1, _envelope(), "liveliness")) is None
