"""Section 6 on real data: the whole TUM freiburg1_rpy excerpt (every 3rd frame, ~10 Hz) mapped
by ``g3t map`` with the rgbd backend, keyframe every 2nd frame, loops on, the accelerometer
rotation from ``g3t calibrate-imu`` (fitted on the first half) passed through
``--backend-params``, chunk alignments translated by the shared cameras (``--align-translation
cameras``: the camera mostly rotates in place, and chunks' gravity estimates differ by 1-4 deg).
Targets: APE_t <= 0.03 m and delta_y <= 0.015 m over every keyframe (Sim(3) alignment, as
``evo_ape -as``)."""
from __future__ import annotations

import json

import pytest

from g3t_ros.cli import main

pytestmark = pytest.mark.slow


def test_whole_sequence_meets_the_accuracy_targets(tum_rpy, tmp_path, capsys):
    imu = tmp_path / "imu.yaml"
    assert main(["calibrate-imu", str(tum_rpy), "--out", str(imu)]) == 0
    out = tmp_path / "map"
    assert main(["map", str(tum_rpy), "--out", str(out), "--keyframe-every", "2",
                 "--backend-params", str(imu), "--align-translation", "cameras"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    chunks = metrics["chunk_poses"]
    print(f"APE_t {metrics['APE_t']:.4f} m, APE_R {metrics['APE_R']:.2f} deg, delta_y {metrics['delta_y']:.4f} m "
          f"over {metrics['pairs']} keyframes; chunk poses APE_t {chunks['APE_t']:.4f} m, "
          f"delta_y {chunks['delta_y']:.4f} m over {chunks['pairs']} chunks")
    assert metrics["pairs"] >= 110  # every keyframe but those the backend could not track
    assert metrics["APE_t"] <= 0.03
    assert metrics["delta_y"] <= 0.015
