"""Parameters as ``ros2 param`` sees them, on the node executables over DDS (SetParameters,
GetParameters and DescribeParameters service calls from another process, what ``ros2 param
set / get / describe`` send): read-only parameters refuse a set, live ones are checked and
applied, the shipped config applies in a namespace, and backend options are declared
parameters whose bad values stop the node with one line."""
from __future__ import annotations

import pathlib
import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

pytestmark = pytest.mark.ros

BIN = pathlib.Path(sys.executable).parent
CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config" / "g3t.yaml"


def _node(exe: str, env: dict, tmp_path: pathlib.Path, *ros_args: str) -> subprocess.Popen:
    log = open(tmp_path / f"{exe}.log", "w")
    return subprocess.Popen([str(BIN / exe), "--ros-args", "--params-file", str(CONFIG), *ros_args],
                            env=dict(env, PYTHONUNBUFFERED="1"), stdout=log, stderr=subprocess.STDOUT)


def _call(node, srv_type, name: str, request, procs):
    import ros_helpers as rh

    client = node.create_client(srv_type, name)
    rh.spin_until(node, client.service_is_ready, 30, f"service {name}", procs)
    future = client.call_async(request)
    rh.spin_until(node, future.done, 30, f"{name} to answer", procs)
    return future.result()


def _set(node, fqn: str, procs, atomically: bool = False, **values):
    """SetParameters (one result per parameter, as ``ros2 param set``), or SetParametersAtomically."""
    from rcl_interfaces.srv import SetParameters, SetParametersAtomically
    from rclpy.parameter import Parameter

    srv, name = (SetParametersAtomically, "set_parameters_atomically") if atomically else (SetParameters,
                                                                                           "set_parameters")
    request = srv.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    response = _call(node, srv, f"{fqn}/{name}", request, procs)
    return [response.result] if atomically else response.results


def _get(node, fqn: str, procs, *names: str) -> list:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    values = _call(node, GetParameters, f"{fqn}/get_parameters", GetParameters.Request(names=list(names)), procs)
    return [parameter_value_to_python(v) for v in values.values]


def test_read_only_parameters_refuse_a_set_and_live_ones_are_checked_then_applied(ros_env, tmp_path):
    """The mapper in a namespace with the shipped config: voxel_size (read-only) refuses a set
    and keeps its value; map_every takes 3, refuses 0 with the reason (and keeps 3); an atomic
    request with one bad value changes none of its values."""
    import rclpy
    from rcl_interfaces.srv import DescribeParameters

    mapper = _node("mapper_node", ros_env, tmp_path, "-r", "__ns:=/robot1", "-p", f"save_dir:={tmp_path}")
    rclpy.init()
    node = rclpy.create_node("param_client")
    try:
        fqn = "/robot1/mapper_node"
        (result,) = _set(node, fqn, [mapper], voxel_size=0.05)
        assert not result.successful and "read-only" in result.reason
        assert _get(node, fqn, [mapper], "voxel_size") == [0.02]
        (result,) = _set(node, fqn, [mapper], map_every=3)
        assert result.successful
        assert _get(node, fqn, [mapper], "map_every") == [3]
        (result,) = _set(node, fqn, [mapper], map_every=0)
        assert not result.successful and "map_every=0 must be >= 1" in result.reason
        (result,) = _set(node, fqn, [mapper], atomically=True, save_dir=str(tmp_path / "elsewhere"), map_every=-2)
        assert not result.successful and "map_every=-2 must be >= 1" in result.reason
        assert _get(node, fqn, [mapper], "map_every", "save_dir") == [3, str(tmp_path)]
        described = _call(node, DescribeParameters, f"{fqn}/describe_parameters",
                          DescribeParameters.Request(names=["voxel_size", "map_every"]), [mapper]).descriptors
        assert [d.read_only for d in described] == [True, False]
        assert "Voxel edge" in described[0].description
        assert mapper.poll() is None
    finally:
        node.destroy_node()
        rclpy.shutdown()
        mapper.terminate()
        mapper.wait(10)
    log = (tmp_path / "mapper_node.log").read_text()
    assert log.count("publishes no TF") == 1  # tf2_ros is not on PyPI: said once, at start


def test_backend_options_are_parameters_and_bad_ones_stop_the_node_naming_each(ros_env, tmp_path):
    import rclpy

    inference = _node("inference_node", ros_env, tmp_path, "-r", "__ns:=/robot2", "-p", "rgbd.ransac_iters:=250",
                      "-p", "chunk_size:=12")
    rclpy.init()
    node = rclpy.create_node("param_client")
    try:
        fqn = "/robot2/inference_node"
        assert _get(node, fqn, [inference], "rgbd.ransac_iters", "rgbd.dense", "chunk_size", "overlap") == \
            [250, "auto", 12, 7]  # the shipped config's values in /robot2, the command line's on top
        (result,) = _set(node, fqn, [inference], **{"rgbd.ransac_iters": 300})
        assert not result.successful and "read-only" in result.reason
    finally:
        node.destroy_node()
        rclpy.shutdown()
        inference.terminate()
        inference.wait(10)
    bad = subprocess.run([str(BIN / "inference_node"), "--ros-args", "--params-file", str(CONFIG),
                          "-p", "rgbd.min_inliers:=2", "-p", "rgbd.dense:=sometimes",
                          "-p", "backend_params:='{\"ransac_iter\": 50}'"],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    lines = [line for line in bad.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, bad.stderr
    assert "rgbd.min_inliers=2 must be >= 4" in lines[0] and "rgbd.dense='sometimes' must be one of" in lines[0]
    assert "ransac_iter (did you mean ransac_iters?)" in lines[0]
