"""Engines behind the ``sim`` process: what executes allocation plans and holds the site's resources.

``mrta sim --engine kinematic|pybullet`` picks one; the process (``mrta.runtime.processes.sim``)
owns everything bus-facing — subscriptions, queryables, sequence numbers, when to
publish — and calls its engine only from its own thread:

    engine.on_plan(plan)                      a plan (a higher revision replaces a task's team)
    engine.fail_robot(id, reason)             a RobotFailure or a ``fail_robot`` command
    engine.repair_robot(id)                   a ``repair_robot`` command (False: not supported)
    engine.standby(region)                    a ``standby`` command: free robots go there
    engine.set_amount(region, resource, x)    a Disturbance, or a sensor's reading
    engine.pump(dt)                           advance ``dt`` simulated seconds: (key, message) to publish
    engine.amounts(), engine.robot_states(), engine.plans(), engine.sim_time

    engine.restore(sim_time, robot_states)    a restarted simulator: robots (and their cargo) as last journaled

Both engines keep one contract, so monitor, allocate and supervise cannot tell them apart:
per task one ``started`` per revision, a ``visited`` per region reached, then exactly one
``completed`` (or ``aborted`` when the task cannot go on and no revision will help);
while robots of a task have failed the engine waits for the allocator's next revision.
Robots follow the same planner's paths around the walls (``mrta.runtime.pybullet_sim.floor``),
and ``pump`` returns a ``waypoint`` robot state at every corner of a track. Progress carries
the task's cargo accounts, ``loaded = delivered + removed + lost + carried`` (docs/semantics.md).
PyBullet is the default engine; the kinematic one is the fast option.
"""

from __future__ import annotations

from mrta.runtime.engine.base import DEFAULT_ENGINE, ENGINES, Engine, ReadingTracker, make_engine

__all__ = ["DEFAULT_ENGINE", "ENGINES", "Engine", "ReadingTracker", "make_engine"]
