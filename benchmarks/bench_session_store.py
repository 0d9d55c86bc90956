"""What keeping sessions in Redis costs one step, in process (no HTTP), against memory.

    nice -n 10 python benchmarks/bench_session_store.py --out bench-results/session_store.json

One ``se2_koopman`` session (fitted here on synthetic logs) stepped ``--steps`` times (after 20
untimed) by the in-memory ``SessionManager`` and by ``RedisSessions`` on a real redis-server
started here on 127.0.0.1, alternately twice; CPU (``time.process_time``) and wall time per
step, and the codec's share (encode + decode of the session, timed alone).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from service.cluster import codec  # noqa: E402
from service.cluster.redis_conn import connect  # noqa: E402
from service.cluster.sessions import RedisSessions  # noqa: E402
from service.koopman.fitting import run_fit  # noqa: E402
from service.koopman.spec import DatasetSpec, ModelSpec  # noqa: E402
from service.sessions import SessionConfig, SessionManager  # noqa: E402
from tests.helpers import redis_server, synthetic_trajectory  # noqa: E402


def _time(mgr: SessionManager, cfg: SessionConfig, state: np.ndarray, steps: int
          ) -> dict[str, float]:
    s = mgr.create(cfg, (1.0, 1.0))
    for _ in range(20):
        mgr.step(s.id, state)
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(steps):
        mgr.step(s.id, state)
    return {"cpu_ms": (time.process_time() - c0) / steps * 1e3,
            "wall_ms": (time.perf_counter() - w0) / steps * 1e3}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=300, help="timed steps per round (<= 5000)")
    args = ap.parse_args(argv)
    steps = min(max(args.steps, 10), 5000)
    trajs = [synthetic_trajectory(s, duration=60.0) for s in (1, 2)]
    model = run_fit(trajs, ModelSpec(kind="se2_koopman"), DatasetSpec()).model
    cfg = SessionConfig(model_id="mdl_000000000001", model=model, bounds=(0, 0, 10, 10),
                        goal=(9, 9))
    state = np.array([1.0, 1.0, 0.0, 0.2, 0.0, 0.0, 0.3])
    out: dict[str, Any] = {"steps": steps, "rounds": {"memory": [], "redis": []}}
    with tempfile.TemporaryDirectory() as tmp, redis_server(Path(tmp)) as url:
        memory = SessionManager(10, 60.0)
        redis = RedisSessions(connect(url), lambda _: model, 10, 60.0)
        for _ in range(2):
            out["rounds"]["memory"].append(_time(memory, cfg, state, steps))
            out["rounds"]["redis"].append(_time(redis, cfg, state, steps))
        s = redis.create(cfg, (1.0, 1.0))
        redis.step(s.id, state)
        session = redis.get(s.id)
        raw = codec.dumps(session)
        c0 = time.process_time()
        for _ in range(1000):
            codec.loads(codec.dumps(session), lambda cls, f: {"config": cfg}
                        if cls.__name__ == "Session" else {})
        out["codec_ms"] = (time.process_time() - c0)  # per 1000 round trips = ms each
        out["state_bytes"] = len(raw)
    for name, rounds in out["rounds"].items():
        print(name, " ".join(f"cpu {r['cpu_ms']:.2f} ms wall {r['wall_ms']:.2f} ms"
                             for r in rounds))
    print(f"codec encode+decode {out['codec_ms']:.3f} ms, state {out['state_bytes']} bytes")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
