"""The description of a visualisation channel, shared by the scene builder that makes the channels,
the reader that finds them in a recording and the viewer that serves them."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["VizChannel"]


@dataclass(frozen=True)
class VizChannel:
    """A visualisation channel: its topic, message encoding and schema."""

    topic: str
    encoding: str  # "protobuf" | "json"
    schema_name: str
    schema_encoding: str  # "protobuf" | "jsonschema"
    schema_data: bytes
