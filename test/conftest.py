"""Shared test setup.

Every ROS process started by the suite keeps DDS on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST) and gets a ROS_DOMAIN_ID of its own, so tests cannot hear each other.  This is set
here, for the tests only; the nodes never force it on users.  numpy runs without huge-page
advice, as in g3t_ros executables (g3t_ros.allocator).
"""
from __future__ import annotations

import itertools
import os
import pathlib

import pytest

from g3t_ros.allocator import ordinary_pages

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
ordinary_pages()  # the suite handles chunk-sized arrays as the executables do (and so do its children)

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"
TUM_RPY = SHARED / "data" / "tum" / "rgbd_dataset_freiburg1_rpy_every3"
TUM_PAIRS = SHARED / "data" / "tum" / "pairs"

# Domain ids 1..100 are valid for Fast DDS on loopback; offset by pid so parallel runs differ.
_domain_ids = itertools.count(1 + (os.getpid() % 50))


@pytest.fixture
def ros_domain_id(monkeypatch) -> int:
    """A fresh ROS_DOMAIN_ID for this test, exported to the environment of child processes."""
    domain_id = 1 + (next(_domain_ids) - 1) % 100
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    return domain_id


@pytest.fixture
def ros_env(ros_domain_id) -> dict:
    """Environment for child ROS processes: loopback discovery and this test's domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(ros_domain_id)
    return env


@pytest.fixture(scope="session")
def tum_rpy() -> pathlib.Path:
    """The real freiburg1_rpy excerpt in ../shared (present in CI)."""
    if not TUM_RPY.is_dir():
        pytest.skip(f"real TUM data not found at {TUM_RPY}")
    return TUM_RPY


@pytest.fixture(scope="session")
def tum_pairs() -> pathlib.Path:
    if not TUM_PAIRS.is_dir():
        pytest.skip(f"TUM pairs not found at {TUM_PAIRS}")
    return TUM_PAIRS


@pytest.fixture(scope="session")
def tum_bz2_bag(tum_rpy, tmp_path_factory) -> pathlib.Path:
    """The first 8 frames of the real sequence as an official-style ROS 1 bag with bz2 chunks
    (17 MB of messages in 10 chunks), by the project's writer."""
    from g3t_ros.io.convert import convert_tum_folder

    return convert_tum_folder(tum_rpy, tmp_path_factory.mktemp("bz2") / "fr1_bz2.bag", "ros1", compress=True,
                              max_frames=8)


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory) -> pathlib.Path:
    """Build this package with colcon into a fresh workspace once per session.

    Returns the install prefix of g3t_ros (``<ws>/install/g3t_ros``), laid out as ``ros2 run``
    expects.  The source is the repository's tracked and untracked-but-not-ignored files.
    """
    import shutil
    import subprocess
    import sys

    workspace = tmp_path_factory.mktemp("colcon_ws")
    source = workspace / "src" / "g3t_ros"
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO_ROOT,
        check=True, capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = REPO_ROOT / rel
        if src.is_file():
            (source / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, source / rel)
    colcon = pathlib.Path(sys.executable).parent / "colcon"
    env = dict(os.environ, PATH=f"{colcon.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    result = subprocess.run(
        [str(colcon), "build", "--base-paths", "src", "--build-base", "build",
         "--install-base", "install", "--event-handlers", "console_direct-"],
        cwd=workspace, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    return workspace / "install" / "g3t_ros"


@pytest.fixture(scope="session")
def install_env(colcon_install) -> dict:
    """Environment that makes the colcon install tree importable and discoverable (ament index)."""
    site = next(colcon_install.glob("lib/python3*/site-packages"))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH", "")]))
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(colcon_install), env.get("AMENT_PREFIX_PATH", "")]))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env
