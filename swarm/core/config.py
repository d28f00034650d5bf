"""Config helpers: dataclass configs to JSON-able dicts and back, validated on construction."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, is_dataclass

import numpy as np

from swarm.core.errors import ConfigError

__all__ = ["from_dict", "to_jsonable"]


def to_jsonable(obj):
    if is_dataclass(obj):
        return {k: to_jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    return obj


def _nested(cls) -> dict:
    """Fields of dataclass `cls` whose default is itself a dataclass: name -> that class."""
    out = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        )
        if dataclasses.is_dataclass(default):
            out[f.name] = type(default)
    return out


def from_dict(cls, d: dict, name: str):
    """`cls` from a map of its fields, nested dataclasses (fields whose default is one) included."""
    if not isinstance(d, dict):
        raise ConfigError(name, d, "a map")
    fields = set(cls.__dataclass_fields__)
    unknown = set(d) - fields
    if unknown:
        raise ConfigError(name, sorted(unknown), f"fields of {cls.__name__}: {sorted(fields)}")
    kw = dict(d)
    for k, sub in _nested(cls).items():
        if k in kw:
            kw[k] = from_dict(sub, kw[k], f"{name}.{k}")
    try:
        return cls(**kw)
    except TypeError as e:
        raise ConfigError(name, d, f"a valid {cls.__name__} ({e})") from None
