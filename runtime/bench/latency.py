"""Latency of the bus pipeline: reading published → violation → verified task → plan.

Starts a loopback router and the monitor, inference and allocation processes (each its
own OS process), then plays the executor itself: for each of ``n`` disturbances it
publishes a reading that breaks p1, waits for the plan, then reports the task completed
with the region restored (so the next disturbance is a new violation). The latency of
one disturbance is plan arrival minus reading publication, minus the model time the
inference process reports (``VerifiedTask.model_seconds``; the symbolic backend has
no model, and the task library answers repeats). Target: p99 < 50 ms.

    python -m mrta.runtime.bench.latency --n 200
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mrta.core.loader import load_world
from mrta.runtime import messages as m
from mrta.runtime.bus.config import loopback_endpoint
from mrta.runtime.keys import Keys
from mrta.runtime.security.credentials import ENV_CREDENTIALS, Credentials

CHEMLAB = Path(__file__).resolve().parents[2] / "examples" / "chemlab" / "world.toml"


def run(n: int = 200, world_path: str | Path = CHEMLAB, region: str = "p1", resource: str = "water") -> dict[str, Any]:
    """Measure ``n`` disturbances; returns milliseconds: median, p99, max, and the model time excluded."""
    from mrta.runtime.bus.zenoh_bus import Router, ZenohBus

    world = load_world(world_path)
    keys = Keys(world.site.name)
    reg = world.region(region)
    broken, restored = 0.0, abs(reg.thresholds[resource]) + 1.0
    endpoint = loopback_endpoint()
    # Secured as every run is: per-process credentials and the ACL (the bench plays the simulator).
    folder = tempfile.mkdtemp(prefix="mrta-bench-")
    roles = {"monitor": "monitor", "infer": "infer", "allocate": "allocate", "bench": "sim"}
    creds = Credentials.create(folder, world.site.name, roles)
    router = Router([endpoint], config_file=str(creds.router_config))
    children: list[subprocess.Popen[bytes]] = []
    bus = None
    try:
        for kind in ("monitor", "infer", "allocate"):
            children.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "mrta.runtime",
                        "process",
                        kind,
                        "--world",
                        str(world_path),
                        "--connect",
                        endpoint,
                        "--log-level",
                        "WARNING",
                    ],
                    stdin=subprocess.DEVNULL,
                    env={**os.environ, ENV_CREDENTIALS: str(creds.file(kind))},
                )
            )
        bus = ZenohBus.open([endpoint], timeout=15, config_file=str(creds.file("bench")))
        inbox: queue.Queue[m.Message] = queue.Queue()
        decoder = m.Decoder()
        for key in (keys.plan(), keys.task(), keys.heartbeat()):
            bus.subscribe(key, lambda s: inbox.put(decoder.decode(s.payload)))  # type: ignore[arg-type]

        def publish(key: str, msg: m._Msg) -> None:
            assert bus is not None
            bus.publish(key, m.encode(m.stamp(msg, "bench")))

        # Wait for all three processes, then clear the site's other violations.
        ready: set[str] = set()
        deadline = time.monotonic() + 30
        while ready != {"monitor", "infer", "allocate"} and time.monotonic() < deadline:
            try:
                msg = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            if isinstance(msg, m.Heartbeat):
                ready.add(msg.process)
            elif isinstance(msg, m.AllocationPlan):
                # A plan of the initial violations, out before every heartbeat: complete it too,
                # or its robots stay busy and the allocator reports them lost.
                publish(
                    keys.progress(msg.region),
                    m.ExecutionProgress(task_id=msg.task_id, region=msg.region, status="completed"),
                )
        for r in world.regions:
            for res, th in r.thresholds.items():
                publish(
                    keys.resource(r.id, "bench"),
                    m.ResourceReading(region=r.id, resource=res, amount=th if th > 0 else 0.0),
                )
        _drain_plans(inbox, publish, keys, 2.0)
        latencies, model = [], []
        gaps = 0  # plans answered at the allocator's deadline with a gap
        for i in range(n):
            sent = time.perf_counter()
            publish(
                keys.resource(region, "bench"),
                m.ResourceReading(region=region, resource=resource, amount=broken, seq=0),
            )
            task_model = 0.0
            plan = None
            deadline = time.monotonic() + 10
            while plan is None and time.monotonic() < deadline:
                try:
                    msg = inbox.get(timeout=0.5)
                except queue.Empty:
                    continue
                if isinstance(msg, m.VerifiedTask) and msg.region == region:
                    task_model = msg.model_seconds
                elif isinstance(msg, m.AllocationPlan) and msg.region == region and msg.revision == 0:
                    plan = msg  # (a later revision, "optimum proven", is not this disturbance's answer)
            if plan is None:
                raise RuntimeError(f"disturbance {i}: no plan within 10 s")
            latencies.append((time.perf_counter() - sent - task_model) * 1000)
            model.append(task_model * 1000)
            gaps += plan.gap > 0
            # Play the executor: the region is restored and the task completed.
            restore = m.ResourceReading(region=region, resource=resource, amount=restored)
            publish(keys.resource(region, "bench"), restore)
            publish(
                keys.progress(plan.region),
                m.ExecutionProgress(task_id=plan.task_id, region=region, status="completed", readings=[restore]),
            )
            time.sleep(0.02)
        first = latencies[0]
        latencies.sort()
        return {
            "first_ms": first,
            "slowest_ms": latencies[-5:],
            "n": float(n),
            "median_ms": statistics.median(latencies),
            "p99_ms": latencies[min(len(latencies) - 1, int(round(0.99 * len(latencies))) - 1)],
            "max_ms": latencies[-1],
            "model_ms_excluded": sum(model),
            "plans_with_gap": float(gaps),
        }
    finally:
        if bus is not None:
            bus.close()
        for child in children:
            child.terminate()
        for child in children:
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                child.kill()
        router.close()
        shutil.rmtree(folder, ignore_errors=True)


def run_large(
    n: int = 200, regions: int = 10, robots: int = 3000, say: Callable[[str], None] | None = None, seed: int = 0
) -> dict[str, Any]:
    """``run`` on a generated large site: ``regions`` watched regions, ``robots`` real-valued carriers.

    The site (``mrta.runtime.bench.instances.latency_raw``) is written to a temporary folder, since
    every process loads it from disk. Each disturbance empties region o1 of r1, a need of
    500 units that takes about 90 of the 3,000 robots: every plan is a real cover ILP.
    """
    from mrta.runtime.bench import instances

    with tempfile.TemporaryDirectory(prefix="mrta-latency-") as folder:
        path = instances.write_toml(instances.latency_raw(regions, robots, seed=seed), folder)
        if say is not None:
            say(f"latency on {regions} regions x {robots} robots, seed {seed}: starting a router and the processes")
        result = run(n, world_path=path, region="o1", resource="r1")
    result["regions"] = float(regions)
    result["robots"] = float(robots)
    result["seed"] = float(seed)
    return result


def over_seeds(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Several seeds' runs in one document: the worst median, p99 and max, and each run."""
    return {
        "seeds": runs,
        "median_ms": max(r["median_ms"] for r in runs),
        "p99_ms": max(r["p99_ms"] for r in runs),
        "max_ms": max(r["max_ms"] for r in runs),
        "plans_with_gap": sum(r.get("plans_with_gap", 0.0) for r in runs),
    }


def _drain_plans(
    inbox: queue.Queue[m.Message], publish: Callable[[str, m._Msg], None], keys: Keys, seconds: float
) -> None:
    """Complete whatever the initial violations produced, so the bench starts from a quiet site."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            msg = inbox.get(timeout=0.1)
        except queue.Empty:
            continue
        if isinstance(msg, m.AllocationPlan):
            publish(
                keys.progress(msg.region),
                m.ExecutionProgress(task_id=msg.task_id, region=msg.region, status="completed"),
            )
            deadline = time.monotonic() + seconds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--world", default=str(CHEMLAB))
    parser.add_argument("--large", action="store_true", help="a generated site: 10 regions x 3,000 robots")
    args = parser.parse_args(argv)
    print(json.dumps(run_large(args.n) if args.large else run(args.n, args.world), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
