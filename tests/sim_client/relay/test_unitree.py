""":class:`~sim_client.relay.unitree.UnitreeLoco`'s blocking call, against an in-process
responder on our own types (loopback, a random DDS domain): a read-only query whose first ask
is lost is asked again; a command is sent once and times out with the hint."""

from __future__ import annotations

import json
import random
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

pytest.importorskip("cyclonedds")

from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader

from sim_client.relay.base import RelayError
from sim_client.relay.unitree import (
    API_GET_FSM_ID,
    API_SET_FSM_ID,
    REASK_S,
    DdsDomain,
    Request_,
    Response_,
    ResponseHeader_,
    ResponseStatus_,
    UnitreeLoco,
    dds_config,
    request_topic,
    response_topic,
)


@contextmanager
def responder(domain: DdsDomain, ignore_first: int) -> Iterator[list[Request_]]:
    """Answers GetFsmId with 500 and anything else with ``{}``, except the first
    ``ignore_first`` requests (read, never answered: what a request lost in discovery looks
    like to the caller). Yields the requests received."""
    reqs = DataReader(domain.participant, domain.topic(request_topic("sport"), Request_))
    resp = DataWriter(domain.participant, domain.topic(response_topic("sport"), Response_))
    seen: list[Request_] = []
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            for r in reqs.take(8):
                if not isinstance(r, Request_):
                    continue
                seen.append(r)
                if len(seen) <= ignore_first:
                    continue
                data = json.dumps({"data": 500}) if r.header.identity.api_id == API_GET_FSM_ID \
                    else ""
                resp.write(Response_(header=ResponseHeader_(identity=r.header.identity,
                                                            status=ResponseStatus_(code=0)),
                                     data=data))
            stop.wait(0.005)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield seen
    finally:
        stop.set()
        t.join(2)


@pytest.fixture
def domain() -> DdsDomain:
    return DdsDomain(random.randint(1, 200), dds_config("lo", ["127.0.0.1"]))


def test_a_lost_read_only_query_is_asked_again(domain: DdsDomain) -> None:
    loco = UnitreeLoco(domain)
    try:
        with responder(domain, ignore_first=2) as seen:
            assert loco.call(API_GET_FSM_ID, timeout=10 * REASK_S) == {"data": 500}
            assert len(seen) == 3 and {r.header.identity.api_id for r in seen} == {7001}
            assert len({r.header.identity.id for r in seen}) == 3  # a new id per ask
            assert not loco._pending and not loco._answers  # nothing left behind
    finally:
        loco.close()


def test_a_command_is_sent_once(domain: DdsDomain) -> None:
    loco = UnitreeLoco(domain)
    try:
        with responder(domain, ignore_first=1) as seen:
            with pytest.raises(RelayError, match=r"no answer from the 'sport' service to api "
                                                 r"7101.*--service-name loco"):
                loco.call(API_SET_FSM_ID, {"data": 500}, timeout=3 * REASK_S)
            assert [r.header.identity.api_id for r in seen] == [API_SET_FSM_ID]
            assert not loco._pending
            # the next call is answered (the responder ignored only the first request)
            assert loco.call(API_GET_FSM_ID, timeout=10 * REASK_S) == {"data": 500}
    finally:
        loco.close()
