"""The replica-kill episode (docs/scaling.md): the simulated G1 walks corridor_70 through a
real HAProxy in front of two cluster replicas, and the replica serving it is SIGKILLed 2 s into
the episode. Its session lives in Redis, so the other replica carries on: the robot reaches
its goal, collision-free, having noticed at most one slow answer.

Marked ``sim`` (skipped without the G1 assets); the model is the data-free ``integrator``,
fitted by a queue worker through the balancer.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim_client.client import ServiceClient
from sim_client.nav import scenarios as S
from sim_client.nav.loop import Command, NavConfig, run_episode, summarize
from sim_client.nav.sim_robot import SimRobot
from tests.helpers import Cluster, cluster
from tests.sim_client.helpers import integrator_model


@pytest.fixture
def two_replicas(tmp_path: Path) -> Iterator[Cluster]:
    with cluster(tmp_path / "cluster", replicas=2, workers=1) as c:
        yield c


@pytest.mark.sim
def test_episode_survives_killing_its_replica(assets_dir: Path, two_replicas: Cluster,
                                             tmp_path: Path) -> None:
    c = two_replicas
    model_id = integrator_model(c.url, tmp_path)
    sc = S.load("corridor_70")
    start, goal = sc.sample(0)
    robot = SimRobot(sc, start, 0, assets_dir)
    (victim, _), _ = c.replicas
    at_kill: dict[str, object] = {}

    class KillingSink:
        """Applies commands; 2 s in, SIGKILLs replica r1 (which has been serving steps:
        round robin alternates them) and notes what the balancer had sent where."""

        def apply(self, command: Command, duration_s: float) -> None:
            robot.apply(command, duration_s)
            if not at_kill and robot.read().t >= 2.0:
                at_kill.update(t=robot.read().t, served=c.served())
                victim.kill()
                victim.wait(10)

    # deadline 1 s, not 0.25 s: an answer slowed by a loaded CI machine is not what this test
    # is about; the kill costs milliseconds (a refused connection, redispatched by HAProxy)
    cfg = NavConfig(model_id=model_id, deadline_s=1.0)
    with ServiceClient(c.url) as client:
        ep = run_episode(sc, cfg, client, robot, KillingSink(), goal)
    summary = summarize(sc, ep, robot.rows)
    after = c.served()
    record = {"summary": summary, "incidents": ep.incidents, "killed_at": at_kill["t"],
              "served_before_kill": at_kill["served"], "served_at_end": after}
    if os.environ.get("KOOPNAV_EPISODE_OUT"):  # the closing note's evidence
        Path(os.environ["KOOPNAV_EPISODE_OUT"]).write_text(json.dumps(record, indent=2))
    before = at_kill["served"]
    assert isinstance(before, dict) and before["r1"] >= 5 and before["r2"] >= 5, before
    assert after["r2"] - before["r2"] >= 20  # the rest of the episode: the survivor
    assert summary["success"] and summary["collision_free_success"], record
    assert summary["contacts"] == 0 and not summary["fell"], record
    assert summary["outcome"] == "goal_reached"
    # at most one slow answer from the kill; an MPC 'relaxed' stand (the margin touched on a
    # loaded machine's late step) is the safety layer working, not a lost session
    transport = [i for i in ep.incidents if i["kind"] != "status"]
    assert len(transport) <= 1, ep.incidents
    assert not any("404" in i["message"] for i in ep.incidents)  # the session was never lost
