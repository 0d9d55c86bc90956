"""``koopnav-sim fit``: upload logs to the service, fit one model, print its id."""

from __future__ import annotations

import argparse
import sys

from sim_client.cli.args import add_command, add_no_progress, add_server, json_object
from sim_client.client import ServiceClient, find_logs


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    f = add_command(sub, "fit", "upload logs to the service, fit a model, print its id")
    add_server(f)
    f.add_argument("--logs", required=True, help="directory of .csv/.npz logs")
    f.add_argument("--spec", default="{}", help="fit body as inline JSON or @FILE (FitBody "
                   "without logs, e.g. '{\"model\": {\"kind\": \"se2_koopman\"}}')")
    f.add_argument("--timeout", type=float, default=3600.0, help="max seconds to wait")
    add_no_progress(f)
    f.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Upload every log in --logs, start one fit, wait, print the model id."""
    spec = json_object(args.spec)
    files = find_logs(args.logs)
    with ServiceClient(args.server) as client:
        ids = client.upload_logs(files, progress=not args.no_progress)
        body = {**spec, "logs": [*spec.get("logs", []), *ids]}
        job_id = client.start_fit(body)
        job = client.wait(job_id, timeout=args.timeout, progress=not args.no_progress)
        model_id = job["model_id"]
        m = client.model(model_id).get("metrics") or {}
    roll = m.get("rollout_rmse_pos") or [None]
    summary = {k: m.get(k) for k in ("rmse_phys", "rmse_pos", "rmse_vel")}
    print(f"{model_id}: " + " ".join(f"{k}={v:.4f}" for k, v in summary.items() if v is not None)
          + (f" rollout_rmse_pos[{len(roll)}]={roll[-1]:.4f}" if roll[-1] is not None else "")
          + f" ({len(ids)} logs, job {job_id})", file=sys.stderr)
    print(model_id)
    return 0
