"""Our MAVLink identity on the wire.

MAVSDK's vehicle role ignores 255/190 (QGroundControl's usual pair); ArduPilot answers any sysid on the mission
protocol. 245 is the conventional "secondary GCS" system id; compid 190 = MAV_COMP_ID_MISSIONPLANNER.
"""

DEFAULT_GCS_SYSID = 245
DEFAULT_GCS_COMPID = 190
