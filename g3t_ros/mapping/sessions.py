"""A later session against an earlier run: the earlier run's state as the reference of a fleet.

``g3t map SEQ --prior-map EARLIER_RUN`` and ``mapper_node`` with ``prior_map`` load the earlier
run's mapper state (``load_prior``, with its places) as robot ``PRIOR`` and map the new session as
robot ``SESSION`` of one ``Fleet`` (``prior_session``): it relocalises by the same place matching
as robots do, and once localised its poses and points are in the prior map's frame.  A session
that never relocalises stays in its own frame, reported as not localised.
"""
from __future__ import annotations

import pathlib

from g3t_ros.mapping.fleet import Fleet
from g3t_ros.mapping.fleet_config import MergeConfig
from g3t_ros.mapping.mapper import Mapper
from g3t_ros.mapping.persistence import MapperStateError

PRIOR, SESSION = "prior", "session"  # the robots of a later session's fleet


def load_prior(run_dir: str | pathlib.Path) -> Mapper:
    """The mapper state of an earlier run: ``RUN/state`` (what ``g3t map`` and ``save_map`` write) or
    a state directory itself; ValueError naming the path when it cannot be read or holds no chunk."""
    run_dir = pathlib.Path(run_dir)
    state = run_dir / "state" if (run_dir / "state").is_dir() else run_dir
    try:
        prior = Mapper.load(state)
    except (MapperStateError, OSError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"prior map {run_dir}: cannot be read ({err})") from err
    if not len(prior.store):
        raise ValueError(f"prior map {run_dir}: holds no chunks")
    if not prior.places:
        raise ValueError(f"prior map {run_dir}: holds no places to relocalise against (saved before places existed, "
                         "or mapped with places off)")
    return prior


def prior_session(prior: Mapper, session: Mapper, merge_config: MergeConfig | None = None) -> Fleet:
    """The fleet of a later session: ``prior`` (kept as loaded, also by ``reset``) is the reference,
    ``session`` the new robot (map it through ``FleetRobot(fleet, SESSION)``)."""
    return Fleet([PRIOR, SESSION], session.config, merge_config, mappers={PRIOR: prior, SESSION: session},
                 keep=(PRIOR,))
