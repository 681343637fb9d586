"""The real freiburg1_rpy excerpt, converted to a TUM-layout ROS 1 bag, replayed through both nodes
over DDS, is as accurate as the offline ``g3t map`` run on the same bag (APE_t at most 10 % + 2 mm
worse: the chunks cross DDS at transport stride 4 in float32, and a registration at the inlier
threshold may go either way, which moves a run by up to about 30 % on this excerpt).

The excerpt holds every third frame (10 Hz); a keyframe every 2nd image keeps the rgbd odometry
tracking through the fast rotations and gives ~100 poses, several chunks and loop chunks."""
from __future__ import annotations

import json

import pytest

pytest.importorskip("rclpy")

pytestmark = [pytest.mark.ros, pytest.mark.slow]
KEYFRAME_EVERY = 2


def test_replay_matches_the_offline_mapper_on_real_tum_data(tum_rpy, ros_env, tmp_path):
    from g3t_ros.cli import main as g3t
    from g3t_ros.io.convert import convert_tum_folder
    from g3t_ros.ros.replay import replay

    bag = convert_tum_folder(tum_rpy, tmp_path / "rgbd_dataset_freiburg1_rpy.bag")
    assert g3t(["map", str(bag), "--out", str(tmp_path / "offline"), "--keyframe-every", str(KEYFRAME_EVERY)]) == 0
    offline = json.loads((tmp_path / "offline" / "metrics.json").read_text())

    lines: list[str] = []
    metrics = replay(bag, tmp_path / "replay", inference_params={"keyframe_every": KEYFRAME_EVERY}, log=lines.append,
                     timeout_s=600)
    online = metrics["eval"]
    inf = metrics["inference"]
    for counter in ("frames_dropped", "images_without_depth", "images_without_imu", "pairing_timeouts"):
        assert inf[counter] == 0, (counter, inf)
    # The node pairs depth and IMU itself; a frame whose registration sits at the inlier
    # threshold may be kept in one run and skipped in the other.
    assert abs(online["pairs"] - offline["pairs"]) <= 2 and offline["pairs"] > 80, (online, offline)
    assert metrics["inference"]["loop_chunks_published"] > 0
    assert online["APE_t"] <= 1.1 * offline["APE_t"] + 0.002, (online["APE_t"], offline["APE_t"])
    assert online["APE_t"] < 0.1, online  # and both are sensible on this 10 Hz excerpt
