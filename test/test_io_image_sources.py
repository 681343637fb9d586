"""Image folders and videos as sources (real TUM frames): stamps, every n-th frame, bad input,
and ``g3t map`` over them with the g3t backend (tiny random weights) as the published G3T-Long
runs: every frame used, gravity-aligned (Sim_y(3)) chunks, map.ply + trajectory.txt + report."""
from __future__ import annotations

import json
import logging
import shutil

import cv2
import numpy as np
import pytest
import torch

from g3t_ros.cli import build_parser
from g3t_ros.cli import main as g3t
from g3t_ros.io.errors import MediaError, SourceNotFoundError
from g3t_ros.io.image_sources import read_image_folder, read_rgb, read_video
from g3t_ros.io.sources import open_sequence, source_kind
from g3t_ros.io.trajectory import read_tum_trajectory, seconds_to_ns
from g3t_ros.model.factory import build_model

FPS = 10.0


@pytest.fixture(scope="module")
def tum_files(tum_rpy):
    return sorted((tum_rpy / "rgb").glob("*.png"))[:12]


@pytest.fixture(scope="module")
def media(tum_files, tmp_path_factory):
    root = tmp_path_factory.mktemp("media")
    named, plain = root / "tum_names", root / "plain_names"
    named.mkdir()
    plain.mkdir()
    for i, path in enumerate(tum_files):
        shutil.copy(path, named / path.name)
        shutil.copy(path, plain / f"frame_{i:03d}.png")
    video = root / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (640, 480))
    for path in tum_files:
        writer.write(cv2.imread(str(path)))
    writer.release()
    torch.manual_seed(0)
    checkpoint = root / "g3t.pt"
    torch.save(build_model("g3t", "tiny").state_dict(), checkpoint)
    return {"named": named, "plain": plain, "video": video, "checkpoint": checkpoint}


def test_image_folder_frames_and_stamps(media, tum_files):
    assert source_kind(media["named"]) == "images" and source_kind(media["video"]) == "video"
    frames = list(open_sequence(media["named"]))
    assert [f.stamp_ns for f in frames] == [seconds_to_ns(p.stem) for p in tum_files]
    for frame, path in zip(frames, tum_files):
        np.testing.assert_array_equal(frame.rgb, read_rgb(path))
        assert frame.depth is None and frame.accel is None and frame.K is None
    every = list(read_image_folder(media["plain"], every=5))       # names that are not times: index seconds
    assert [f.stamp_ns for f in every] == [0, 5_000_000_000, 10_000_000_000]
    np.testing.assert_array_equal(every[1].rgb, read_rgb(tum_files[5]))


def test_video_every_nth_frame(media, tum_files):
    frames = list(open_sequence(media["video"], every=5))
    assert [f.stamp_ns for f in frames] == [int(round(i / FPS * 1e9)) for i in (0, 5, 10)]
    for frame, i in zip(frames, (0, 5, 10)):
        assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
        assert np.abs(frame.rgb.astype(float) - read_rgb(tum_files[i])).mean() < 6.0  # MJPG is lossy
    assert len(list(read_video(media["video"], every=1))) == len(tum_files)


def test_bad_media(media, tmp_path, caplog):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceNotFoundError, match="a folder of images"):
        source_kind(tmp_path / "empty")
    (tmp_path / "broken.mp4").write_text("not a video")
    with pytest.raises(MediaError, match="cannot open or decode this video"):
        open_sequence(tmp_path / "broken.mp4")
    with pytest.raises(SourceNotFoundError):
        read_video(tmp_path / "missing.mp4")
    with pytest.raises(MediaError, match="no image files"):
        read_image_folder(tmp_path / "empty")
    mixed = tmp_path / "mixed"
    shutil.copytree(media["plain"], mixed)
    (mixed / "frame_004.png").write_bytes(b"truncated")
    with caplog.at_level(logging.WARNING):
        frames = list(read_image_folder(mixed))
    assert len(frames) == 11 and "frame_004.png: unreadable image" in caplog.text


def run_map(sequence, out, *extra) -> int:
    return g3t(["map", str(sequence), "--out", str(out), *map(str, extra)])


def test_map_defaults_for_media_are_g3t_long():
    from g3t_ros.cli.map import configs

    args = build_parser().parse_args(["map", "clip.mp4", "--out", "x"])
    choice, pipeline, _ = configs(args, media=True)
    assert (choice.backend, pipeline.chunk_size, pipeline.overlap, pipeline.loop_chunk_size) == ("g3t", 25, 7, 3)
    assert (pipeline.keyframe_every, args.every) == (1, None)  # every frame read (a video's every 5th)
    assert configs(args, media=False)[0].backend == "rgbd"
    args = build_parser().parse_args(["map", "clip.mp4", "--out", "x", "--backend", "vggt", "--keyframe-every", "2"])
    choice, pipeline, _ = configs(args, media=True)
    assert (choice.backend, pipeline.keyframe_every) == ("vggt", 2)


@pytest.mark.parametrize("source, extra, keyframes", [("named", (), 12), ("video", ("--every", "2"), 6)])
def test_map_over_images_and_video(media, tmp_path, source, extra, keyframes):
    out = tmp_path / "run"
    params = json.dumps({"checkpoint": str(media["checkpoint"]), "size": "tiny", "device": "cpu"})
    assert run_map(media[source], out, "--backend-params", params, "--chunk-size", "5", "--overlap", "2",
                   "--no-loops", *extra) == 0
    summary = json.loads((out / "chunks.json").read_text())
    assert summary["pipeline"]["keyframes"] == summary["pipeline"]["frames_in"] == keyframes
    assert all(c["frame"] == "gravity" and c["info"]["backend"] == "g3t" for c in summary["chunks"])
    assert summary["stats"]["group"] == "simy3"
    traj = read_tum_trajectory(out / "trajectory.txt")
    assert len(traj.stamps_ns) == keyframes
    assert (out / "map.ply").is_file()
    assert g3t(["report", str(out)]) == 0
    assert (out / "report.md").is_file()


def test_map_bad_options_are_one_line(media, tum_rpy, tmp_path, capsys):
    assert run_map(media["named"], tmp_path / "run") == 2
    assert "needs a checkpoint" in capsys.readouterr().err
    assert run_map(tum_rpy, tmp_path / "run", "--every", "2") == 2
    assert "--every applies to image folders and videos" in capsys.readouterr().err
    assert run_map(media["video"], tmp_path / "run", "--every", "0") == 2
    assert "every must be >= 1" in capsys.readouterr().err
