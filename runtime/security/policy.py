"""Who may put, answer queries on, or hold a liveliness token on each key of the site.

The table is keyed by the name of the ``Keys`` method that builds the key, so the key
layout (``runtime/keys.py``) and the policy cannot drift apart: ``tests/test_security.py``
fails when a ``Keys`` method has no entry here. Roles are process kinds, plus ``sensor``
(readings and disturbances from outside: ``mrta publish``, your own sensors and robot
bridges' failure reports), ``robot`` (a robot process: its own reports) and ``observer`` (reads only: ``mrta run``'s watcher, recorders).
Everybody authenticated may subscribe to and query every key of the site; only writing is
restricted.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

ROLES = ("monitor", "infer", "allocate", "sim", "supervise", "sensor", "observer", "robot")


@dataclass(frozen=True)
class KeyPolicy:
    """``put``: roles that may publish on the key; ``reply``: roles that may answer queries on it.

    ``own`` keys end in a process id: every identity may put (or, with ``token``, hold a
    liveliness token) only under its own id; with ``put`` too, only identities of those roles. ``by`` keys end in the publisher's identity
    (``resource/<region>/<by>``): each of the ``put`` roles' identities may put only under
    its own name, so the receiver reads the sender off the key (the ``Keys`` method takes
    it as ``by``).
    """

    put: tuple[str, ...] = ()
    reply: tuple[str, ...] = ()
    own: bool = False
    token: bool = False
    by: bool = False


KEY_POLICY: Mapping[str, KeyPolicy] = {
    "resource": KeyPolicy(put=("sim", "sensor"), reply=("sim", "monitor"), by=True),
    # Delivery receipts (``mrta publish`` waits for one): only the consumer may answer.
    "resource_ack": KeyPolicy(reply=("monitor",)),
    "disturbance": KeyPolicy(put=("sensor",), by=True),
    "disturbance_ack": KeyPolicy(reply=("sim",)),
    "violation": KeyPolicy(put=("monitor",), reply=("infer",)),
    # ``by``: ``mrta run`` believes only the monitor of its own launch file.
    "verification": KeyPolicy(put=("monitor",), by=True),
    "task": KeyPolicy(put=("infer",), reply=("infer", "allocate")),
    "task_failed": KeyPolicy(put=("allocate",)),
    "failsafe": KeyPolicy(put=("infer",), reply=("infer",)),
    # Queryables answer what a restarted process asks for: plans only from the allocator, but
    # the simulator (and the allocator's own queryable) answer which plans run.
    "plan": KeyPolicy(put=("allocate",), reply=("sim", "allocate")),
    "plan_ack": KeyPolicy(put=("sim",)),
    "robot_state": KeyPolicy(put=("sim",), reply=("sim", "allocate")),
    "robot_failure": KeyPolicy(put=("sim", "sensor")),
    # A robot process (mrta.runtime.robot) hears its legs and reports under its own id only.
    "robot_leg": KeyPolicy(put=("sim",)),
    "robot_report": KeyPolicy(put=("robot",), own=True),
    "progress": KeyPolicy(put=("sim",)),
    # Which tasks of a region are held and how those that ended ended (runtime/processes/reconcile.py).
    "holding": KeyPolicy(reply=("allocate", "sim")),
    "command": KeyPolicy(put=("supervise",)),
    "human": KeyPolicy(put=("supervise",)),
    "health": KeyPolicy(put=("supervise",)),
    "heartbeat": KeyPolicy(own=True),
    "alive": KeyPolicy(own=True, token=True),
}

# Keys methods that build no key of their own.
NOT_KEYS = frozenset({"every_key", "last_chunk"})


def role_of(kind: str) -> str:
    """The role of a launch-file entry: its kind, or ``sensor`` for a plain command."""
    if kind in ROLES:
        return kind
    return "sensor"


def key_methods() -> list[str]:
    """The names of every key-building method of ``Keys``."""
    from mrta.runtime.keys import Keys

    return sorted(
        name
        for name in vars(Keys)
        if not name.startswith("_") and callable(getattr(Keys, name)) and name not in NOT_KEYS
    )
