"""Two sessions on real data (issue 27): freiburg1_rpy's first half mapped, then its second half with
``g3t map --prior-map``: the second session relocalises against the first and the two trajectories
together, under one alignment, score about as the whole sequence mapped in one go.

For each start s of 0-3 (frames skipped, as ``g3t bench accuracy`` starts): ``g3t map SEQ
--skip-frames s`` (whole), ``--skip-frames s --max-frames H`` (first session) and ``--skip-frames
s+H --prior-map FIRST`` (second), H half of what is left.  Asserted: every second session is
localised, and the mean over the starts of the two sessions' joint APE_t (Sim(3), ``g3t map``'s
alignment) is within 1.2x of the whole sequence's mean.
"""
from __future__ import annotations

import json
import pathlib
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

pytestmark = pytest.mark.slow

STARTS = (0, 1, 2, 3)


def _map(args: list[str]) -> int:
    from g3t_ros.cli import main

    return main(["map", *args])


def _runs(seq: pathlib.Path, out: pathlib.Path, start: int) -> dict:
    """The three g3t map runs of one start (in one worker process)."""
    frames = sum(1 for line in (seq / "rgb.txt").read_text().splitlines() if line and not line.startswith("#"))
    half = (frames - start) // 2
    runs = {"whole": ["--skip-frames", str(start)],
            "first": ["--skip-frames", str(start), "--max-frames", str(half)],
            "second": ["--skip-frames", str(start + half), "--prior-map", str(out / f"s{start}_first")]}
    for name, args in runs.items():
        assert _map([str(seq), "--out", str(out / f"s{start}_{name}"), *args]) == 0, (start, name)
    return {"start": start, "half": half}


def test_a_second_session_relocalises_and_keeps_the_accuracy_of_one_run(tum_rpy, tmp_path):
    from g3t_ros.eval.metrics import evaluate_trajectories
    from g3t_ros.io.trajectory import Trajectory, read_tum_trajectory

    with ProcessPoolExecutor(2) as pool:
        runs = list(pool.map(_runs, [tum_rpy] * len(STARTS), [tmp_path] * len(STARTS), STARTS))
    whole, joint, merges = [], [], []
    for run in runs:
        s = run["start"]
        gt = read_tum_trajectory(tmp_path / f"s{s}_whole" / "groundtruth.txt")
        whole.append(json.loads((tmp_path / f"s{s}_whole" / "metrics.json").read_text())["APE_t"])
        first, second = (read_tum_trajectory(tmp_path / f"s{s}_{n}" / "trajectory.txt") for n in ("first", "second"))
        both = Trajectory(np.concatenate([first.stamps_ns, second.stamps_ns]),
                          np.concatenate([first.T_world_cam, second.T_world_cam]))
        joint.append(evaluate_trajectories(both, gt, align="sim3")["APE_t"])
        merge = json.loads((tmp_path / f"s{s}_second" / "merge.json").read_text())
        merges.append(merge)
        print(f"start {s}: whole {whole[-1]:.4f} m, two sessions {joint[-1]:.4f} m; second session localised "
              f"{merge['localised']} at its keyframe {merge['robot']['merged_at_keyframe']} of "
              f"{merge['robot']['keyframes']}, {merge['matches']} matches, rejected {merge['rejected']}")
    print(f"mean over starts {STARTS}: whole {np.mean(whole):.4f} m, two sessions {np.mean(joint):.4f} m "
          f"({np.mean(joint) / np.mean(whole):.2f}x)")
    assert all(m["localised"] and m["T_prior_new"] is not None for m in merges)
    assert np.mean(joint) <= 1.2 * np.mean(whole)
    assert max(joint) < 0.045  # no start worse than the whole sequence's worst start by far (0.016-0.032 m)


def test_a_session_elsewhere_is_not_forced_into_the_prior_frame(tmp_path):
    """A later session in another room never relocalises: written in its own frame, reported so."""
    from g3t_ros.cli import main
    from g3t_ros.synth import SynthConfig
    from g3t_ros.synth.dataset import write_dataset

    small = dict(frames=90, width=160, height=120, texels_per_m=80.0)
    prior = write_dataset(tmp_path / "room_a", SynthConfig(seed=3, **small), bag_name=None).folder
    later = write_dataset(tmp_path / "room_b", SynthConfig(seed=6, **small), bag_name=None).folder
    assert main(["map", str(prior), "--out", str(tmp_path / "a")]) == 0
    assert main(["map", str(later), "--out", str(tmp_path / "b"), "--prior-map", str(tmp_path / "a")]) == 0
    merge = json.loads((tmp_path / "b" / "merge.json").read_text())
    assert merge["localised"] is False and merge["T_prior_new"] is None and merge["matches"] == 0
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["APE_t"] < 0.02  # mapped on its own
    assert main(["map", str(later), "--out", str(tmp_path / "c"), "--prior-map", str(tmp_path / "nothing")]) == 2
