"""A fake Unitree Go2 on CycloneDDS, for the Go2 driver's tests.

It speaks the robot's topics with the types of Unitree's own Python SDK (unitree_sdk2py's IDL,
written out here so the SDK itself is not needed): it publishes `rt/sportmodestate` at 50 Hz and
`rt/utlidar/range_info` at 10 Hz, answers requests on `rt/api/sport/request` and
`rt/api/videohub/request` (GetImageSample with the JPEG file it is given), integrates the last Move into its
pose, and holds a Move for 1 s as the robot does. Every entity uses CycloneDDS's default QoS, and
requests are taken as they arrive, from a data-available listener, as the SDK's channels do (the
default reader keeps only the last sample).

It prints one JSON line per event on stdout: `{"ready": ...}` once its entities exist, then
`{"t": ..., "api_id": ..., "id": ..., "parameter": ..., "noreply": ...}` for each request it
receives (`t`: seconds since the fake started, monotonic), and reads commands on stdin, one per
line: `silent` (stop publishing state and range), `speak` (publish again), `quit`.

Run: python fake_go2_cyclonedds.py --domain 0 --jpeg FILE
"""

import argparse
import collections
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field

from cyclonedds.core import Listener
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
from cyclonedds.internal import InvalidSample
from cyclonedds.idl import types
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


# unitree_api::msg::dds_ (request and response headers).
@dataclass
@final
class RequestIdentity_(IdlStruct, typename="unitree_api.msg.dds_.RequestIdentity_"):
    id: types.int64
    api_id: types.int64


@dataclass
@final
class RequestLease_(IdlStruct, typename="unitree_api.msg.dds_.RequestLease_"):
    id: types.int64


@dataclass
@final
class RequestPolicy_(IdlStruct, typename="unitree_api.msg.dds_.RequestPolicy_"):
    priority: types.int32
    noreply: bool


@dataclass
@final
class RequestHeader_(IdlStruct, typename="unitree_api.msg.dds_.RequestHeader_"):
    identity: RequestIdentity_
    lease: RequestLease_
    policy: RequestPolicy_


@dataclass
@final
class Request_(IdlStruct, typename="unitree_api.msg.dds_.Request_"):
    header: RequestHeader_
    parameter: str
    binary: types.sequence[types.uint8]


@dataclass
@final
class ResponseStatus_(IdlStruct, typename="unitree_api.msg.dds_.ResponseStatus_"):
    code: types.int32


@dataclass
@final
class ResponseHeader_(IdlStruct, typename="unitree_api.msg.dds_.ResponseHeader_"):
    identity: RequestIdentity_
    status: ResponseStatus_


@dataclass
@final
class Response_(IdlStruct, typename="unitree_api.msg.dds_.Response_"):
    header: ResponseHeader_
    data: str
    binary: types.sequence[types.uint8]


# unitree_go::msg::dds_::SportModeState_ and its parts.
@dataclass
@final
class TimeSpec_(IdlStruct, typename="unitree_go.msg.dds_.TimeSpec_"):
    sec: types.int32
    nanosec: types.uint32


@dataclass
@final
class IMUState_(IdlStruct, typename="unitree_go.msg.dds_.IMUState_"):
    quaternion: types.array[types.float32, 4]
    gyroscope: types.array[types.float32, 3]
    accelerometer: types.array[types.float32, 3]
    rpy: types.array[types.float32, 3]
    temperature: types.uint8


@dataclass
@final
class PathPoint_(IdlStruct, typename="unitree_go.msg.dds_.PathPoint_"):
    t_from_start: types.float32
    x: types.float32
    y: types.float32
    yaw: types.float32
    vx: types.float32
    vy: types.float32
    vyaw: types.float32


@dataclass
@final
class SportModeState_(IdlStruct, typename="unitree_go.msg.dds_.SportModeState_"):
    stamp: TimeSpec_
    error_code: types.uint32
    imu_state: IMUState_
    mode: types.uint8
    progress: types.float32
    gait_type: types.uint8
    foot_raise_height: types.float32
    position: types.array[types.float32, 3]
    body_height: types.float32
    velocity: types.array[types.float32, 3]
    yaw_speed: types.float32
    range_obstacle: types.array[types.float32, 4]
    foot_force: types.array[types.int16, 4]
    foot_position_body: types.array[types.float32, 12]
    foot_speed_body: types.array[types.float32, 12]
    path_point: types.array[PathPoint_, 10]


# geometry_msgs / std_msgs as Unitree's SDK carries them.
@dataclass
@final
class Time_(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: types.int32
    nanosec: types.uint32


@dataclass
@final
class Header_(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    stamp: Time_
    frame_id: str


@dataclass
@final
class Point_(IdlStruct, typename="geometry_msgs.msg.dds_.Point_"):
    x: types.float64
    y: types.float64
    z: types.float64


@dataclass
@final
class PointStamped_(IdlStruct, typename="geometry_msgs.msg.dds_.PointStamped_"):
    header: Header_
    point: Point_


MOVE, STOP_MOVE = 1008, 1003


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--jpeg", required=True, help="the JPEG file GetImageSample answers with")
    ap.add_argument("--state-hz", type=float, default=50.0)
    args = ap.parse_args()
    with open(args.jpeg, "rb") as f:
        image = f.read()

    dp = DomainParticipant(args.domain)
    t_sport_req = Topic(dp, "rt/api/sport/request", Request_)
    t_video_req = Topic(dp, "rt/api/videohub/request", Request_)
    t_sport_resp = Topic(dp, "rt/api/sport/response", Response_)
    t_video_resp = Topic(dp, "rt/api/videohub/response", Response_)
    t_state = Topic(dp, "rt/sportmodestate", SportModeState_)
    t_range = Topic(dp, "rt/utlidar/range_info", PointStamped_)
    arrived = collections.deque()  # (request, from videohub), appended by the listeners

    def taker(video):
        def on_data_available(reader):
            for r in reader.take(N=64):
                if not isinstance(r, InvalidSample):  # a writer going away: no request
                    arrived.append((r, video))
        return Listener(on_data_available=on_data_available)

    readers = (DataReader(dp, t_sport_req, listener=taker(False)), DataReader(dp, t_video_req, listener=taker(True)))
    sport_resp, video_resp = DataWriter(dp, t_sport_resp), DataWriter(dp, t_video_resp)
    state_w, range_w = DataWriter(dp, t_state), DataWriter(dp, t_range)

    t0 = time.monotonic()
    out_lock = threading.Lock()

    def emit(obj):
        with out_lock:
            sys.stdout.write(json.dumps(obj) + "\n")
            sys.stdout.flush()

    control = {"silent": False, "quit": False}

    def read_commands():
        for line in sys.stdin:
            cmd = line.strip()
            if cmd == "silent":
                control["silent"] = True
            elif cmd == "speak":
                control["silent"] = False
            elif cmd == "quit":
                break
        control["quit"] = True

    threading.Thread(target=read_commands, daemon=True).start()
    emit({"ready": True, "domain": args.domain})

    x = y = yaw = 0.0
    vel = [0.0, 0.0, 0.0]
    last_move = last = time.monotonic()
    period = 1.0 / args.state_hz
    tick = 0
    next_tick = time.monotonic()
    while not control["quit"]:
        while arrived:
            r, video = arrived.popleft()
            writer = video_resp if video else sport_resp
            h = r.header
            emit({
                "t": time.monotonic() - t0,
                "api_id": h.identity.api_id,
                "id": h.identity.id,
                "parameter": r.parameter,
                "noreply": h.policy.noreply,
                "video": video,
            })
            if not video and h.identity.api_id == MOVE:
                p = json.loads(r.parameter)
                vel = [p["x"], p["y"], p["z"]]
                last_move = time.monotonic()
            if not video and h.identity.api_id == STOP_MOVE:
                vel = [0.0, 0.0, 0.0]
            if h.policy.noreply:
                continue
            writer.write(Response_(
                header=ResponseHeader_(identity=h.identity, status=ResponseStatus_(code=0)),
                data="{}",
                binary=list(image) if video else [],
            ))
        now = time.monotonic()
        if now - last_move > 1.0:
            vel = [0.0, 0.0, 0.0]
        dt, last = now - last, now
        x += (vel[0] * math.cos(yaw) - vel[1] * math.sin(yaw)) * dt
        y += (vel[0] * math.sin(yaw) + vel[1] * math.cos(yaw)) * dt
        yaw += vel[2] * dt
        if not control["silent"]:
            sec, frac = divmod(time.time(), 1.0)
            state_w.write(SportModeState_(
                stamp=TimeSpec_(sec=int(sec), nanosec=int(frac * 1e9)),
                error_code=0,
                imu_state=IMUState_(quaternion=[1.0, 0.0, 0.0, 0.0], gyroscope=[0.0] * 3,
                                    accelerometer=[0.0, 0.0, 9.81], rpy=[0.0, 0.0, yaw], temperature=40),
                mode=3 if any(vel) else 1,
                progress=0.0,
                gait_type=1,
                foot_raise_height=0.09,
                position=[x, y, 0.3],
                body_height=0.3,
                velocity=[vel[0], vel[1], 0.0],
                yaw_speed=vel[2],
                range_obstacle=[3.0] * 4,
                foot_force=[20, 20, 20, 20],
                foot_position_body=[0.0] * 12,
                foot_speed_body=[0.0] * 12,
                path_point=[PathPoint_(0.0, x, y, yaw, 0.0, 0.0, 0.0) for _ in range(10)],
            ))
            if tick % max(1, round(args.state_hz / 10)) == 0:
                range_w.write(PointStamped_(
                    header=Header_(stamp=Time_(sec=int(sec), nanosec=int(frac * 1e9)), frame_id="utlidar"),
                    point=Point_(x=3.0, y=2.0, z=2.0),
                ))
        tick += 1
        next_tick += period
        time.sleep(max(0.0, next_tick - time.monotonic()))
    del readers, dp


if __name__ == "__main__":
    main()
