"""``mrta run --json``: the run's summary as one JSON document on stdout (the log goes to stderr).

Keys are stable: ``site``, ``verified``, ``exit_code``, ``suffix_cycles``, ``wall_seconds``,
``sim_seconds``, ``robots_used``, ``repairs`` (``task_id``, ``region``, ``status``,
``formula``, ``robots``, ``revisions``, ``delivered``, ``removed``, ``sim_time``),
``final_readings`` (region -> resource -> amount), ``failsafes`` (region -> message) and
``still_broken`` (the lines of the timeout message).
"""

from __future__ import annotations

import time
from typing import Any

from mrta.runtime.run import RunWatcher


def summary_doc(watcher: RunWatcher, code: int) -> dict[str, Any]:
    done = [r for r in watcher.repairs.values() if r.status == "completed"]
    state = watcher.state
    return {
        "site": watcher.world.site.name,
        "verified": watcher.verified,
        "exit_code": code,
        "suffix_cycles": state.suffix_cycles if state else watcher.world.environment.suffix_cycles,
        "wall_seconds": round(time.monotonic() - watcher.started, 3),
        "sim_seconds": max((r.sim_time for r in done), default=0.0),
        "robots_used": sorted({rid for r in done for rid in r.robots}),
        "repairs": [
            {
                "task_id": r.task_id,
                "region": r.region,
                "status": r.status,
                "formula": r.formula,
                "robots": list(r.robots),
                "revisions": r.revisions,
                "delivered": dict(r.delivered),
                "removed": dict(r.removed),
                "sim_time": r.sim_time,
            }
            for r in sorted(watcher.repairs.values(), key=lambda r: r.wall)
        ],
        "final_readings": {k: dict(v) for k, v in state.readings.items()} if state else {},
        "failsafes": {f.region: f.message for f in watcher.failsafes},
        "still_broken": [] if watcher.verified else watcher.broken(),
    }
