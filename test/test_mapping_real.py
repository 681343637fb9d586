"""Section 6 on real data: the whole TUM freiburg1_rpy excerpt (every 3rd frame, ~10 Hz) mapped
by ``g3t map`` with its defaults: the rgbd backend with the freiburg1 camera preset its folder's
name selects (intrinsics, lens distortion, accelerometer mounting, rolling shutter), keyframes
every 0.15 s of stamps (every 2nd frame here), 25/7 chunks, loops, Sim_y(3).  Measured: APE_t
0.0169-0.0176 m, delta_y 0.0047-0.0056 m over every keyframe (Sim(3) alignment, as ``evo_ape
-as``); 0.014-0.024 m over 12 RANSAC draws of the same run, so the bounds here are loose and the
distribution over start offsets is test_rgbd_tum's."""
from __future__ import annotations

import json

import pytest

from g3t_ros.cli import main

pytestmark = pytest.mark.slow


def test_whole_sequence_with_the_defaults(tum_rpy, tmp_path, capsys):
    out = tmp_path / "map"
    assert main(["map", str(tum_rpy), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    chunks = metrics["chunk_poses"]
    print(f"APE_t {metrics['APE_t']:.4f} m, APE_R {metrics['APE_R']:.2f} deg, delta_y {metrics['delta_y']:.4f} m "
          f"over {metrics['pairs']} keyframes; chunk poses APE_t {chunks['APE_t']:.4f} m, "
          f"delta_y {chunks['delta_y']:.4f} m over {chunks['pairs']} chunks")
    summary = json.loads((out / "chunks.json").read_text())
    assert summary["camera"]["name"] == "freiburg1"
    assert metrics["pairs"] >= 110  # every keyframe but those the backend could not track
    assert metrics["APE_t"] <= 0.032
    assert metrics["delta_y"] <= 0.018
