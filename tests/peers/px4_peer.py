#!/usr/bin/env python3
"""A PX4 stand-in on UDP loopback, written with pymavlink (an implementation independent of ours).

It listens like PX4's onboard MAVLink instance, learns gazepilot's address from its first packet,
then plays PX4: HEARTBEAT with PX4 custom modes (1 Hz, and at once on a mode or arming change),
ODOMETRY and LOCAL_POSITION_NED at the rates asked for with MAV_CMD_SET_MESSAGE_INTERVAL, and
COMMAND_ACK for every COMMAND_LONG. OFFBOARD is accepted only while setpoints are streaming, as
PX4 does; AUTO.LOITER and AUTO.LAND are accepted at any time. In OFFBOARD, no setpoint for
COM_OF_LOSS_T (1 s) is an offboard loss: it is recorded and the vehicle switches to AUTO.LOITER,
as PX4's COM_OBL_RC_ACT does without RC. It decodes everything gazepilot sends and writes a JSON
report.

With --signing-key it signs everything it sends (MAVLink 2 signing, pymavlink's own
implementation) and drops what is not signed with that key, as PX4 with MAV_SIGN_CFG does. With
--forge-from/--forge-until it also plays an attacker on the same link: every 50 ms it sends a
HEARTBEAT claiming that the pilot took the vehicle back (POSCTL), once unsigned, once signed with
another key and once as a replay of its own first, genuinely signed heartbeat, and counts each.

Usage: px4_peer.py --report PATH [--duration S] [--leave-offboard-at S] [--signing-key HEX]
                   [--forge-from S --forge-until S]
Prints "READY <port>" once bound, then "DONE" after writing the report.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink picks its dialect module

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_AUTO_SUB_MODES = {3: "LOITER", 6: "LAND"}
PX4_AUTO_LOITER = 3
OFFBOARD_LOSS_TIMEOUT_S = 1.0  # PX4's COM_OF_LOSS_T default
# PX4 accepts OFFBOARD only with a recent setpoint stream; we ask for this many in the last second.
SETPOINTS_NEEDED_FOR_OFFBOARD = 5
# Where the vehicle "is": fixed values the Rust test checks it parsed.
POSITION_NED = (1.5, -2.0, -3.25)
VELOCITY_NED = (0.25, 0.5, -0.125)
YAW_RAD = 0.5
FORGE_PERIOD_S = 0.05
FORGED_KEY = bytes(range(32))


@dataclass
class Px4State:
    armed: bool = False
    main_mode: int = PX4_MAIN_MODE_POSCTL
    sub_mode: int = 0
    offboard_since: float | None = None
    offboard_left_at: float | None = None
    intervals_us: dict[int, float] = field(default_factory=dict)
    next_send: dict[int, float] = field(default_factory=dict)


def custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (sub_mode << 24) | (main_mode << 16)


def mode_name(state: Px4State) -> str:
    names = {3: "POSCTL", 4: "AUTO", 6: "OFFBOARD"}
    name = names.get(state.main_mode, str(state.main_mode))
    if state.main_mode == PX4_MAIN_MODE_AUTO:
        name += "." + PX4_AUTO_SUB_MODES.get(state.sub_mode, str(state.sub_mode))
    return name


def base_mode(state: Px4State) -> int:
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if state.armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return int(flags)


def yaw_quaternion(yaw: float) -> list[float]:
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


class Peer:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=1, source_component=1, dialect="common"
        )
        self.mav = self.conn.mav
        self.state = Px4State()
        self.start = time.monotonic()
        self.setpoints: list[dict[str, Any]] = []
        self.heartbeats: list[dict[str, Any]] = []
        self.commands: list[dict[str, Any]] = []
        self.other: dict[str, int] = {}
        self.offboard_losses: list[float] = []
        self.next_heartbeat = 0.0
        self.first_heartbeat: bytes | None = None
        self.forged = {"unsigned": 0, "bad_signature": 0, "replayed": 0}
        self.next_forgery = args.forge_from if args.forge_from is not None else math.inf
        if args.signing_key is not None:
            self.conn.setup_signing(bytes.fromhex(args.signing_key), sign_outgoing=True)

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    def now(self) -> float:
        return time.monotonic() - self.start

    def have_peer(self) -> bool:
        # pymavlink's udpin keeps every address it heard from; it replies to all of them.
        return bool(self.conn.clients)

    def heartbeat(self, main_mode: int, sub_mode: int) -> Any:
        return self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            base_mode(self.state),
            custom_mode(main_mode, sub_mode),
            mavlink.MAV_STATE_ACTIVE,
        )

    def send_heartbeat(self) -> None:
        message = self.heartbeat(self.state.main_mode, self.state.sub_mode)
        self.mav.send(message)
        if self.first_heartbeat is None:
            self.first_heartbeat = bytes(message.get_msgbuf())
        self.next_heartbeat = self.now() + 1.0

    def forge(self, now: float) -> None:
        """An attacker's "the pilot switched to POSCTL": unsigned, wrongly signed, replayed."""
        if now < self.next_forgery or now >= self.args.forge_until:
            return
        self.next_forgery = now + FORGE_PERIOD_S
        signing = self.mav.signing
        key, sign = signing.secret_key, signing.sign_outgoing
        signing.sign_outgoing = False
        self.mav.send(self.heartbeat(PX4_MAIN_MODE_POSCTL, 0))
        self.forged["unsigned"] += 1
        signing.secret_key, signing.sign_outgoing = FORGED_KEY, True
        self.mav.send(self.heartbeat(PX4_MAIN_MODE_POSCTL, 0))
        self.forged["bad_signature"] += 1
        signing.secret_key, signing.sign_outgoing = key, sign
        if self.first_heartbeat is not None:
            self.conn.write(self.first_heartbeat)
            self.forged["replayed"] += 1

    def send_telemetry(self, now: float) -> None:
        boot_ms = int(now * 1000)
        for msg_id, interval_us in self.state.intervals_us.items():
            if interval_us <= 0 or now < self.state.next_send.get(msg_id, 0.0):
                continue
            self.state.next_send[msg_id] = now + interval_us / 1e6
            if msg_id == mavlink.MAVLINK_MSG_ID_ODOMETRY:
                self.mav.odometry_send(
                    int(now * 1e6),
                    mavlink.MAV_FRAME_LOCAL_NED,
                    # Twist in the local frame keeps the expected values independent of yaw.
                    mavlink.MAV_FRAME_LOCAL_NED,
                    *POSITION_NED,
                    yaw_quaternion(YAW_RAD),
                    *VELOCITY_NED,
                    0.0,
                    0.0,
                    0.0,
                    [math.nan] * 21,
                    [math.nan] * 21,
                )
            elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self.mav.local_position_ned_send(boot_ms, *POSITION_NED, *VELOCITY_NED)
            elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                self.mav.attitude_quaternion_send(boot_ms, *yaw_quaternion(YAW_RAD), 0.0, 0.0, 0.0)
            elif msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                landed = (
                    mavlink.MAV_LANDED_STATE_IN_AIR
                    if self.state.armed
                    else mavlink.MAV_LANDED_STATE_ON_GROUND
                )
                self.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def recent_setpoints(self, now: float) -> int:
        return sum(1 for s in self.setpoints if now - s["t"] <= 1.0)

    def handle_command(self, msg: Any, now: float) -> None:
        result = mavlink.MAV_RESULT_UNSUPPORTED
        changed = False
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(msg.param1)
            self.state.intervals_us[msg_id] = float(msg.param2)
            result = mavlink.MAV_RESULT_ACCEPTED
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            custom = int(msg.param1) == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            wants_offboard = custom and int(msg.param2) == PX4_MAIN_MODE_OFFBOARD
            wants_auto = (
                custom
                and int(msg.param2) == PX4_MAIN_MODE_AUTO
                and int(msg.param3) in PX4_AUTO_SUB_MODES
            )
            if wants_auto:
                result = mavlink.MAV_RESULT_ACCEPTED
                changed = self.set_mode(PX4_MAIN_MODE_AUTO, int(msg.param3))
            elif not wants_offboard:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            elif self.recent_setpoints(now) < SETPOINTS_NEEDED_FOR_OFFBOARD:
                result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            else:
                result = mavlink.MAV_RESULT_ACCEPTED
                changed = self.set_mode(PX4_MAIN_MODE_OFFBOARD, 0)
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = msg.param1 == 1.0
            result = mavlink.MAV_RESULT_ACCEPTED
            if arm != self.state.armed:
                self.state.armed = arm
                changed = True
        self.commands.append(
            {
                "t": now,
                "command": int(msg.command),
                "params": [msg.param1, msg.param2, msg.param3, msg.param4],
                "confirmation": int(msg.confirmation),
                "target": [int(msg.target_system), int(msg.target_component)],
                "result": int(result),
            }
        )
        self.mav.command_ack_send(msg.command, result)
        if changed:
            self.mark_offboard(now)
            self.send_heartbeat()

    def set_mode(self, main_mode: int, sub_mode: int) -> bool:
        changed = (main_mode, sub_mode) != (self.state.main_mode, self.state.sub_mode)
        self.state.main_mode, self.state.sub_mode = main_mode, sub_mode
        return changed

    def check_offboard_loss(self, now: float) -> None:
        if self.state.main_mode != PX4_MAIN_MODE_OFFBOARD:
            return
        last = self.setpoints[-1]["t"] if self.setpoints else 0.0
        if now - last > OFFBOARD_LOSS_TIMEOUT_S:
            self.offboard_losses.append(now)
            self.set_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER)
            self.send_heartbeat()

    def mark_offboard(self, now: float) -> None:
        engaged = self.state.armed and self.state.main_mode == PX4_MAIN_MODE_OFFBOARD
        if engaged and self.state.offboard_since is None:
            self.state.offboard_since = now

    def handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append(
                {
                    "t": now,
                    "frame": int(msg.coordinate_frame),
                    "type_mask": int(msg.type_mask),
                    "target": [int(msg.target_system), int(msg.target_component)],
                    "velocity": [msg.vx, msg.vy, msg.vz],
                    "yaw_rate": msg.yaw_rate,
                    "px4_offboard": self.state.main_mode == PX4_MAIN_MODE_OFFBOARD,
                    "px4_armed": self.state.armed,
                }
            )
        elif kind == "HEARTBEAT":
            self.heartbeats.append(
                {
                    "t": now,
                    "type": int(msg.type),
                    "autopilot": int(msg.autopilot),
                    "system": int(msg.get_srcSystem()),
                    "component": int(msg.get_srcComponent()),
                }
            )
        elif kind == "COMMAND_LONG":
            self.handle_command(msg, now)
        elif kind != "BAD_DATA":
            self.other[kind] = self.other.get(kind, 0) + 1

    def leave_offboard(self, now: float) -> None:
        """The pilot flips the mode switch back to POSCTL."""
        self.set_mode(PX4_MAIN_MODE_POSCTL, 0)
        self.state.offboard_left_at = now
        self.send_heartbeat()

    def run(self) -> None:
        print(f"READY {self.port}", flush=True)
        left = False
        while (now := self.now()) < self.args.duration:
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            now = self.now()
            if msg is not None:
                self.handle(msg, now)
            if not self.have_peer():
                continue
            if now >= self.next_heartbeat:
                self.send_heartbeat()
            if (
                not left
                and self.args.leave_offboard_at is not None
                and now >= self.args.leave_offboard_at
            ):
                left = True
                self.leave_offboard(now)
            self.check_offboard_loss(now)
            self.send_telemetry(now)
            self.forge(now)

    def report(self) -> dict[str, Any]:
        times = [s["t"] for s in self.setpoints]
        gaps = [b - a for a, b in itertools.pairwise(times)]
        span = times[-1] - times[0] if len(times) > 1 else 0.0
        return {
            "duration_s": self.args.duration,
            "setpoint_count": len(self.setpoints),
            "setpoint_rate_hz": (len(times) - 1) / span if span > 0 else 0.0,
            "max_setpoint_gap_ms": max(gaps) * 1000.0 if gaps else None,
            "frames": sorted({s["frame"] for s in self.setpoints}),
            "type_masks": sorted({s["type_mask"] for s in self.setpoints}),
            "setpoint_targets": sorted({tuple(s["target"]) for s in self.setpoints}),
            "heartbeat_count": len(self.heartbeats),
            "heartbeat_types": sorted({h["type"] for h in self.heartbeats}),
            "heartbeat_autopilots": sorted({h["autopilot"] for h in self.heartbeats}),
            "heartbeat_sources": sorted({(h["system"], h["component"]) for h in self.heartbeats}),
            "commands": self.commands,
            "message_intervals_us": {str(k): v for k, v in self.state.intervals_us.items()},
            "offboard_since_s": self.state.offboard_since,
            "offboard_left_at_s": self.state.offboard_left_at,
            "offboard_losses_s": self.offboard_losses,
            "final_mode": mode_name(self.state),
            "other_messages": self.other,
            "setpoints": self.setpoints,
            "forged": self.forged,
            "signatures": {
                "signed": self.mav.signing.sig_count,
                "good": self.mav.signing.goodsig_count,
                "bad": self.mav.signing.badsig_count,
            },
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", required=True, help="where to write the JSON report")
    parser.add_argument("--duration", type=float, default=2.5, help="seconds to run")
    parser.add_argument(
        "--leave-offboard-at", type=float, default=None, help="switch to POSCTL at this second"
    )
    parser.add_argument(
        "--signing-key", default=None, help="MAVLink 2 signing key, 64 hex digits; off if absent"
    )
    parser.add_argument("--forge-from", type=float, default=None, help="start forging at S")
    parser.add_argument("--forge-until", type=float, default=math.inf, help="stop forging at S")
    args = parser.parse_args()
    peer = Peer(args)
    peer.run()
    with open(args.report, "w", encoding="utf-8") as out:
        json.dump(peer.report(), out, indent=1)
    print("DONE", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
