"""A simulated drive as a measurement file: what a data logger on the car's CAN bus would have recorded.

``roadbn simulate --recording FOLDER`` writes ``FOLDER/NAME.mf4`` (MDF4 with
raw CAN bus logging, through asammdf), the DBC that decodes its frames
(``FOLDER/vehicle.dbc``, through cantools) and the import map for both
(``FOLDER/map.toml``), so that ``roadbn import`` can be tried end to end on a
drive whose truth is known. Every sensor and bus signal travels as a scaled
integer, as on a real bus (:data:`MESSAGES`): the import gives back the
drive as the bus carries it, rounded to each signal's resolution.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from .bus import WHEELS
from .files import atomic_file
from .importing import _need

if TYPE_CHECKING:
    from cantools.database import Database

#: The recording's start (a fixed date: the same drive gives the same file).
START = datetime(2026, 1, 1, 8, 0, 0, tzinfo=timezone.utc)
#: The messages: (frame id, name, length, extended id, [(signal, start bit, bits, scale, offset, signed, unit)]).
MESSAGES = [
    (0x120, "RoadCam", 1, False, [("Class", 0, 8, 1, 0, False, "")]),
    (0x130, "RcsLeft", 2, False, [("Level", 0, 16, 1, 0, False, "")]),
    (0x131, "RcsRight", 2, False, [("Level", 0, 16, 1, 0, False, "")]),
    (0x140, "Climate", 2, False, [("OutsideTemp", 0, 16, 0.01, -100.0, False, "degC")]),
    (0x150, "Esp", 2, False, [("VehSpd", 0, 16, 0.01, 0, False, "km/h")]),
    (0x160, "Steering", 2, False, [("SteerWheelAngle", 0, 16, 0.05, 0, True, "deg")]),
    (0x170, "Torques", 8, False, [(f"T{w.upper()}", 16 * j, 16, 0.5, 0, True, "Nm") for j, w in enumerate(WHEELS)]),
    (0x180, "WheelSpeeds", 8, False, [(f"W{w.upper()}", 16 * j, 16, 0.005, 0, False, "rad/s")
                                      for j, w in enumerate(WHEELS)]),
    (0x18FF0001, "Inertial", 6, True, [("YawRate", 0, 16, 0.0001, 0, True, "rad/s"),
                                       ("AccelX", 16, 16, 0.001, 0, True, "m/s^2"),
                                       ("AccelY", 32, 16, 0.001, 0, True, "m/s^2")]),
]
#: The map of a recording, as ``roadbn import`` reads it.
MAP = '''\
# roadbn import map of a recording written by roadbn simulate --recording
dbc = "vehicle.dbc"

[sensors.camera]
channel = "RoadCam.Class"
classes = [0, 1, 2, 3, 4, 5, 6]
[sensors.rcs_left]
channel = "RcsLeft.Level"
[sensors.rcs_right]
channel = "RcsRight.Level"
[sensors.air_temperature]
channel = "Climate.OutsideTemp"
unit = "degC"
[sensors.speed]
channel = "Esp.VehSpd"
unit = "km/h"

[bus]
clock = "omega_fl"
[bus.steering_wheel]           # the steering-wheel angle: replay divides it by vehicle.steering_ratio
channel = "Steering.SteerWheelAngle"
unit = "deg"
''' + "".join(f'[bus.torque_{w}]\nchannel = "Torques.T{w.upper()}"\nunit = "N m"\n' for w in WHEELS) + "".join(
    f'[bus.omega_{w}]\nchannel = "WheelSpeeds.W{w.upper()}"\nunit = "rad/s"\n' for w in WHEELS) + '''\
[bus.yaw_rate]
channel = "Inertial.YawRate"
unit = "rad/s"
[bus.ax]
channel = "Inertial.AccelX"
unit = "m/s^2"
[bus.ay]
channel = "Inertial.AccelY"
unit = "m/s^2"
'''


def vehicle_dbc(messages: Iterable[tuple[int, str, int, bool, Sequence[tuple]]] = MESSAGES) -> Database:
    """A cantools database of ``messages`` (as :data:`MESSAGES`: little-endian integer signals whose range
    is their bit width's); by default the recording's DBC."""
    _need("cantools")
    from cantools.database import Database
    from cantools.database.can import Message, Signal
    from cantools.database.conversion import BaseConversion

    def signal(name, start, length, scale, offset, signed, unit):
        lo = (-(1 << (length - 1)) if signed else 0) * scale + offset
        hi = (((1 << (length - 1)) - 1) if signed else (1 << length) - 1) * scale + offset
        return Signal(name, start=start, length=length, byte_order="little_endian", is_signed=signed,
                      conversion=BaseConversion.factory(scale=scale, offset=offset), minimum=lo, maximum=hi,
                      unit=unit)

    return Database(messages=[Message(fid, name, length, [signal(*s) for s in sigs], is_extended_frame=ext)
                              for fid, name, length, ext, sigs in messages])


def can_frames(db: Database, log: pa.Table, bus: pa.Table | None, steering_ratio: float) -> list[tuple]:
    """The drive's events (camera labels, not scores) and bus samples as CAN frames ``(t, message name,
    data)`` in time order (frames at the same time in the log's order, then the bus). A value beyond a
    signal's range is clipped to it, as a sender would saturate it."""
    frames = []

    def send(t, name, values):
        msg = db.get_message_by_name(name)
        clipped = {}
        for sig in msg.signals:
            clipped[sig.name] = min(max(float(values[sig.name]), sig.minimum), sig.maximum)
        frames.append((float(t), name, msg.encode(clipped, scaling=True, strict=False)))

    times = log.column("t").to_numpy()
    sensors = log.column("sensor").to_pylist()
    values = log.column("value").to_numpy(zero_copy_only=False)
    for t, sensor, v in zip(times.tolist(), sensors, values.tolist()):
        if sensor == "camera":
            send(t, "RoadCam", {"Class": int(v)})
        elif sensor in ("rcs_left", "rcs_right"):
            send(t, "RcsLeft" if sensor == "rcs_left" else "RcsRight", {"Level": v})
        elif sensor == "air_temperature":
            send(t, "Climate", {"OutsideTemp": v})
        elif sensor == "speed":
            send(t, "Esp", {"VehSpd": v * 3.6})
    if bus is not None:
        col = {n: bus.column(n).to_numpy() for n in bus.column_names if n != "drive"}
        for i, t in enumerate(col["t"].tolist()):
            send(t, "Steering", {"SteerWheelAngle": np.degrees(col["steering"][i]) * steering_ratio})
            send(t, "Torques", {f"T{w.upper()}": col[f"torque_{w}"][i] for w in WHEELS})
            send(t, "WheelSpeeds", {f"W{w.upper()}": col[f"omega_{w}"][i] for w in WHEELS})
            send(t, "Inertial", {"YawRate": col["yaw_rate"][i], "AccelX": col["ax"][i], "AccelY": col["ay"][i]})
    order = sorted(range(len(frames)), key=lambda k: frames[k][0])  # stable: ties keep the order above
    return [frames[k] for k in order]


def write_mdf_bus_logging(path: Path, db: Database, frames: list[tuple], start: datetime = START) -> None:
    """Write ``frames`` as an MDF4 file with CAN bus logging (one ``CAN_DataFrame`` group, CAN channel 1)."""
    asammdf = _need("asammdf")
    from asammdf.blocks.source_utils import Source

    dtype = np.dtype([("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "<u1"),
                      ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataLength", "<u1"),
                      ("CAN_DataFrame.DataBytes", "<u1", (8,)), ("CAN_DataFrame.Dir", "<u1")])
    rec = np.zeros(len(frames), dtype)
    ids = {m.name: (m.frame_id, m.is_extended_frame) for m in db.messages}
    for k, (_, name, data) in enumerate(frames):
        rec["CAN_DataFrame.ID"][k], rec["CAN_DataFrame.IDE"][k] = ids[name]
        rec["CAN_DataFrame.DLC"][k] = rec["CAN_DataFrame.DataLength"][k] = len(data)
        rec["CAN_DataFrame.DataBytes"][k, :len(data)] = np.frombuffer(data, np.uint8)
    rec["CAN_DataFrame.BusChannel"] = 1
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = start
    mdf.append([asammdf.Signal(rec, np.array([f[0] for f in frames], np.float64), name="CAN_DataFrame",
                               source=Source("CAN", "CAN", "", Source.SOURCE_BUS, Source.BUS_TYPE_CAN))])
    with atomic_file(Path(path)) as tmp, open(tmp, "wb+") as fh:
        mdf.save(fh)   # a file object: given a path, asammdf would change its suffix to .mf4
    mdf.close()


def write_recording(folder: str | Path, name: str, log: pa.Table, bus: pa.Table | None,
                    steering_ratio: float) -> list[Path]:
    """``folder/NAME.mf4``, ``folder/vehicle.dbc`` and ``folder/map.toml`` of a simulated drive."""
    cantools = _need("cantools")
    folder = Path(folder)
    db = vehicle_dbc()
    paths = [folder / f"{name}.mf4", folder / "vehicle.dbc", folder / "map.toml"]
    write_mdf_bus_logging(paths[0], db, can_frames(db, log, bus, steering_ratio))
    with atomic_file(paths[1]) as tmp:
        cantools.database.dump_file(db, str(tmp), database_format="dbc")
    with atomic_file(paths[2]) as tmp:
        tmp.write_text(MAP)
    return paths
