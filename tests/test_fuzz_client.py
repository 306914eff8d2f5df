"""The ground side under hostile traffic: while a fleet upload runs, another host floods the client's own UDP port
with random bytes, mangled frames and CRC-valid messages of every type from systems that are not the vehicles.
The client must neither crash nor be confused: every vehicle is still accepted with its read-back verified, and
the stub holds exactly what was sent.
"""

from __future__ import annotations

import os
import random
import socket
import threading

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from gcs_planner.service.backend import NativeBackend  # noqa: E402
from gcs_planner.service.results import UploadOptions  # noqa: E402
from gcs_planner.service.upload import upload_fleet  # noqa: E402
from gcs_planner.service.upload_bench import bench_mission, bench_targets, same_mission_upload  # noqa: E402

CLASSES = sorted(mavlink2.mavlink_map.values(), key=lambda c: c.id)


def _random_message(rng: random.Random, mav: mavlink2.MAVLink) -> bytes:
    """A CRC-valid frame of a random type with zero/random-ish fields (the stub fuzz covers field values)."""
    cls = rng.choice(CLASSES)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths.get(name, 0)
        if ftype == "char":
            values[name] = bytes(rng.randint(65, 90) for _ in range(max(1, n) if n else 1))
        elif ftype in ("float", "double"):
            v = rng.choice([0.0, 1.0, float("nan"), float("inf"), -1e30])
            values[name] = [v] * n if n else v
        else:
            v = rng.choice([0, 1, 2, 100, 127])  # in range for every integer type
            values[name] = [v] * n if n else v
    return cls(**values).pack(mav)


def test_client_survives_a_flood_on_its_own_port() -> None:
    from sitl_stub import FleetConfig, StubFleet

    mission = bench_mission(100)
    # the flood shares the interpreter (and the GIL) with the stub fleet: the timeouts leave room for that on a
    # loaded 2-core machine (0.5 s x 5 retries once timed out in a full CI run)
    opts = UploadOptions(mission_only=True, feasibility_wait_s=0.0, timeout_s=1.0, retries=8, heartbeat_timeout_s=3.0)
    with StubFleet(FleetConfig(vehicles=3, profile="ardupilot", no_space_s=0.0)) as fleet:
        targets = bench_targets(fleet.addresses, fleet.sysids)
        backend = NativeBackend(targets, opts)
        try:
            ports = []
            for t in targets:
                sess = backend.session(t)
                assert sess.wait_heartbeat(3.0)
                ports.append(sess.channel.link.local_address)
            stop = threading.Event()
            sent = [0]

            def flood() -> None:
                rng = random.Random(5)
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                mavs = [mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1) for sysid in (77, 200, 250)]
                try:
                    while not stop.is_set() and sent[0] < 20000:
                        addr = rng.choice(ports)
                        kind = rng.random()
                        if kind < 0.4:
                            data = rng.randbytes(rng.randint(0, 300))
                        else:
                            data = _random_message(rng, rng.choice(mavs))
                            if kind < 0.6:  # mangled: flip a byte
                                b = bytearray(data)
                                b[rng.randrange(len(b))] ^= 0xFF
                                data = bytes(b)
                        s.sendto(data, addr)
                        sent[0] += 1
                        if sent[0] % 25 == 0:
                            stop.wait(0.002)
                finally:
                    s.close()

            th = threading.Thread(target=flood, daemon=True)
            th.start()
            try:
                for _ in range(500):  # the flood is on before the upload starts, and goes on during it
                    if sent[0] >= 300:
                        break
                    stop.wait(0.01)
                res = upload_fleet(same_mission_upload([t.vehicle_id for t in targets], mission),
                                   targets, opts, backend=backend)
            finally:
                stop.set()
                th.join(timeout=5)
            bad = sum(link.bad_packets for link in {id(s.channel.link): s.channel.link
                                                     for s in backend.sessions.values()}.values())
        finally:
            backend.close()
        stored = [fleet.stored_mission(k)[1:] for k in range(3)]
    assert sent[0] >= 300 and bad > 0  # the flood really reached the client
    assert res.all_accepted, [(v.vehicle_id, v.result, v.reason) for v in res.vehicles]
    for items in stored:
        assert [(s["command"], s["x"], s["y"]) for s in items] == [(i.command, i.x, i.y) for i in mission]
