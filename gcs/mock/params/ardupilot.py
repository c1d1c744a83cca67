"""The ArduPilot personality's parameters: names, types and defaults as ArduCopter 4.5
has them (the mock reports firmware 4.5.0; types and defaults checked against ArduCopter
SITL, whose 4.7 renamed SYSID_THISMAV to MAV_SYSID), ranges from ArduPilot's parameter
documentation. Types are INT8, INT16, INT32 or REAL32, integers travel as C casts, and
lengths are in centimetres and angles in centidegrees as ArduPilot has them. Rows with
a ``setting`` drive the mock (:class:`gcs.mock.params.store.Settings`); the others are
stored and reported.
"""

from __future__ import annotations

import math

from .store import INT8, INT16, INT32, REAL32, ParamDef, ParamTable

_CM = 0.01
_CDEG = math.pi / 18000.0

TABLE = ParamTable(
    style="ardupilot",
    params=(
        ParamDef(
            "SYSID_THISMAV", INT16, 1, 1, 255, "", "MAVLink system id (the mock's comes from --sysid)", setting="sysid"
        ),
        ParamDef("SYSID_MYGCS", INT16, 255, 1, 255, "", "Ground station system id"),
        ParamDef("FRAME_CLASS", INT8, 0, 0, 17, "", "Frame class (0: undefined; the mock is a quad, 1)", mock_value=1),
        ParamDef("FRAME_TYPE", INT8, 1, 0, 19, "", "Frame type (1: X)"),
        ParamDef(
            "ANGLE_MAX",
            INT16,
            3000,
            1000,
            8000,
            "cdeg",
            "Maximum lean angle, also of GUIDED attitude targets; out of range ArduCopter refuses to arm",
            setting="max_tilt",
            scale=_CDEG,
            arm_check=True,
        ),
        ParamDef("ATC_ANGLE_BOOST", INT8, 1, 0, 1, "", "Angle boost (the mock tilts its thrust itself)"),
        ParamDef(
            "GUID_OPTIONS",
            INT32,
            0,
            0,
            2**31 - 1,
            "",
            "Guided options bitmask; the mock reads thrust as thrust (bit 3, 8) whatever is set",
            mock_value=8,
        ),
        ParamDef(
            "GUID_TIMEOUT", REAL32, 3.0, 0.1, 5.0, "s", "Guided attitude-target timeout", setting="offboard_timeout_s"
        ),
        ParamDef(
            "MOT_THST_HOVER",
            REAL32,
            0.35,
            0.125,
            0.6875,
            "",
            "Hover thrust (reported; the mock's physics keep --hover)",
            setting="hover_thrust",
        ),
        ParamDef("MOT_HOVER_LEARN", INT8, 2, 0, 2, "", "Hover thrust learning"),
        ParamDef("MOT_THST_EXPO", REAL32, 0.65, -1.0, 1.0, "", "Thrust curve exponent"),
        ParamDef(
            "PILOT_TKOFF_ALT",
            REAL32,
            0.0,
            0.0,
            1000.0,
            "cm",
            "Takeoff altitude; the mock also uses it for a NAV_TAKEOFF without altitude",
            setting="takeoff_alt_m",
            scale=_CM,
        ),
        ParamDef("PILOT_SPEED_UP", INT16, 250, 50, 500, "cm/s", "Pilot maximum climb rate"),
        ParamDef(
            "WPNAV_SPEED",
            REAL32,
            1000.0,
            10.0,
            2000.0,
            "cm/s",
            "Waypoint horizontal speed (RTL)",
            setting="rtl_speed",
            scale=_CM,
        ),
        ParamDef(
            "WPNAV_SPEED_UP",
            REAL32,
            250.0,
            10.0,
            1000.0,
            "cm/s",
            "Waypoint climb speed (takeoff climb)",
            setting="climb_speed",
            scale=_CM,
        ),
        ParamDef("WPNAV_SPEED_DN", REAL32, 150.0, 10.0, 500.0, "cm/s", "Waypoint descent speed"),
        ParamDef("WPNAV_ACCEL", REAL32, 250.0, 50.0, 500.0, "cm/s/s", "Waypoint acceleration"),
        ParamDef(
            "LAND_SPEED", INT16, 50, 30, 200, "cm/s", "Final landing descent rate", setting="land_speed", scale=_CM
        ),
        ParamDef(
            "RTL_ALT",
            INT32,
            1500,
            30,
            300000,
            "cm",
            "Return altitude above home (the mock climbs to it, no RTL_CONE_SLOPE)",
            setting="rtl_return_alt_m",
            scale=_CM,
        ),
        ParamDef("RTL_ALT_FINAL", INT16, 0, 0, 1000, "cm", "Final return altitude (0: land)"),
        ParamDef("RTL_SPEED", INT16, 0, 0, 2000, "cm/s", "Return speed (0: WPNAV_SPEED)"),
        ParamDef(
            "FS_GCS_ENABLE",
            INT8,
            0,
            0,
            7,
            "",
            "Ground-station failsafe: 0 disabled, 1-3 and 6 RTL, 4, 5 and 7 Land (the SmartRTL, "
            "mission and brake variants as their fallback)",
            setting="gcs_loss_action",
        ),
        ParamDef(
            "FS_GCS_TIMEOUT",
            REAL32,
            5.0,
            2.0,
            120.0,
            "s",
            "Ground-station failsafe timeout",
            setting="gcs_loss_timeout_s",
        ),
        ParamDef("FS_OPTIONS", INT32, 16, 0, 2**31 - 1, "", "Failsafe options bitmask"),
        ParamDef("DISARM_DELAY", INT8, 10, 0, 127, "s", "Disarm delay on the ground", setting="disarm_delay_s"),
        ParamDef("ARMING_CHECK", INT32, 1, 0, 2**31 - 1, "", "Arming checks bitmask (1: all)"),
        ParamDef(
            "BATT_MONITOR",
            INT8,
            0,
            0,
            30,
            "",
            "Battery monitor (the mock's: 4, analog voltage and current)",
            mock_value=4,
        ),
        ParamDef("BATT_CAPACITY", INT32, 3300, 0, 2**31 - 1, "mAh", "Battery capacity"),
    ),
)
"""ArduCopter's parameters in the mock, in PARAM_REQUEST_LIST order."""
