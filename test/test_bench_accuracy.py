"""``g3t bench accuracy``: start offsets and keyframe intervals as distributions over runs."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from g3t_ros.bench.accuracy import distribution, report, start_offsets, summarise
from g3t_ros.bench.realism import compare, side
from g3t_ros.cli import main
from g3t_ros.synth import SynthConfig, render_sequence, write_tum_folder


def test_start_offsets_are_numbers_and_ranges():
    assert start_offsets("3") == [3] and start_offsets("0-5") == [0, 1, 2, 3, 4, 5]
    for bad in ("x", "5-2", "-1", "1-"):
        with pytest.raises(argparse.ArgumentTypeError):
            start_offsets(bad)


def _run(start: int, interval: float, ape_t: float, turn_deg: float = 100.0) -> dict:
    """A run whose every stage's RMSE is ``ape_t`` and whose chunks turn ``turn_deg``."""
    stage = {"rmse": ape_t}
    budget = {"tracking": {"translation_m": stage, "rotation_deg": stage, "chunk_translation_rmse_median_m": ape_t},
              "gravity": {"chunk_frame_deg": stage},
              "alignment": {"sequential": {"tilt_deg": stage, "translation_m": stage}},
              "motion": {"chunk_rotation_deg": {"mean": turn_deg}, "chunk_distance_m": {"mean": 0.4}}}
    return {"start": start, "keyframe_interval_s": interval, "APE_t_se3": ape_t, "APE_t_sim3": ape_t / 2,
            "delta_y_se3": ape_t / 4, "delta_y_sim3": ape_t / 8, "budget": budget}


def test_the_distribution_of_runs_by_interval_and_overall():
    runs = [_run(0, 0.1, 0.02), _run(1, 0.1, 0.04), _run(0, 0.3, 0.03)]
    d = distribution(runs)
    assert d["runs"] == 3 and d["APE_t_se3"]["mean"] == pytest.approx(0.03)
    assert d["APE_t_se3"]["std"] == pytest.approx(np.std([0.02, 0.04, 0.03]))
    assert (d["APE_t_se3"]["min"], d["APE_t_se3"]["max"]) == (0.02, 0.04)
    assert d["delta_y_sim3"]["max"] == pytest.approx(0.005)
    assert d["worst_run"]["start"] == 1 and d["worst_run"]["tracking_translation_rmse_m"] == 0.04
    s = summarise(runs)
    assert list(s["by_keyframe_interval"]) == ["0.1", "0.3"] and s["starts"] == [0, 1]
    assert s["by_keyframe_interval"]["0.3"]["APE_t_se3"]["mean"] == 0.03
    text = report({"seq": s, "workers": 2, "wall_s": 1.0})
    assert "40.0" in text and "worst run of all (start 1, 0.1 s" in text


def test_bad_options_are_clear_errors(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "accuracy", "--keyframe-intervals", "0"])
    assert "keyframe interval" in capsys.readouterr().err
    for argv, text in ((["--seeds", "1"], "--synth-kinect"), (["--workers", "0"], "--workers"),
                       (["--synth-kinect", "--seeds", "-1"], "--seeds must be"),
                       (["--keyframe-every", "2", "--keyframe-intervals", "0.1"], "exclude")):
        with pytest.raises(SystemExit, match=text):
            main(["bench", "accuracy", *argv])


def test_runs_at_start_offsets_on_two_processes(tmp_path, capsys):
    seq = render_sequence(SynthConfig(frames=40, fps=10.0, seed=1, width=160, height=120, texels_per_m=80.0))
    folder = write_tum_folder(seq, tmp_path / "g3t_synth")
    assert main(["bench", "accuracy", str(folder), "--starts", "0-1", "--keyframe-intervals", "0.2", "--workers", "2",
                 "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)["g3t_synth"]
    runs = figures["runs"]
    assert [r["start"] for r in runs] == [0, 1] and figures["overall"]["runs"] == 2
    assert [r["first_stamp_ns"] for r in runs] == seq.stamps_ns[:2].tolist()  # the first frame skipped
    assert all(r["camera"] == "g3t_synth" and r["APE_t_se3"] < 0.05 for r in runs)
    assert figures["overall"]["APE_t_se3"]["max"] == max(r["APE_t_se3"] for r in runs)


def test_realism_compares_the_stages_per_100_degrees():
    """Real chunks turn 200 deg with 1 deg errors, synthetic ones 100 deg with 1.2 and 3 deg."""
    real = side([_run(0, 0.15, 1.0, 200.0), _run(1, 0.15, 1.0, 200.0)])
    assert real["per_100_deg"]["tracking_rotation_deg"] == pytest.approx(0.5)
    assert real["per_100_deg"]["tracking_translation_mm"] == pytest.approx(500.0)
    synth = side([_run(0, 0.15, 1.2), _run(0, 0.15, 3.0)])  # mean of the per-run values: 2.1 per 100 deg
    c = compare(real, synth)
    assert c["chunk_frame_gravity_deg"]["ratio"] == pytest.approx(2.1 / 0.5)
    assert not c["chunk_frame_gravity_deg"]["matches"]
    assert compare(real, side([_run(0, 0.15, 0.9)]))["alignment_tilt_deg"]["matches"]  # 0.9 / 0.5: within 2x
