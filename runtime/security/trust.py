"""Defence in depth: a task is verified again by whoever acts on it.

The router's ACL already lets only inference put tasks and only the allocator put plans;
these checks hold even if a credential leaks or the ACL is misconfigured:

* the allocator verifies every ``VerifiedTask`` formally again (``core.verify``) before
  allocating it, against the issue that the task's own state implies — a task cannot
  shrink its issue to let a bypassing formula through;
* the executor accepts a plan only for a task it heard and re-verified itself, with the
  same formula.

A refused message is counted (in the process's heartbeat ``dropped``, reason
``refused``) and logged, never acted on.
"""

from __future__ import annotations

import logging

from mrta.core.issue import describe
from mrta.core.verify import verify
from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m

log = logging.getLogger("mrta.security")


def task_refusal(world: World, task: m.VerifiedTask) -> str | None:
    """Why ``task`` must not be acted on, or None when it verifies."""
    if task.region not in world.region_by_id:
        return f"unknown region {task.region!r}"
    issue = task.issue.to_issue()
    if issue.region != task.region:
        return f"its issue is about {issue.region}, not {task.region}"
    if task.state:
        state = {r: dict(a) for r, a in task.state.items()}
        actual = describe(world, state, task.region)
        if actual is None:
            return f"{task.region} meets its thresholds in the task's own state"
        for resource, amount in actual.broken.items():
            if issue.broken.get(resource, 0.0) < amount - EPSILON:
                return f"its issue understates {resource} at {task.region} ({issue.broken.get(resource, 0.0):g} < {amount:g})"
    else:
        state = world.initial_state()
    verdict = verify(world, state, issue, task.formula)
    if not verdict.ok:
        return f"formula {task.formula!r} does not verify: {'; '.join(verdict.reasons)[:300]}"
    return None


def refuse(decoder: m.Decoder, what: str, key: str, reason: str) -> None:
    """Count a refused message with the decoder's drops and log it (every one: they are rare)."""
    decoder.dropped["refused"] += 1
    log.warning("refused %s on %s: %s (%d refused so far)", what, key, reason, decoder.dropped["refused"])
