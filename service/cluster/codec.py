"""Dataclass objects <-> JSON, generically: what a session is made of, without listing it.

:func:`encode` walks an object: a dataclass becomes ``{"__type__": "module:QualName", <its
fields>}`` (every field except those marked transient, ``service.sessions.TRANSIENT``), a numpy
array ``{"__nd__": dtype, "shape": [...], "data": [...]}``, a tuple ``{"__tuple__": [...]}``;
lists, str-keyed dicts, numbers, strings, booleans and None stay themselves. Floats are written
with ``repr`` precision (Python's json), NaN and infinities included, so a session read back is
bit-identical: a replica continues another's warm start exactly.

:func:`decode` rebuilds it. Only dataclasses defined in koopnav's own ``service`` package are
ever constructed (a Redis writer cannot make a replica import or call anything else), and the
transient fields are supplied by the caller (``extra``: the session's lock, its loaded model).
A new field of a session (or of its config, or of an obstacle) travels without a change here.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

__all__ = ["CodecError", "decode", "dumps", "encode", "loads"]

#: the packages whose dataclasses :func:`decode` may construct
TRUSTED_PREFIX = "service."
_TAGS = ("__type__", "__nd__", "__tuple__")


class CodecError(ValueError):
    """An object that cannot be encoded, or a document that does not decode."""


def _transient(f: dataclasses.Field[Any]) -> bool:
    return bool(f.metadata.get("transient"))


def encode(obj: Any) -> Any:
    """``obj`` as JSON-able data (see the module doc); CodecError for anything else."""
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise CodecError(f"cannot encode an array of dtype {obj.dtype}")
        return {"__nd__": obj.dtype.str, "shape": list(obj.shape), "data": obj.ravel().tolist()}
    if isinstance(obj, np.generic):
        return encode(obj.item())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        cls = type(obj)
        out: dict[str, Any] = {"__type__": f"{cls.__module__}:{cls.__qualname__}"}
        for f in dataclasses.fields(obj):
            if not _transient(f):
                out[f.name] = encode(getattr(obj, f.name))
        return out
    if isinstance(obj, tuple):
        return {"__tuple__": [encode(v) for v in obj]}
    if isinstance(obj, list):
        return [encode(v) for v in obj]
    if isinstance(obj, Mapping):
        if not all(isinstance(k, str) and k not in _TAGS for k in obj):
            raise CodecError("only dicts with string keys (not tags) can be encoded")
        return {k: encode(v) for k, v in obj.items()}
    raise CodecError(f"cannot encode a {type(obj).__name__}")


def _resolve(name: str) -> type[Any]:
    module, _, qualname = name.partition(":")
    if not module.startswith(TRUSTED_PREFIX) or not qualname:
        raise CodecError(f"refusing to construct {name!r}: not a koopnav service dataclass")
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise CodecError(f"unknown type {name!r}") from exc
    if not (isinstance(obj, type) and dataclasses.is_dataclass(obj)):
        raise CodecError(f"refusing to construct {name!r}: not a dataclass")
    return obj


def decode(data: Any, extra: Callable[[type[Any], dict[str, Any]], dict[str, Any]] | None = None
           ) -> Any:
    """Rebuild what :func:`encode` wrote. ``extra(cls, fields)`` returns the transient fields
    of a ``cls`` being built from ``fields`` (say, ``{"model": cache.get(fields["model_id"])}``);
    transient fields it does not give take their defaults."""
    if isinstance(data, list):
        return [decode(v, extra) for v in data]
    if not isinstance(data, dict):
        return data
    if "__nd__" in data:
        try:
            return np.asarray(data["data"], dtype=np.dtype(data["__nd__"])).reshape(data["shape"])
        except (TypeError, ValueError) as exc:
            raise CodecError(f"undecodable array: {exc}") from None
    if "__tuple__" in data:
        return tuple(decode(v, extra) for v in data["__tuple__"])
    if "__type__" in data:
        cls = _resolve(str(data["__type__"]))
        names = {f.name for f in dataclasses.fields(cls) if not _transient(f)}
        fields = {k: decode(v, extra) for k, v in data.items() if k in names}
        if extra is not None:
            fields.update(extra(cls, fields))
        try:
            return cls(**fields)
        except TypeError as exc:
            raise CodecError(f"cannot rebuild {cls.__qualname__}: {exc}") from None
    return {k: decode(v, extra) for k, v in data.items()}


def dumps(obj: Any) -> bytes:
    """:func:`encode` as compact JSON bytes."""
    return json.dumps(encode(obj), separators=(",", ":")).encode()


def loads(raw: bytes | str, extra: Callable[[type[Any], dict[str, Any]], dict[str, Any]]
          | None = None) -> Any:
    """:func:`decode` of JSON bytes."""
    try:
        data = json.loads(raw)
    except ValueError as exc:
        raise CodecError(f"not JSON: {exc}") from None
    return decode(data, extra)
