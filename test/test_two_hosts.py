"""Two machines: nodes on two emulated hosts (network namespaces + one veth pair, see
netns_hosts.py) that find each other only through ROS 2 static peers.

Discovery settings under test (the ones the README gives for real deployments), on each host:
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_STATIC_PEERS=<the other host's address>``.
With them rmw_fastrtps_cpp clears the multicast discovery locators and sends its participant
announcements by unicast to 127.0.0.1 and to each static peer only.  A capture on the veth checks
that the data really crossed it and that nothing was multicast or broadcast over IP.

Needs root and iproute2 (CI runs as root); skipped with the reason otherwise.
"""
from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")

import dds_probe  # noqa: E402  (test/ is on sys.path under pytest)
import netns_hosts  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PROBE = str(pathlib.Path(dds_probe.__file__).resolve())
PROBE_COUNT = 3
CONNECT_TIMEOUT_S = 20.0   # the peers meet in well under a second on an idle machine
NO_PEER_WINDOW_S = 6.0     # how long the unconfigured pair is given to (wrongly) meet
PROCESS_SLACK_S = 30.0     # interpreter start-up on a loaded 2-core machine


def make_hosts() -> netns_hosts.TwoHosts:
    """Two emulated hosts (entered), or a skip saying why they cannot be made here."""
    reason = netns_hosts.unavailable_reason()
    if reason:
        pytest.skip(f"two emulated hosts unavailable: {reason}")
    pair = netns_hosts.TwoHosts()
    try:
        return pair.__enter__()
    except (netns_hosts.HostSetupError, OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"two emulated hosts unavailable: {exc}")


@pytest.fixture(scope="module")
def hosts():
    pair = make_hosts()
    try:
        yield pair
    finally:
        pair.close()


def discovery_env(base: dict, peer: str | None) -> dict:
    """A host's ROS environment: loopback-range automatic discovery plus ``peer`` as static peer."""
    env = dict(base, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.pop("ROS_STATIC_PEERS", None)
    if peer is not None:
        env["ROS_STATIC_PEERS"] = peer
    return env


def run_probe_pair(hosts, env_a: dict, env_b: dict, out: pathlib.Path, timeout_s: float):
    """Publisher on host A, subscriber on host B, capture on B's veth end; returns their reports."""
    out.mkdir(parents=True, exist_ok=True)
    capture = hosts.b.capture(out / "veth_b.json")
    pub = hosts.a.popen([sys.executable, PROBE, "publish", str(out / "pub.json"), "--count", str(PROBE_COUNT),
                         "--timeout", str(timeout_s)], env=env_a, log_path=out / "pub.log")
    sub = hosts.b.popen([sys.executable, PROBE, "subscribe", str(out / "sub.json"), "--count", str(PROBE_COUNT),
                         "--timeout", str(timeout_s)], env=env_b, log_path=out / "sub.log")
    for proc, name in ((pub, "pub"), (sub, "sub")):
        proc.wait(timeout=timeout_s + PROCESS_SLACK_S)
        assert proc.returncode == 0, (out / f"{name}.log").read_text()[-2000:]
    traffic = capture.stop()
    return json.loads((out / "pub.json").read_text()), json.loads((out / "sub.json").read_text()), traffic


def test_hosts_hold_only_loopback_and_the_veth_and_are_removed():
    machine_id = pathlib.Path("/etc/machine-id").read_text()
    pair = make_hosts()
    try:
        for host, other in ((pair.a, pair.b), (pair.b, pair.a)):
            assert set(host.links()) == {"lo", host.iface}
            routes = host.routes()
            assert not any(r["dst"] == "default" for r in routes), routes
            main = [r["dst"] for r in routes if r.get("table", "main") == "main"]
            assert main == ["10.231.0.0/30"], routes  # nothing routes beyond the pair
            connect = f"import socket; s = socket.create_connection(('{other.address}', 9), timeout=2)"
            ping = host.run([sys.executable, "-c", connect])
            assert "Connection refused" in ping.stderr, ping.stderr  # the other host answers (RST): link is up
            identity = host.run(["sh", "-c", "hostname; cat /etc/machine-id"]).stdout.split()
            assert identity == [host.hostname, host.machine_id]
        assert pair.exists()
    finally:
        pair.close()
    assert not pair.exists()
    assert pathlib.Path("/etc/machine-id").read_text() == machine_id  # the hosts' own stayed theirs


def test_point_cloud_crosses_the_veth_with_static_peers(hosts, ros_env, tmp_path):
    env_a = discovery_env(ros_env, peer=hosts.b.address)
    env_b = discovery_env(ros_env, peer=hosts.a.address)
    pub, sub, traffic = run_probe_pair(hosts, env_a, env_b, tmp_path, CONNECT_TIMEOUT_S)

    assert pub["matched"] and pub["acked"], (pub, sub, traffic)
    assert sub["complete"], (sub, traffic)
    expected = [dds_probe.digest(dds_probe.probe_points(i).tobytes()) for i in range(PROBE_COUNT)]
    assert [m["digest"] for m in sub["received"]] == expected == pub["digests"]
    h, w = dds_probe.CLOUD_HW
    for i, m in enumerate(sub["received"]):
        assert (m["frame_id"], m["height"], m["width"], m["point_step"], m["fields"]) == \
            (f"probe_{i}", h, w, 12, ["x", "y", "z"])

    a_to_b, b_to_a = f"{hosts.a.address}->{hosts.b.address}", f"{hosts.b.address}->{hosts.a.address}"
    assert traffic["capture_drops"] == 0, traffic
    assert set(traffic["udp_bytes"]) == {a_to_b, b_to_a}, traffic  # unicast between the two hosts only
    assert traffic["udp_bytes"][a_to_b] >= PROBE_COUNT * h * w * 12, traffic  # the clouds went over the veth
    # No multicast at all, no IP broadcast (the only broadcast frames are ARP: the kernel resolving
    # the peer's MAC address), no IPv6.
    for kind in ("multicast_frames", "ipv4_multicast", "ipv4_broadcast", "ipv6"):
        assert traffic[kind] == 0, (kind, traffic)


def test_without_static_peers_the_hosts_never_meet(hosts, ros_env, tmp_path):
    env_a = discovery_env(ros_env, peer=None)
    env_b = discovery_env(ros_env, peer=None)
    pub, sub, traffic = run_probe_pair(hosts, env_a, env_b, tmp_path, NO_PEER_WINDOW_S)

    assert not pub["matched"] and pub["published"] == 0, pub
    assert sub["received"] == [] and sub["publishers_seen"] == 0, sub
    assert traffic["capture_drops"] == 0 and traffic["udp_packets"] == 0, traffic  # not one datagram to the other host
    assert traffic["multicast_frames"] == 0 and traffic["ipv6"] == 0, traffic


# ---------------------------------------------------------------------- the pipeline on two hosts

FRAMES, KEYFRAME_EVERY, CHUNK, OVERLAP = 60, 2, 10, 3
EXPECTED_CHUNKS = 4  # 30 keyframes: chunks start at keyframes 0, 7, 14, 21
REPLAY_TIMEOUT_S = 300.0
PLAY_RATE = 0.0  # as fast as the pipeline keeps up without dropping
INFERENCE_PARAMS = {"chunk_size": CHUNK, "overlap": OVERLAP}
DRIVER = str(pathlib.Path(netns_hosts.__file__).resolve().parent / "two_host_replay.py")


@pytest.fixture(scope="module")
def synth_bag(tmp_path_factory) -> pathlib.Path:
    """A synthetic TUM-layout bag without ground truth (the comparison needs no evaluation)."""
    from g3t_ros.cli import main
    from g3t_ros.io.convert import convert_tum_folder

    folder = tmp_path_factory.mktemp("two_hosts_synth") / "g3t_synth_fr1"  # fr1: the rendering intrinsics
    assert main(["synth", str(folder), "--frames", str(FRAMES), "--no-bag"]) == 0
    (folder / "groundtruth.txt").unlink()
    return convert_tum_folder(folder, folder.parent / "g3t_synth_fr1.bag")


def run_replay(hosts, bag: pathlib.Path, out: pathlib.Path, env_a: dict, mapper_on_b: bool) -> dict:
    """``g3t replay`` on host A; the mapper on host B when ``mapper_on_b`` (else on A too)."""
    spec = {"bag": str(bag), "out": str(out / "run"),
            "replay_kwargs": {"timeout_s": REPLAY_TIMEOUT_S, "rate": PLAY_RATE,
                              "inference_params": dict(INFERENCE_PARAMS, keyframe_every=KEYFRAME_EVERY)},
            "mapper_host": None}
    if mapper_on_b:
        b = hosts.b
        spec["mapper_host"] = {"netns": b.netns, "hostname": b.hostname, "iface": b.iface, "address": b.address,
                               "machine_id": b.machine_id, "peer": hosts.a.address}
    out.mkdir(parents=True)
    (out / "spec.json").write_text(json.dumps(spec))
    proc = hosts.a.popen([sys.executable, DRIVER, str(out / "spec.json")], env=env_a, log_path=out / "driver.log")
    try:
        proc.wait(timeout=REPLAY_TIMEOUT_S + PROCESS_SLACK_S)
    finally:
        hosts.a.stop_processes()
    assert proc.returncode == 0, (out / "driver.log").read_text()[-3000:]
    return json.loads((out / "run" / "metrics.json").read_text())


def chunk_clouds(recording: pathlib.Path) -> list[bytes]:
    """The data of every /g3t/chunk/points message a replay recorded, in order."""
    from rosbags.highlevel import AnyReader

    from g3t_ros.io.bag_layout import ROS2, typestore

    with AnyReader([recording], default_typestore=typestore(ROS2)) as reader:
        conns = [c for c in reader.connections if c.topic == "/g3t/chunk/points"]
        return [bytes(reader.deserialize(raw, c.msgtype).data) for c, _, raw in reader.messages(connections=conns)]


def test_mapper_on_another_host_gives_the_single_host_map_and_trajectory(hosts, synth_bag, ros_env, tmp_path):
    from g3t_ros.io.ply import read_ply
    from g3t_ros.io.trajectory import read_tum_trajectory

    single = run_replay(hosts, synth_bag, tmp_path / "single", discovery_env(ros_env, peer=None), mapper_on_b=False)
    capture = hosts.b.capture(tmp_path / "veth_b.json")
    two = run_replay(hosts, synth_bag, tmp_path / "two", discovery_env(ros_env, peer=hosts.b.address),
                     mapper_on_b=True)
    traffic = capture.stop()

    runs = {name: tmp_path / name / "run" for name in ("single", "two")}
    clouds = {name: chunk_clouds(run / "recording") for name, run in runs.items()}
    for name, metrics in (("single", single), ("two", two)):
        # (The replay's last inference status can predate the final chunk: chunks are counted in
        # the recording; the drop / pairing counters can only lag, never grow, that way.)
        inf, mapper = metrics["inference"], metrics["mapper"]
        for counter in ("frames_dropped", "images_without_depth", "images_without_imu", "pairing_timeouts",
                        "worker_errors"):
            assert inf[counter] == 0, (name, counter, inf)
        assert len(clouds[name]) == mapper["chunks_mapped"] == EXPECTED_CHUNKS, (name, mapper)
    # Two runs of the same bag: equal within float32 noise (each run's threads may order work differently).
    for got, want in zip(clouds["two"], clouds["single"]):
        assert len(got) == len(want), "the inference node made different chunks from the same bag"
        np.testing.assert_allclose(np.frombuffer(got, np.float32), np.frombuffer(want, np.float32),
                                   rtol=1e-5, atol=1e-6, equal_nan=True)
    traj = {name: read_tum_trajectory(run / "trajectory.txt") for name, run in runs.items()}
    assert len(traj["single"].stamps_ns) == FRAMES // KEYFRAME_EVERY
    np.testing.assert_array_equal(traj["two"].stamps_ns, traj["single"].stamps_ns)
    np.testing.assert_allclose(traj["two"].T_world_cam, traj["single"].T_world_cam, rtol=0, atol=1e-6)
    maps = {name: read_ply(run / "map.ply") for name, run in runs.items()}
    assert len(maps["single"][0]) > 10_000 and len(maps["two"][0]) == len(maps["single"][0])
    np.testing.assert_allclose(maps["two"][0], maps["single"][0], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(maps["two"][1], maps["single"][1])

    # The chunks went from host A to host B over the veth, by unicast only.
    a_to_b, b_to_a = f"{hosts.a.address}->{hosts.b.address}", f"{hosts.b.address}->{hosts.a.address}"
    assert traffic["capture_drops"] == 0, traffic
    assert set(traffic["udp_bytes"]) == {a_to_b, b_to_a}, traffic
    assert traffic["udp_bytes"][a_to_b] >= sum(map(len, clouds["two"])), traffic
    for kind in ("multicast_frames", "ipv4_multicast", "ipv4_broadcast", "ipv6"):
        assert traffic[kind] == 0, (kind, traffic)
