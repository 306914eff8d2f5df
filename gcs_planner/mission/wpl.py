"""QGC WPL 110 text (`.waypoints`), the ArduPilot / MAVProxy convention: row 0 is home (frame 0, current 1).

Rows: INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE, tab-separated. Global frames are written
as the float-message frames (6 -> 3, 5 -> 0); lat/lon in degrees with 8 decimals (exact for degrees * 1e7);
other frames carry x/y as plain numbers. NaN is written `nan`. Pure: text in, text out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from gcs_planner.errors import FileFormatError
from gcs_planner.mission.items import Frame, MissionItem, MissionType, canonical_frame, deg_to_e7
from gcs_planner.mission.qgc_plan import is_global

HEADER = "QGC WPL 110"
_TO_INT_FRAME = {int(Frame.GLOBAL_RELATIVE_ALT): int(Frame.GLOBAL_RELATIVE_ALT_INT),
                 int(Frame.GLOBAL_TERRAIN_ALT): int(Frame.GLOBAL_TERRAIN_ALT_INT)}


def _fmt(v: float) -> str:
    if math.isnan(v):
        return "nan"
    return repr(float(v))


def to_wpl(items_with_home: Sequence[MissionItem]) -> str:
    """WPL text of a mission whose item 0 is home (ArduPilot view: mission_for_firmware(..., 'ardupilot'))."""
    lines = [HEADER]
    for k, it in enumerate(items_with_home):
        frame = canonical_frame(it.frame)
        if is_global(it.frame):
            lat, lon = f"{it.x / 1e7:.8f}", f"{it.y / 1e7:.8f}"
        else:
            lat, lon = str(int(it.x)), str(int(it.y))
        lines.append("\t".join([str(k), "1" if k == 0 else "0", str(frame), str(int(it.command)),
                                _fmt(it.param1), _fmt(it.param2), _fmt(it.param3), _fmt(it.param4), lat, lon,
                                _fmt(it.z), str(int(it.autocontinue))]))
    return "\n".join(lines) + "\n"


def _num(text: str, line: int, field: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise FileFormatError(f"line {line}: {field} {text!r} is not a number") from None


def _int(text: str, line: int, field: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise FileFormatError(f"line {line}: {field} {text!r} is not an integer") from None


def read_wpl(text: str) -> tuple[MissionItem, ...]:
    """WPL text -> items, row 0 (home) included, frames as we send them (3 -> 6). FileFormatError names the line."""
    lines = text.splitlines()
    if not lines or not lines[0].strip().startswith(HEADER):
        got = lines[0].strip() if lines else "an empty file"
        raise FileFormatError(f"line 1: expected header {HEADER!r}, got {got!r}")
    items = []
    for n, raw in enumerate(lines[1:], start=2):
        if not raw.strip() or raw.startswith("#"):
            continue
        f = raw.split()
        if len(f) != 12:
            raise FileFormatError(f"line {n}: expected 12 tab-separated fields, got {len(f)}")
        index = _int(f[0], n, "INDEX")
        if index != len(items):
            raise FileFormatError(f"line {n}: INDEX {index} out of order (expected {len(items)})")
        frame = _int(f[2], n, "FRAME")
        p = [_num(f[k], n, name) for k, name in ((4, "P1"), (5, "P2"), (6, "P3"), (7, "P4"))]
        lat, lon = _num(f[8], n, "LAT"), _num(f[9], n, "LON")
        if is_global(frame):
            if not (math.isfinite(lat) and math.isfinite(lon)) or max(abs(lat), abs(lon)) * 1e7 >= 2**31:
                raise FileFormatError(f"line {n}: LAT/LON {lat}, {lon} cannot be coordinates")
            x, y = deg_to_e7(lat), deg_to_e7(lon)
        else:
            if not (math.isfinite(lat) and math.isfinite(lon)) or max(abs(lat), abs(lon)) >= 2**31:
                raise FileFormatError(f"line {n}: LAT/LON {lat}, {lon} do not fit in int32")
            x, y = int(round(lat)), int(round(lon))
        frame_out = frame if index == 0 else _TO_INT_FRAME.get(frame, frame)
        items.append(MissionItem(seq=index, frame=frame_out, command=_int(f[3], n, "COMMAND"), param1=p[0],
                                 param2=p[1], param3=p[2], param4=p[3], x=x, y=y, z=_num(f[10], n, "ALT"),
                                 autocontinue=_int(f[11], n, "AUTOCONTINUE"), current=_int(f[1], n, "CURRENT"),
                                 mission_type=MissionType.MISSION))
    return tuple(items)
