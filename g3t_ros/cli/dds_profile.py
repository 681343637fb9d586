"""``g3t dds-profile [--show]``: the Fast DDS profile g3t_ros processes use."""
from __future__ import annotations

from g3t_ros.ros.dds_profile import PROFILE_PATH


def add_arguments(parser) -> None:
    parser.add_argument("--show", action="store_true", help="print the profile itself instead of its path")


def run(args) -> int:
    """``g3t dds-profile [--show]``: the path of the profile (for a camera driver's
    ``FASTDDS_DEFAULT_PROFILES_FILE``), or its XML."""
    print(PROFILE_PATH.read_text() if args.show else PROFILE_PATH)
    return 0
