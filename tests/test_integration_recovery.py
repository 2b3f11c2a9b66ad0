"""Restart reconciliation and bounded inference over a real router, each process its own OS process.

* SIGKILL of the simulator or the monitor at the first plan: the run still ends verified
  at exactly the readings of a fault-free run (the chemlab ends at its thresholds, so a
  repair undone or done twice shows), with one task per broken region.
* A model server that answers after 60 s: every region gets its fail-safe by the
  inference deadline, and the inference process exits at once on SIGINT.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from mrta.runtime import messages as m
from mrta.runtime.keys import Keys
from tests.conftest import CHEMLAB
from tests.live_site import Site

pytestmark = pytest.mark.integration

# What a fault-free chemlab run ends with (each region exactly at its thresholds).
FINAL = {
    "p1": {"water": 8.0},
    "p2": {"water": 10.0},
    "p3": {"water": 16.0, "reagent": 16.0},
    "p4": {"water": 6.0, "reagent": 10.0, "instruments": 6.0},
    "p5": {"instruments": 4.0},
}


@pytest.mark.parametrize(
    "victim",
    # The fault matrix (tests/test_faults.py, slow) runs these through `mrta run` as well.
    ["sim", pytest.param("monitor", marks=pytest.mark.slow), pytest.param("supervise", marks=pytest.mark.slow)],
)
def test_a_process_killed_at_the_first_plan_is_resumed_and_nothing_is_repaired_twice(victim):
    site = Site()
    try:
        site.wait(lambda x: isinstance(x, m.AllocationPlan))
        # The sim journals a plan before it acknowledges it: after the ack, a restart has a journal
        # to resume from (on a loaded machine the kill could otherwise beat the sim's first save).
        site.wait(lambda x: isinstance(x, m.PlanAck) and x.status == "running")
        beat = site.heartbeat(victim, 0)
        os.kill(beat.pid, signal.SIGKILL)
        # The supervisor restarts it; the new life says where it resumed from.
        site.heartbeat(victim, site.mark(), lambda hb: hb.pid != beat.pid)
        state = site.verified(timeout=90)
        for region, held in FINAL.items():
            assert {r: state.readings[region][r] for r in held} == held, (region, state.readings[region])
        # One repair per region: one task completed each; another only after one was aborted
        # (PyBullet gives a task up when a supplier it shares runs short, and the monitor
        # then reports what is still missing).
        tasks = Counter(region for region, _ in {(x.region, x.id) for x in site.after(0, m.VerifiedTask)})
        ends = {(x.task_id, x.status): x.region for x in site.after(0, m.ExecutionProgress) if x.status != "started"}
        completed = Counter(r for (_, status), r in ends.items() if status == "completed")
        aborted = Counter(r for (_, status), r in ends.items() if status == "aborted")
        assert set(tasks) == set(FINAL) and all(completed[r] == 1 for r in FINAL), (tasks, completed)
        assert all(tasks[r] == 1 + aborted[r] for r in FINAL), (tasks, aborted)
        assert "resumed from the journal" in site.out.getvalue()
    finally:
        site.close()


class _Slow(BaseHTTPRequestHandler):
    """An OpenAI-compatible server that takes 60 s to answer anything."""

    answered = 0

    def log_message(self, *args) -> None:
        pass

    def do_POST(self) -> None:
        self.rfile.read(int(self.headers.get("Content-Length", 0)))
        time.sleep(60)
        _Slow.answered += 1
        body = json.dumps({"choices": [{"message": {"role": "assistant", "content": "F p1"}}]}).encode()
        try:
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass


def test_a_model_that_answers_after_60_s_gives_failsafes_by_the_deadline_and_a_prompt_exit(tmp_path):
    from mrta.runtime.bus import config as zconfig
    from mrta.runtime.bus.zenoh_bus import Router, ZenohBus

    server = ThreadingHTTPServer(("127.0.0.1", 0), _Slow)
    server.daemon_threads = True
    server.block_on_close = False
    threading.Thread(target=server.serve_forever, daemon=True).start()
    endpoint = zconfig.loopback_endpoint()
    router = Router([endpoint])
    keys = Keys("chemlab")
    child = bus = None
    deadline, workers = 3.0, 2
    try:
        bus = ZenohBus.open([endpoint], timeout=15)
        seen: list[m.Message] = []
        decoder = m.Decoder()
        bus.subscribe("mrta/chemlab/**", lambda s: seen.append(decoder.decode(s.payload)))
        child = subprocess.Popen(
            [
                sys.executable, "-m", "mrta.runtime", "process", "infer", "--world", str(CHEMLAB),
                "--connect", endpoint, "--backend", "openai",
                "--backend-config", f"base_url=http://127.0.0.1:{server.server_address[1]}/v1",
                "--deadline", str(deadline), "--workers", str(workers), "--state-dir", str(tmp_path),
            ],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        )  # fmt: skip

        def wait(pred, timeout: float = 60.0):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                found = [x for x in list(seen) if pred(x)]
                if found:
                    return found
                time.sleep(0.05)
            raise AssertionError(f"timed out; seen {Counter(type(x).__name__ for x in seen)}")

        wait(lambda x: isinstance(x, m.Heartbeat) and x.process == "infer")
        from mrta.core.loader import load_world

        world = load_world(CHEMLAB)
        regions = ["p1", "p2", "p3", "p4", "p5"]
        from tests.test_recovery import _violation

        start = time.time()
        for i, region in enumerate(regions):
            bus.publish(keys.violation(region), m.encode(m.stamp(_violation(world, region, f"v{i}"), "test")))
        # By the deadline, however many regions wait for a worker: ceil(regions / workers) rounds at the most.
        bound = deadline * math.ceil(len(regions) / workers) + 3.0
        for region in regions:
            fs = wait(lambda x, r=region: isinstance(x, m.FailSafe) and x.region == r)[0]
            assert "deadline" in fs.message
            took = fs.sent - start  # stamped by the inference process as it published it
            assert deadline <= took <= bound, f"{region}'s fail-safe after {took:.1f} s (deadline {deadline:g} s)"
        assert _Slow.answered == 0  # every fail-safe came while the model calls still hung
        child.send_signal(signal.SIGINT)
        code = child.wait(timeout=20)  # far less than the 60 s the calls hang
        assert code == 0, child.stdout.read().decode() if child.stdout else ""
    finally:
        if child is not None and child.poll() is None:
            child.kill()
            child.wait()
        if bus is not None:
            bus.close()
        router.close()
        server.shutdown()
        server.server_close()
