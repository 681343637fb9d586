"""The Fast DDS profile g3t_ros processes use by default (``fastdds.xml`` beside this module).

Fast DDS reads its profiles once per process, when the first participant is made, from the file
named by ``FASTDDS_DEFAULT_PROFILES_FILE`` (legacy: ``FASTRTPS_DEFAULT_PROFILES_FILE``) and from
``DEFAULT_FASTDDS_PROFILES.xml`` in the working directory.  ``use_default_profile()`` points the
variable at ours unless the user has chosen profiles in either way; the executables call it
before ``rclpy.init``, and child processes inherit it.
"""
from __future__ import annotations

import os
import pathlib

PROFILE_PATH = pathlib.Path(__file__).with_name("fastdds.xml")
PROFILE_VARS = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")
CWD_PROFILE = "DEFAULT_FASTDDS_PROFILES.xml"


def user_profile() -> str | None:
    """The user's own Fast DDS profiles (a variable's file, or the working directory's), or None."""
    for name in PROFILE_VARS:
        if os.environ.get(name):
            return os.environ[name]
    cwd_file = pathlib.Path.cwd() / CWD_PROFILE
    return str(cwd_file) if cwd_file.is_file() else None


def use_default_profile() -> str | None:
    """Make this process (and the processes it starts) use ``PROFILE_PATH`` unless the user has
    profiles of their own; call before the first ``rclpy.init``.  Returns the file set, or None
    when the user's profiles are kept."""
    if user_profile() is not None:
        return None
    os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(PROFILE_PATH)
    return str(PROFILE_PATH)
