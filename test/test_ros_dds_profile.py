"""The Fast DDS profile every g3t_ros process uses by default (g3t_ros.ros.dds_profile)."""
from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from g3t_ros.ros import dds_profile

NS = {"dds": "http://www.eprosima.com"}


@pytest.fixture
def no_user_profiles(monkeypatch, tmp_path):
    for name in dds_profile.PROFILE_VARS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)


def test_the_profile_is_used_unless_the_user_has_profiles(no_user_profiles, monkeypatch, tmp_path):
    assert dds_profile.use_default_profile() == str(dds_profile.PROFILE_PATH)
    assert os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] == str(dds_profile.PROFILE_PATH)
    monkeypatch.setenv("FASTDDS_DEFAULT_PROFILES_FILE", "/users/own.xml")
    assert dds_profile.use_default_profile() is None and os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] == "/users/own.xml"
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE")
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/users/legacy.xml")  # the legacy name counts too
    assert dds_profile.use_default_profile() is None and "FASTDDS_DEFAULT_PROFILES_FILE" not in os.environ
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE")
    (tmp_path / dds_profile.CWD_PROFILE).write_text("<dds/>")  # Fast DDS reads this one by itself
    assert dds_profile.use_default_profile() is None and "FASTDDS_DEFAULT_PROFILES_FILE" not in os.environ


def test_the_profile_gives_large_samples_room_and_repairs_fast():
    root = ET.parse(dds_profile.PROFILE_PATH).getroot()
    transports = {t.find("dds:transport_id", NS).text: t for t in root.iterfind(".//dds:transport_descriptor", NS)}
    shm = transports["g3t_shm"]
    assert shm.find("dds:type", NS).text == "SHM"
    assert int(shm.find("dds:segment_size", NS).text) >= 20 * 1_228_800  # 20 depth images of 640x480 in flight
    udp = transports["g3t_udp"]
    assert int(udp.find("dds:receiveBufferSize", NS).text) <= 4 * 2**20  # within this machine's rmem_max
    participant = root.find(".//dds:participant", NS)
    assert participant.get("is_default_profile") == "true"
    transports = [t.text for t in participant.iterfind(".//dds:userTransports/dds:transport_id", NS)]
    assert transports == ["g3t_shm", "g3t_udp"]
    assert not list(root.iter(f"{{{NS['dds']}}}metatrafficMulticastLocatorList"))  # no multicast of our own
    writer = root.find(".//dds:data_writer", NS)
    period = writer.find("dds:times/dds:heartbeat_period", NS)
    assert writer.get("is_default_profile") == "true"
    assert int(period.find("dds:sec", NS).text) + int(period.find("dds:nanosec", NS).text) * 1e-9 == 0.05


def test_fast_dds_loads_the_profile_without_complaint(no_user_profiles, ros_env):
    """A participant made with the profile: Fast DDS would print an XML error for anything it
    cannot parse, and its shared-memory segment takes the profile's size."""
    code = ("import glob, os, rclpy; from g3t_ros.ros.dds_profile import use_default_profile; use_default_profile(); "
            "before = set(glob.glob('/dev/shm/fastdds_*')); rclpy.init(); node = rclpy.create_node('profile_probe'); "
            "new = [p for p in set(glob.glob('/dev/shm/fastdds_*')) - before if not p.endswith('_el')]; "
            "print(max(os.path.getsize(p) for p in new))")
    env = {k: v for k, v in ros_env.items() if k not in dds_profile.PROFILE_VARS}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "Error" not in out.stderr and "error" not in out.stderr, out.stderr
    assert int(out.stdout.strip().splitlines()[-1]) >= 32 * 2**20
