"""Run ``g3t_ros.ros.replay.replay`` with the mapper node on another (emulated) host.

``python test/two_host_replay.py SPEC.json`` runs on host A (see netns_hosts.py).  SPEC holds
``bag``, ``out``, ``replay_kwargs`` (keyword arguments of ``replay``) and ``mapper_host`` (a
``netns_hosts.Host`` as a dict, with ``peer``: the address the mapper's host takes as static
peer), or ``null`` to run the plain single-host replay.  The replay's own code path is used
unchanged; two seams are replaced:

* ``replay.node_command``: the mapper's command is wrapped to run on ``mapper_host``;
* ``player.BagPlayer.play``: after the last message it waits (bounded) until the inference node
  reports every image, depth image and IMU message as received, so that ``~/flush`` cannot
  overtake data still in flight (which makes the last chunk depend on timing).

Writes ``out/metrics.json`` (by ``replay``) and exits 0, or prints the error and exits 2.
"""
from __future__ import annotations

import json
import pathlib
import sys
import threading
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

DELIVERY_TIMEOUT_S = 60.0
STATUS_KEYS = {"image": "images_received", "depth": "depth_received", "imu": "imu_received"}


def input_counts(bag: pathlib.Path) -> dict[str, int]:
    """How many messages of each inference input the bag holds, keyed like the node's status."""
    from rosbags.highlevel import AnyReader

    from g3t_ros.ros.topics import TUM_BAG_TOPICS

    with AnyReader([bag]) as reader:
        sent: dict[str, int] = {}
        for c in reader.connections:
            sent[c.topic] = sent.get(c.topic, 0) + c.msgcount
    return {key: sent.get(TUM_BAG_TOPICS[name], 0) for name, key in STATUS_KEYS.items()}


class StatusWatch:
    """The inference node's latest /g3t/status, received on ``node`` (spun by the replay)."""

    def __init__(self, node):
        from std_msgs.msg import String

        from g3t_ros.ros.runtime import reliable_qos
        from g3t_ros.ros.topics import INFERENCE_STATUS

        self.status: dict = {}
        self._changed = threading.Condition()
        node.create_subscription(String, INFERENCE_STATUS, self._on_status, reliable_qos(10))

    def _on_status(self, msg) -> None:
        with self._changed:
            self.status = json.loads(msg.data)
            self._changed.notify_all()

    def wait_for(self, expected: dict[str, int], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while any(self.status.get(key, 0) < n for key, n in expected.items()):
                if time.monotonic() > deadline:
                    raise TimeoutError(f"inference node did not receive all inputs within {timeout_s:.0f} s: "
                                       f"the bag holds {expected}, status {self.status}")
                self._changed.wait(timeout=0.5)


def install_seams(mapper_host: dict | None) -> None:
    from g3t_ros.ros import player as player_module
    from g3t_ros.ros import replay as replay_module

    original_play = player_module.BagPlayer.play

    def play_then_wait(self, *args, **kwargs):
        expected, watch = input_counts(self.path), StatusWatch(self.node)
        stats = original_play(self, *args, **kwargs)
        watch.wait_for(expected, DELIVERY_TIMEOUT_S)
        return stats

    player_module.BagPlayer.play = play_then_wait
    if mapper_host is None:
        return
    import netns_hosts

    peer = mapper_host.pop("peer")
    host = netns_hosts.Host(**mapper_host)
    original_command = replay_module.node_command

    def node_command(node: str, params: dict, params_file=None) -> list[str]:
        cmd = original_command(node, params, params_file)
        return host.command(cmd, env={"ROS_STATIC_PEERS": peer}) if node == "mapper_node" else cmd

    replay_module.node_command = node_command


def main(argv: list[str]) -> int:
    spec = json.loads(pathlib.Path(argv[0]).read_text())
    install_seams(spec.get("mapper_host"))
    from g3t_ros.io.errors import InputError
    from g3t_ros.ros.replay import ReplayError, replay

    try:
        replay(spec["bag"], spec["out"], **spec.get("replay_kwargs", {}))
    except (InputError, ReplayError, ValueError, TimeoutError, OSError) as exc:
        print(f"replay failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
