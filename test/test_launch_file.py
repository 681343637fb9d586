"""launch/g3t.launch.py, read (launch and launch_ros do not install from PyPI, so it cannot run
here): a namespace argument that both nodes take, the TUM inputs as relative names (the ones the
node uses by default), and the frame prefix passed to both."""
from __future__ import annotations

import ast

from conftest import REPO_ROOT

from g3t_ros.ros.topics import TUM_INPUTS

LAUNCH = REPO_ROOT / "launch" / "g3t.launch.py"


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def test_the_launch_file_takes_a_namespace_for_both_nodes_and_relative_inputs():
    tree = ast.parse(LAUNCH.read_text())
    declared = {call.args[0].value for call in _calls(tree, "DeclareLaunchArgument")
                if isinstance(call.args[0], ast.Constant)}
    assert {"namespace", "frame_prefix", "params_file", "use_sim_time"} <= declared
    assert "for name, topic in TOPICS.items()" in LAUNCH.read_text()  # an argument per input
    topics = next(ast.literal_eval(n.value) for n in ast.walk(tree)
                  if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", None) == "TOPICS")
    assert topics == TUM_INPUTS and not any(t.startswith("/") for t in topics.values())
    nodes = _calls(tree, "Node")
    assert sorted(next(k.value.value for k in n.keywords if k.arg == "executable") for n in nodes) == [
        "inference_node", "mapper_node"]
    for node in nodes:
        namespace = next(k.value for k in node.keywords if k.arg == "namespace")
        assert ast.unparse(namespace) == "namespace"  # LaunchConfiguration("namespace")
    assert "frame_prefix" in ast.unparse(next(n for n in ast.walk(tree) if isinstance(n, ast.Assign)
                                              and getattr(n.targets[0], "id", None) == "common"))
