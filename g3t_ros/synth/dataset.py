"""The synthetic sequence on disk: a TUM RGB-D folder plus, optionally, a bag in the TUM layout.

The bag goes inside the folder as ``<name>.bag`` (ROS 1) or ``<name>_ros2/`` (ROS 2); the default
name's ``fr1`` tells readers to use the freiburg1 intrinsics the scene is rendered with.
"""
from __future__ import annotations

import pathlib
import shutil
from dataclasses import dataclass

from g3t_ros.io.bag_layout import ROS1
from g3t_ros.io.convert import convert_tum_folder
from g3t_ros.synth.config import SynthConfig
from g3t_ros.synth.sequence import render_sequence
from g3t_ros.synth.tum_writer import write_tum_folder

DEFAULT_NAME = "g3t_synth_fr1"


@dataclass(frozen=True)
class SyntheticDataset:
    folder: pathlib.Path
    bag: pathlib.Path | None
    frames: int


def bag_path(folder: pathlib.Path, name: str = DEFAULT_NAME, fmt: str = ROS1) -> pathlib.Path:
    return folder / (f"{name}.bag" if fmt == ROS1 else f"{name}_ros2")


def write_dataset(out: str | pathlib.Path, config: SynthConfig | None = None, *,
                  bag_name: str | None = DEFAULT_NAME, fmt: str = ROS1) -> SyntheticDataset:
    """Render ``config`` (default: the built-in sequence) into the TUM folder ``out`` and, unless
    ``bag_name`` is None, convert it to a bag beside the images (replacing the bag of an earlier
    run).  Raises OSError, InputError or ValueError."""
    if bag_name is not None and (not bag_name or pathlib.Path(bag_name).name != bag_name or bag_name in (".", "..")):
        raise ValueError(f"the bag name must be a plain file name, got {bag_name!r}")
    seq = render_sequence(config or SynthConfig())
    folder = write_tum_folder(seq, out)
    if bag_name is None:
        return SyntheticDataset(folder, None, len(seq))
    bag = bag_path(folder, bag_name, fmt)
    if bag.is_dir():  # the bag writers refuse to overwrite
        shutil.rmtree(bag)
    elif bag.exists():
        bag.unlink()
    convert_tum_folder(folder, bag, fmt=fmt, intrinsics=seq.K)
    return SyntheticDataset(folder, bag, len(seq))
