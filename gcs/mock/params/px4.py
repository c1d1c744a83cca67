"""The PX4 personality's parameters: names, types, defaults and ranges as PX4 v1.15's
parameter reference gives them (the mock reports firmware 1.15.0). PX4 parameters are
INT32 or REAL32, integers travel bytewise. Rows with a ``setting`` drive the mock
(:class:`gcs.mock.params.store.Settings`); the others are stored and reported.
"""

from __future__ import annotations

import math

from .store import INT32, REAL32, ParamDef, ParamTable

TABLE = ParamTable(
    style="px4",
    params=(
        ParamDef("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "s", "Disarm delay after landing"),
        ParamDef(
            "COM_DL_LOSS_T", INT32, 10, 5, 300, "s", "Data-link loss time threshold", setting="gcs_loss_timeout_s"
        ),
        ParamDef(
            "COM_OBL_RC_ACT",
            INT32,
            0,
            0,
            7,
            "",
            "Offboard loss action: 0 Position, 1 Altitude, 2 Manual (without RC: Hold), 3 Return, "
            "4 Land, 5 Hold, 6 Terminate, 7 Disarm",
            setting="offboard_loss_action",
        ),
        ParamDef("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "s", "Offboard loss timeout", setting="offboard_timeout_s"),
        ParamDef(
            "MAV_SYS_ID", INT32, 1, 1, 250, "", "MAVLink system id (the mock's comes from --sysid)", setting="sysid"
        ),
        ParamDef(
            "MIS_TAKEOFF_ALT",
            REAL32,
            2.5,
            0.0,
            math.inf,
            "m",
            "Takeoff altitude above home when NAV_TAKEOFF gives none",
            setting="takeoff_alt_m",
        ),
        ParamDef("MPC_LAND_SPEED", REAL32, 0.7, 0.6, 4.0, "m/s", "Landing descent rate", setting="land_speed"),
        ParamDef(
            "MPC_THR_HOVER",
            REAL32,
            0.5,
            0.1,
            0.8,
            "",
            "Hover thrust (reported; the mock's physics keep --hover)",
            setting="hover_thrust",
        ),
        ParamDef(
            "MPC_TILTMAX_AIR",
            REAL32,
            45.0,
            20.0,
            89.0,
            "deg",
            "Maximum tilt in the air (the mock also clips attitude setpoints to it)",
            setting="max_tilt",
            scale=math.pi / 180.0,
        ),
        ParamDef("MPC_TKO_SPEED", REAL32, 1.5, 1.0, 5.0, "m/s", "Takeoff climb rate", setting="climb_speed"),
        ParamDef(
            "MPC_XY_CRUISE",
            REAL32,
            5.0,
            3.0,
            20.0,
            "m/s",
            "Horizontal speed in auto modes (Return)",
            setting="rtl_speed",
        ),
        ParamDef(
            "MPC_XY_VEL_MAX",
            REAL32,
            12.0,
            0.0,
            20.0,
            "m/s",
            "Maximum horizontal velocity (offboard targets)",
            setting="xy_vel_max",
        ),
        ParamDef("MPC_Z_VEL_MAX_DN", REAL32, 1.5, 0.5, 4.0, "m/s", "Maximum descent velocity", setting="z_vel_max_dn"),
        ParamDef("MPC_Z_VEL_MAX_UP", REAL32, 3.0, 0.5, 8.0, "m/s", "Maximum ascent velocity", setting="z_vel_max_up"),
        ParamDef(
            "NAV_DLL_ACT",
            INT32,
            0,
            0,
            6,
            "",
            "Data-link loss action: 0 disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Lockdown",
            setting="gcs_loss_action",
        ),
        ParamDef("RTL_DESCEND_ALT", REAL32, 30.0, 2.0, 100.0, "m", "Return mode loiter altitude"),
        ParamDef(
            "RTL_RETURN_ALT",
            REAL32,
            60.0,
            0.0,
            150.0,
            "m",
            "Return mode return altitude above home (the mock climbs to it, no cone)",
            setting="rtl_return_alt_m",
        ),
        ParamDef("SYS_AUTOSTART", INT32, 4001, 0, 9999999, "", "Airframe (4001: generic quadcopter x500)"),
    ),
)
"""PX4's parameters in the mock, in PARAM_REQUEST_LIST order (alphabetical, as PX4 lists them)."""
