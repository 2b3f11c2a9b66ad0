"""The message bus: one small interface, a Zenoh transport and an in-memory one.

    from mrta.runtime.bus import ZenohBus, MemoryBus, MemoryHub
    bus = ZenohBus.open(["tcp/127.0.0.1:7447"])     # a client linked to the site router
    bus.subscribe("mrta/chemlab/resource/*", on_sample)
    bus.publish("mrta/chemlab/resource/p1", payload)
    bus.close()

``Bus`` (in ``base``) is the seam; processes never import ``zenoh`` themselves.
"""

from mrta.runtime.bus.base import Bus, Handle, Sample
from mrta.runtime.bus.memory import MemoryBus, MemoryHub

__all__ = ["Bus", "Handle", "MemoryBus", "MemoryHub", "Router", "Sample", "ZenohBus"]


def __getattr__(name: str) -> object:
    # Import Zenoh lazily: unit tests on the memory bus do not need its runtime.
    if name in {"ZenohBus", "Router"}:
        from mrta.runtime.bus import zenoh_bus

        return getattr(zenoh_bus, name)
    raise AttributeError(name)
