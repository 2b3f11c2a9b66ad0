"""What each kind of key gets from the bus: recovery, congestion control, priority.

The bus decides per key, from the kind chunk of ``mrta/<site>/<kind>/…``, so that the
processes keep calling plain ``publish``/``subscribe`` and still get the right treatment:

* **recovered** keys (readings, violations, tasks, plans, progress and completions,
  robot states and failures, fail-safes, verification, supervisor commands) go through a
  Zenoh advanced publisher: a cache of the last ``cache`` samples per key, sequence
  numbers so a subscriber sees a gap, a periodic heartbeat so it sees a lost *last*
  sample, and a liveliness token so a subscriber that reconnects finds the publisher
  again and asks its cache for what it missed;
* **periodic** keys (heartbeats, health) are plain puts that may be dropped: the next
  one, a second later, says the same thing better;
* **sporadic, small and decisive** messages (plans, tasks, violations, fail-safes,
  commands, completions, robot states) block instead of being dropped under congestion,
  so a 10 MB payload on another key may delay a plan but never drops it.

Every recovered key travels on the same priority on purpose: Zenoh keeps the order of
one session's messages only within a priority, and the processes rely on it (a sim's
reading before its "completed"). Only the periodic keys go on a lower one.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QoS:
    recovered: bool = True
    block: bool = False  # CongestionControl.BLOCK rather than DROP
    priority: str = "DATA"  # a zenoh.Priority member name
    express: bool = False
    cache: int = 16  # samples kept per key for late joiners and recovery


# ``express``: sent at once rather than batched (order within the priority is kept).
DECISIVE = QoS(block=True, express=True, cache=8)
# Completions and robot states: state that matters, published a few times per second at most.
STATE = QoS(block=True, cache=16)
# Readings may come fast from real sensors; a gap is recovered from the cache, never blocks the sender.
STREAM = QoS(block=False, priority="DATA", cache=16)
PERIODIC = QoS(recovered=False, block=False, priority="DATA_LOW", cache=0)
# Keys outside mrta's layout (tests, tools): recovered, plain priority.
OTHER = QoS(block=False, priority="DATA", cache=16)

BY_KIND: dict[str, QoS] = {
    "plan": DECISIVE,
    "task": DECISIVE,
    "violation": DECISIVE,
    "failsafe": DECISIVE,
    "command": DECISIVE,
    "human": DECISIVE,
    "verification": STATE,
    "progress": STATE,
    "robot": STATE,
    "disturbance": STATE,
    "resource": STREAM,
    "heartbeat": PERIODIC,
    "health": PERIODIC,
}


def kind_of(key: str) -> str:
    """``resource`` for ``mrta/chemlab/resource/p1``; ``""`` outside the ``mrta/<site>/`` layout."""
    parts = key.split("/")
    return parts[2] if len(parts) >= 3 and parts[0] == "mrta" else ""


def qos_for(key: str) -> QoS:
    return BY_KIND.get(kind_of(key), OTHER)


def recovered_pattern(key_expr: str) -> bool:
    """Does a subscription on ``key_expr`` want history and recovery?

    ``mrta/<site>/**`` (a recorder) and anything with a wildcard kind reaches recovered
    keys, so it does; only subscriptions that name a periodic kind opt out.
    """
    kind = kind_of(key_expr)
    return kind not in BY_KIND or BY_KIND[kind].recovered
