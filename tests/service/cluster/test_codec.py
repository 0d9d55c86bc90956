"""service.cluster.codec: sessions survive a round trip bit for bit; nothing else is built."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from service.cluster import codec
from service.geometry import Box, Circle, Polygon, Segment
from service.mpc.problem import FootprintCircle
from service.sessions import Session, SessionConfig


def _config(**kw: object) -> SessionConfig:
    base: dict[str, object] = {
        "model_id": "mdl_000000000001", "model": object(), "bounds": (0.0, 0.0, 4.0, 3.0),
        "goal": (3.5, 1.5), "obstacles": (Circle((2.0, 1.5), 0.4), Box((1.0, 1.0), (0.2, 0.3),
                                                                         0.1),
                                          Polygon(((0.0, 0.0), (1.0, 0.0), (0.5, 1.0))),
                                          Segment((0.0, 2.0), (1.0, 2.0))),
        "footprint": (FootprintCircle((0.1, 0.0), 0.3),), "horizon": 6, "cbf_gamma": 0.3,
        "path": ((0.0, 0.0), (1.0, 1.0 / 3.0))}
    return SessionConfig(**{**base, **kw})  # type: ignore[arg-type]


def _extra(cls: type, fields: dict[str, object]) -> dict[str, object]:
    return {"model": f"loaded {fields['model_id']}"} if cls is SessionConfig else {}


def test_config_round_trip_is_exact_and_the_model_is_reloaded() -> None:
    cfg = _config()
    doc = json.loads(codec.dumps(cfg))
    assert "model" not in doc and doc["model_id"] == "mdl_000000000001"
    back = codec.loads(codec.dumps(cfg), _extra)
    assert back.model == "loaded mdl_000000000001"
    assert dataclasses.replace(back, model=cfg.model) == cfg  # every other field equal
    assert back.path[1][1] == 1.0 / 3.0 and isinstance(back.obstacles[2], Polygon)


def test_session_round_trip_keeps_arrays_bitwise() -> None:
    rng = np.random.default_rng(0)
    s = Session("ses_0123456789ab", _config(), created=1.5, last_access=2.5,
                waypoints=rng.normal(size=(7, 2)), length=3.25, arc=rng.normal(size=7),
                progress=3, warm_start=rng.normal(size=(6, 3)),
                last_command=np.array([0.1, np.nan, -np.inf]), steps=9, goal_reached=True)
    back = codec.loads(codec.dumps(s), lambda cls, f: {"config": s.config}
                       if cls is Session else {})
    assert back.config is s.config and back.lock is not s.lock  # transient: supplied, fresh
    for name in ("waypoints", "arc", "warm_start"):
        a, b = getattr(s, name), getattr(back, name)
        assert b.dtype == a.dtype and b.shape == a.shape and a.tobytes() == b.tobytes()
    assert np.array_equal(back.last_command, s.last_command, equal_nan=True)
    assert (back.progress, back.steps, back.goal_reached, back.length) == (3, 9, True, 3.25)


def test_a_new_field_travels_without_a_change_to_the_codec() -> None:
    @dataclasses.dataclass
    class Later(Session):  # what #13 or a later issue may add
        profile: tuple[float, float] = (0.0, 0.0)

    Later.__module__, Later.__qualname__ = "service.sessions", "Later"  # as if defined there
    import service.sessions as mod

    mod.Later = Later  # type: ignore[attr-defined]
    try:
        s = Later("ses_0123456789ab", _config(), created=0.0, last_access=0.0,
                  profile=(0.45, 0.3))
        back = codec.loads(codec.dumps(s), lambda cls, f: {"config": s.config}
                           if cls is Later else {})
        assert isinstance(back, Later) and back.profile == (0.45, 0.3)
    finally:
        del mod.Later  # type: ignore[attr-defined]


def test_only_koopnav_dataclasses_are_constructed() -> None:
    for doc in ({"__type__": "subprocess:Popen", "args": ["true"]},
                {"__type__": "service.sessions:run_mpc"},
                {"__type__": "service.nowhere:X"}):
        with pytest.raises(codec.CodecError):
            codec.decode(doc)
    with pytest.raises(codec.CodecError):
        codec.encode({1: "non-string key"})
    with pytest.raises(codec.CodecError):
        codec.encode(object())
    with pytest.raises(codec.CodecError):
        codec.loads(b"{not json")
