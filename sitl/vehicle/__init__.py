"""A simulated PX4 v1.15 multirotor on MAVLink over loopback, for tests and laptops.

Usage::

    from sitl.vehicle import SimVehicle, VehicleConfig

    cfg = VehicleConfig(home_lat=47.397742, home_lon=8.545594, home_alt_m=488.0, speed_factor=20.0,
                        battery_wh=77.0, battery_start=1.0, drain_scale=1.0, charge_w=200.0,
                        wind_m_s=0.0, seed=0, warmup_s=3.0,
                        outs=("udpout://127.0.0.1:PORT1", "udpout://127.0.0.1:PORT2"))
    async with SimVehicle(cfg) as vehicle:
        vehicle.sim_time_s                 # simulated seconds since boot
        vehicle.state                      # VehicleState: an immutable snapshot
        await vehicle.wait_until(lambda s: s.ready, timeout_s=5)   # wall-clock timeout
        vehicle.suspend_link(10.0)         # drop all MAVLink traffic for 10 simulated s
        vehicle.set_battery(0.2)           # state of charge, 0..1
        vehicle.track                      # GLOBAL_POSITION_INT samples at 10 Hz simulated

A MAVSDK client connects with ``udpin://127.0.0.1:PORT1`` and sees ``Autopilot.PX4``.

``VehicleConfig(battery_model="px4-sih", params={"SIM_BAT_DRAIN": 144.0, "SIM_BAT_MIN_PCT": 0.0})``
replaces the energy-model pack by PX4 SIH's battery simulator (linear in armed time, full when
disarmed, no energy counter), so that a fast test meets the battery real PX4 SIH reports.

Design: why pymavlink and not MAVSDK's server plugins
------------------------------------------------------
MAVSDK 4's server component announces ``MAV_AUTOPILOT_GENERIC`` and offers no way to change
it, so clients would take their generic code paths (flight modes in particular), not PX4's.
Two more gaps decided it: `ActionServer` has no return-to-launch command (MAVSDK's
``return_to_launch`` would be answered UNSUPPORTED), and `MissionRawServer` accepts every
uploaded item, so PX4's upload-time rejection (unknown command, terrain frame, RTL in a
global frame) with the previous mission kept cannot be reproduced. Rewriting the server
component's heartbeats in flight would also fight its own mode and command handling.

So the vehicle side is pymavlink: PX4's HEARTBEAT (MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR,
PX4 custom modes), COMMAND_LONG/COMMAND_INT with COMMAND_ACK, the parameter protocol with
PX4's bytewise integer encoding, and the mission protocol (`mission_protocol`): per-item
validation, retries and timeouts, ``mission_type`` (mission, fence, rally), partial uploads,
downloads, clear and set-current. The MAVLink framing, CRCs and message definitions are
pymavlink's; only the vehicle's protocol state machines are ours.

Modules: `physics` (pure kinematics), `battery` (pure pack model), `px4` (modes, parameters,
mission rules, feasibility), `autopilot` (commander + navigator, no I/O), `messages` (pure
builders of the outgoing MAVLink messages from a `VehicleState` snapshot), `commands` (sans-I/O
COMMAND_LONG/COMMAND_INT, SET_MODE and parameter protocol), `mission_protocol` (sans-I/O
transfer state machine), `link` (UDP), `server` (`SimVehicle`, the asyncio edge: links, clock
loop, send schedule, track log).
"""

from __future__ import annotations

from sitl.vehicle.autopilot import BATTERY_MODELS, BatteryWarning, LandedState, MissionState, VehicleState
from sitl.vehicle.px4 import Px4Mode
from sitl.vehicle.server import DEFAULT_OUTS, SimVehicle, TrackPoint, VehicleConfig

__all__ = [
    "BATTERY_MODELS", "DEFAULT_OUTS", "BatteryWarning", "LandedState", "MissionState", "Px4Mode", "SimVehicle",
    "TrackPoint", "VehicleConfig", "VehicleState",
]
