"""FaultyRelay over loopback UDP: a plain "autopilot" socket and a plain "ground station" socket on each side.

Clean relaying both ways (unchanged, in order, from the right addresses), total loss, binomial loss with a seed,
the latency floor, reordering, duplication, shutdown, the CLI's argument checks and, where ArduCopter SITL is
present, a real autopilot's HEARTBEAT through the relay.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import pytest

from sitl_stub.faults import FaultSpec
from sitl_stub.relay import FaultyRelay, RelayConfigError, RelayFleet, build_parser, main

pytestmark = pytest.mark.timeout(60)
LOCAL = "127.0.0.1"


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind((LOCAL, 0))
    return s


class Collector:
    """Reads a socket in a thread: (monotonic arrival s, payload, source) of every datagram until stopped."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.sock.settimeout(0.02)
        self.got: list[tuple[float, bytes, tuple[str, int]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, src = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return
            self.got.append((time.monotonic(), data, src[:2]))

    def wait_for(self, n: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while len(self.got) < n and time.monotonic() < deadline:
            time.sleep(0.005)
        return len(self.got) >= n

    def stop(self) -> list[bytes]:
        self._stop.set()
        self._thread.join(timeout=2.0)
        return [d for _, d, _ in self.got]


class Rig:
    """vehicle socket -> relay.vehicle_port; relay -> gcs socket; the gcs answers to where the relay sent from."""

    def __init__(self, spec: FaultSpec, seed: int = 0) -> None:
        self.vehicle = _socket()
        self.gcs = _socket()
        self.relay = FaultyRelay(self.gcs.getsockname()[:2], spec, seed).start()
        self.at_gcs = Collector(self.gcs)
        self.at_vehicle = Collector(self.vehicle)

    def up(self, payload: bytes) -> None:
        self.vehicle.sendto(payload, (LOCAL, self.relay.vehicle_port))

    def down(self, payload: bytes) -> None:
        self.gcs.sendto(payload, self.relay.gcs_side_address)

    def close(self) -> None:
        self.relay.close()
        self.at_gcs.stop()
        self.at_vehicle.stop()
        self.vehicle.close()
        self.gcs.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _payloads(n: int, tag: bytes) -> list[bytes]:
    return [tag + b"-%04d-" % k + bytes([k % 256]) * (k % 40) for k in range(n)]


def test_clean_relay_passes_every_datagram_both_ways_unchanged_and_in_order() -> None:
    with Rig(FaultSpec()) as rig:
        up, down = _payloads(100, b"up"), _payloads(100, b"down")
        for p in up:
            rig.up(p)
        assert rig.at_gcs.wait_for(100, 3.0)
        assert [d for _, d, _ in rig.at_gcs.got] == up
        assert {src for _, _, src in rig.at_gcs.got} == {rig.relay.gcs_side_address}
        assert rig.relay.vehicle_address == rig.vehicle.getsockname()[:2]
        for p in down:
            rig.down(p)
        assert rig.at_vehicle.wait_for(100, 3.0)
        assert [d for _, d, _ in rig.at_vehicle.got] == down
        # the autopilot hears its replies from the port it sends to (a udpclient link takes nothing else)
        assert {src for _, _, src in rig.at_vehicle.got} == {(LOCAL, rig.relay.vehicle_port)}
        c = rig.relay.counters
        assert c["to_gcs"]["received"] == c["to_gcs"]["delivered"] == 100
        assert c["to_vehicle"]["received"] == c["to_vehicle"]["delivered"] == 100
        assert c["to_gcs"]["dropped"] == c["to_vehicle"]["duplicated"] == 0


def test_foreign_senders_are_ignored() -> None:
    with Rig(FaultSpec()) as rig, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        rig.down(b"before the vehicle spoke")  # nowhere to send it yet
        rig.up(b"hello")
        assert rig.at_gcs.wait_for(1, 2.0)
        stranger.bind((LOCAL, 0))
        stranger.sendto(b"not the vehicle", (LOCAL, rig.relay.vehicle_port))
        stranger.sendto(b"not the gcs", rig.relay.gcs_side_address)
        time.sleep(0.2)
        c = rig.relay.counters
        assert c["to_gcs"]["ignored"] == 1 and c["to_vehicle"]["ignored"] == 2
        assert [d for _, d, _ in rig.at_gcs.got] == [b"hello"] and rig.at_vehicle.got == []


def test_total_loss_passes_nothing() -> None:
    with Rig(FaultSpec(loss=1.0), seed=4) as rig:
        for p in _payloads(50, b"up"):
            rig.up(p)
        for p in _payloads(50, b"down"):
            rig.down(p)
        time.sleep(0.3)
        assert rig.at_gcs.got == [] and rig.at_vehicle.got == []
        c = rig.relay.counters
        assert c["to_gcs"]["dropped"] == 50 and c["to_gcs"]["delivered"] == 0
        assert c["to_vehicle"]["dropped"] == 50 and c["to_vehicle"]["delivered"] == 0
        assert rig.relay.vehicle_address is not None  # learned from a datagram that was then dropped


def test_loss_with_a_seed_is_binomial_and_repeatable() -> None:
    n, loss = 500, 0.3
    delivered = []
    for _ in range(2):
        with Rig(FaultSpec(loss=loss), seed=11) as rig:
            sent = _payloads(n, b"up")
            for k, p in enumerate(sent):
                rig.up(p)
                if k % 50 == 49:
                    time.sleep(0.005)  # keep the kernel buffers far from full
            time.sleep(0.3)
            c = rig.relay.counters["to_gcs"]
            got = [d for _, d, _ in rig.at_gcs.got]
            assert c["received"] == n and c["delivered"] == len(got) and c["dropped"] == n - len(got)
            assert got == [p for p in sent if p in set(got)]  # losses, but no reordering
            delivered.append(got)
    mean, sd = n * (1 - loss), math.sqrt(n * loss * (1 - loss))
    assert abs(len(delivered[0]) - mean) < 5 * sd, len(delivered[0])
    assert delivered[0] == delivered[1]  # the same seed drops the same datagrams


def test_latency_delays_every_datagram_by_at_least_half_of_it() -> None:
    latency_ms = 200.0
    with Rig(FaultSpec(latency_ms=latency_ms), seed=2) as rig:
        sent_at = {}
        for p in _payloads(20, b"up"):
            sent_at[p] = time.monotonic()
            rig.up(p)
            time.sleep(0.01)
        assert rig.at_gcs.wait_for(20, 3.0)
        delays = [t - sent_at[d] for t, d, _ in rig.at_gcs.got]
        assert min(delays) >= latency_ms / 2000.0 - 0.002, min(delays)  # FaultInjector: latency x 0.5..1.0
        assert max(delays) < latency_ms / 1000.0 + 0.25, max(delays)
        assert rig.relay.counters["to_gcs"]["delayed"] == 20


def test_reordering_changes_the_order_but_loses_nothing() -> None:
    with Rig(FaultSpec(reorder=0.3), seed=7) as rig:
        sent = _payloads(200, b"up")
        for p in sent:
            rig.up(p)
            time.sleep(0.001)  # closer than the 5-30 ms a reordered datagram is held back
        assert rig.at_gcs.wait_for(200, 3.0)
        got = [d for _, d, _ in rig.at_gcs.got]
        assert sorted(got) == sorted(sent) and got != sent
        assert rig.relay.counters["to_gcs"]["reordered"] > 0


def test_duplication_delivers_twice() -> None:
    with Rig(FaultSpec(duplicate=1.0), seed=1) as rig:
        rig.up(b"once")
        assert rig.at_gcs.wait_for(2, 2.0)
        time.sleep(0.05)
        assert [d for _, d, _ in rig.at_gcs.got] == [b"once", b"once"]
        c = rig.relay.counters["to_gcs"]
        assert (c["received"], c["duplicated"], c["delivered"]) == (1, 1, 2)


def test_close_stops_the_thread_and_frees_the_port() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind((LOCAL, 0))
        relay = FaultyRelay(gcs.getsockname()[:2], FaultSpec(latency_ms=500.0))
        port = relay.vehicle_port
        assert not relay.running
        relay.start()
        assert relay.running
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as v:
            v.sendto(b"still scheduled at close", (LOCAL, port))
        time.sleep(0.05)
        t0 = time.monotonic()
        relay.close()
        assert time.monotonic() - t0 < 1.0 and not relay.running
        relay.close()  # twice is fine
        with pytest.raises(RuntimeError):
            relay.start()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
            again.bind((LOCAL, port))  # the vehicle-side port is free again


def test_relay_fleet_makes_one_seeded_relay_per_vehicle() -> None:
    gcs = [_socket() for _ in range(3)]
    try:
        with RelayFleet([s.getsockname()[:2] for s in gcs], FaultSpec()) as fleet:
            assert len(set(fleet.vehicle_ports)) == 3 and [r.seed for r in fleet.relays] == [0, 1, 2]
            for k, port in enumerate(fleet.vehicle_ports):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as v:
                    v.sendto(b"vehicle %d" % k, (LOCAL, port))
            for k, s in enumerate(gcs):
                s.settimeout(2.0)
                assert s.recvfrom(100)[0] == b"vehicle %d" % k
            assert [c["to_gcs"]["delivered"] for c in fleet.counters()] == [1, 1, 1]
        assert not any(r.running for r in fleet.relays)
    finally:
        for s in gcs:
            s.close()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"forward_to": ("10.0.0.1", 14550)}, "loopback"),
    ({"forward_to": (LOCAL, 0)}, "port must be 1..65535"),
    ({"spec": FaultSpec(loss=1.5)}, "loss must be a probability"),
    ({"spec": FaultSpec(reorder=-0.1)}, "reorder must be a probability"),
    ({"spec": FaultSpec(latency_ms=20_000.0)}, "latency_ms must be in [0, 10000]"),
    ({"listen_port": 70_000}, "listen_port must be 0..65535"),
])
def test_bad_settings_are_refused_with_the_value(kwargs: dict, message: str) -> None:
    args = {"forward_to": (LOCAL, 14550), "spec": FaultSpec()} | kwargs
    with pytest.raises(RelayConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        FaultyRelay(**args)


@pytest.mark.parametrize(("argv", "message"), [
    (["--listen-port", "0"], "port must be 1..65535"),
    (["--forward-to", "192.168.1.2:14550"], "loopback"),
    (["--forward-to", "127.0.0.1"], "expected HOST:PORT"),
    (["--loss", "1.5"], "probability in [0, 1]"),
    (["--duplicate", "nan"], "probability in [0, 1]"),
    (["--latency-ms", "10001"], "[0, 10000] ms"),
])
def test_cli_rejects_bad_arguments(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    base = {"--listen-port": "14560", "--forward-to": "127.0.0.1:14550"}
    base.update(dict(zip(argv[::2], argv[1::2], strict=True)))
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([x for kv in base.items() for x in kv])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_cli_runs_for_its_duration_and_reports(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((LOCAL, 0))
        port = probe.getsockname()[1]
    assert main(["--listen-port", str(port), "--forward-to", "127.0.0.1:9", "--loss", "0.3", "--latency-ms", "200",
                 "--seed", "1", "--duration-s", "0.2", "--json"]) == 0
    out = capsys.readouterr().out
    assert f"127.0.0.1:{port} -> 127.0.0.1:9" in out and '"to_vehicle"' in out


# ---------------------------------------------------------------------- a real autopilot behind the relay
def test_arducopter_heartbeat_comes_through_the_relay() -> None:
    from gcs_planner.service.arducopter_sitl import ArduCopterFleet, find_binary, free_udp_port

    if find_binary() is None:
        pytest.skip("ArduCopter SITL binary not found: put it at ../shared/ardupilot/arducopter or set "
                    "$GCS_ARDUCOPTER")
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    gcs_port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=250, source_component=190)
    try:
        with ArduCopterFleet([(-35.363262, 149.165237, 584.0)], [7], speedup=1.0) as fleet:
            # the autopilot sends to fleet.vehicles[0].gcs_port: the relay listens there and forwards to us
            v = fleet.vehicles[0]
            with FaultyRelay((LOCAL, gcs_port), FaultSpec(), listen_port=v.gcs_port) as relay:
                hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=20.0)
                assert hb is not None and hb.get_srcSystem() == 7, "no HEARTBEAT through the relay"
                assert relay.counters["to_gcs"]["delivered"] >= 1
                gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # and back: the autopilot answers a request through it
                gcs.mav.command_long_send(7, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE AUTOPILOT_VERSION
                ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10.0)
                assert ack is not None and ack.command == 512
                assert relay.counters["to_vehicle"]["delivered"] >= 2
    finally:
        gcs.close()
