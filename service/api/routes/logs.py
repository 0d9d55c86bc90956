"""Trajectory logs: upload (CSV, NPZ or a ROS 2 bag), list, get, delete.

The upload is dispatched on the file's content: a ROS 2 bag file (MCAP or sqlite3 storage,
recognised by its magic bytes) goes to :func:`service.bags.parse_bag` with the topic mapping of
the form fields, anything else to the CSV/NPZ parser; both end in the same validation and the
same stored log.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Form, Response, UploadFile, status

from service.api import convert
from service.api.deps import JobsDep, ParseSlotsDep, SettingsDep, StoreDep, bag_limits
from service.api.routing import JSONRoute, parse_json
from service.api.schemas import ErrorBody, LogList, LogPublic
from service.bags import BagTopics, bag_storage, parse_bag
from service.errors import InvalidInput
from service.logs import ingest_logs, store_log
from service.robot import profile_from_dict

router = APIRouter(prefix="/v1/logs", tags=["logs"], route_class=JSONRoute)

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody},
    413: {"model": ErrorBody},
    422: {"model": ErrorBody, "description": "bad log; the message names the column or row"},
}


@router.post("", status_code=status.HTTP_201_CREATED, response_model=LogPublic, responses=_ERRORS)
def upload_log(
    file: Annotated[UploadFile, File(
        description="CSV with a header row, NPZ of columns, or a ROS 2 bag file (.mcap or "
        ".db3: nav_msgs/Odometry + geometry_msgs/Twist(Stamped) topics)")],
    store: StoreDep,
    settings: SettingsDep,
    slots: ParseSlotsDep,
    odom_topic: Annotated[str | None, Form(
        max_length=256, description="bags: the nav_msgs/msg/Odometry topic (pose + body "
        "velocity); default: the bag's only one")] = None,
    cmd_topic: Annotated[str | None, Form(
        max_length=256, description="bags: the geometry_msgs/msg/Twist or TwistStamped command "
        "topic; default: the bag's only one")] = None,
    phase_topic: Annotated[str | None, Form(
        max_length=256, description="bags: a std_msgs/msg/Float32 or Float64 gait-phase topic "
        "in [0, 1); default: the only such topic whose name contains 'phase', else none")] = None,
    rate_hz: Annotated[float | None, Form(
        gt=0, le=10_000, description="bags: resampling rate (Hz); default: the odometry's "
        "median rate")] = None,
    robot: Annotated[str | None, Form(
        max_length=65_536, description='the robot the log was recorded on, as JSON: '
        '{"name": "g1"} (the default: the built-in Unitree G1 profile) or {"name", '
        '"footprint": [{"offset": [dx, dy], "radius": r}, ...], "u_min": [vx, vy, wz], '
        '"u_max": [...]}; a model fitted on the log inherits it')] = None,
) -> LogPublic:
    """Upload one log (``curl -F file=@log.csv``, or ``-F file=@run.mcap -F odom_topic=/odom``
    for a bag); it is validated fully before it is stored."""
    # Sync route: FastAPI runs it in a thread, so parsing a large CSV never blocks the loop.
    given = [n for n, v in (("odom_topic", odom_topic), ("cmd_topic", cmd_topic),
                            ("phase_topic", phase_topic), ("rate_hz", rate_hz)) if v is not None]
    profile = None if robot is None else profile_from_dict(parse_json(robot, "robot"), "robot")
    stored_robot = None if profile is None else profile.stored()
    with slots.slot():
        data = file.file.read()
        if bag_storage(data) is not None:
            topics = BagTopics(odom=odom_topic, cmd=cmd_topic, phase=phase_topic,
                               rate_hz=rate_hz)
            traj = parse_bag(data, topics, bag_limits(settings))
            meta = store_log(store, traj, file.filename, stored_robot)
            return convert.public(LogPublic, convert.with_robot(meta), "log")
        if given:
            raise InvalidInput(f"{given[0]} applies to ROS 2 bag files only (.mcap / .db3); "
                               "this file is not one", field=given[0])
        [meta] = ingest_logs(store, [(data, file.filename)],
                             max_samples=settings.max_samples_per_log, robot=stored_robot)
    return convert.public(LogPublic, convert.with_robot(meta), "log")


@router.get("", response_model=LogList)
def list_logs(store: StoreDep) -> LogList:
    """All stored logs, oldest first; logs failing their checksum are listed under ``corrupt``."""
    listing = convert.listing_with_robot(store.list_logs())
    return LogList.model_validate(convert.public_listing(LogPublic, listing))


@router.get("/{log_id}", response_model=LogPublic, responses=_ERRORS)
def get_log(log_id: str, store: StoreDep) -> LogPublic:
    return convert.public(LogPublic, convert.with_robot(store.get_log_meta(log_id)), "log")


@router.delete("/{log_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses={**_ERRORS, 409: {"model": ErrorBody,
                                           "description": "a queued or running job uses it"}})
def delete_log(log_id: str, jobs: JobsDep) -> Response:
    """Delete a log; 409 while a queued or running job still needs it."""
    jobs.delete_log(log_id)  # check and delete under the lock job creation takes
    return Response(status_code=status.HTTP_204_NO_CONTENT)
