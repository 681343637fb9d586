"""The mapper node's received places, waiting for its worker thread (free of ROS types).

The executor thread decodes each ``g3t/places`` message (``places_msg.place_from_msg``) and
``add``s it here under the node's lock; the worker ``take``s them all at once.  At most
``capacity`` wait; beyond, the oldest is dropped and ``add`` returns it for counting.  Not locked:
the node calls it with its lock held.
"""
from __future__ import annotations

from collections import deque

from g3t_ros.places.place import Place

CAPACITY = 2000  # places: about 80 chunks' keyframes


class PlaceInbox:
    def __init__(self, capacity: int = CAPACITY):
        self._places: deque[tuple[str, Place]] = deque()
        self.capacity = capacity

    def __len__(self) -> int:
        return len(self._places)

    def add(self, robot: str, place: Place) -> tuple[str, Place] | None:
        """Queue one place of ``robot``; the oldest one it displaced, or None."""
        self._places.append((robot, place))
        return self._places.popleft() if len(self._places) > self.capacity else None

    def take(self) -> dict[str, list[Place]]:
        """Every waiting place, by robot, in arrival order; the inbox is left empty."""
        out: dict[str, list[Place]] = {}
        while self._places:
            robot, place = self._places.popleft()
            out.setdefault(robot, []).append(place)
        return out

    def clear(self) -> int:
        """Forget the waiting places; how many."""
        n = len(self._places)
        self._places.clear()
        return n
