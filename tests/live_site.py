"""A live chemlab site for integration tests: launcher, router, processes, and a listening session."""

from __future__ import annotations

import io
import queue
import tempfile
import threading
import time
from collections import Counter
from itertools import pairwise
from pathlib import Path

from mrta.runtime import messages as m
from mrta.runtime.keys import Keys
from mrta.runtime.launchfile import default_launch_path, load_launch_file, override_args, write_json
from tests.conftest import CHEMLAB


class Site:
    """The built-in chemlab launch file, started by a launcher, and a session that hears everything.

    ``overrides`` are (process, flag, value) changes to the launch file's arguments.
    """

    def __init__(self, *overrides: tuple[str, str, str], launch=None) -> None:
        from mrta.runtime.bus.zenoh_bus import ZenohBus
        from mrta.runtime.launcher import Launcher

        launch = launch or load_launch_file(default_launch_path(), world=str(CHEMLAB))
        for process, flag, value in overrides:
            launch = override_args(launch, process, flag, value)
        self.out = io.StringIO()
        # The supervisor starts the processes from the launch file it is given: hand it the
        # overridden one (as `mrta run` does), or the overrides would never reach them.
        self._tmp = tempfile.TemporaryDirectory(prefix="mrta-site-")
        path = write_json(launch, Path(self._tmp.name) / "launch.json")
        self.launcher = Launcher(launch, path, out=self.out)
        self.keys = Keys("chemlab")
        self.q: queue.Queue = queue.Queue()
        self.seen: list[m.Message] = []
        self.stop_event = threading.Event()
        self.bus = None
        self.clients: dict = {}
        self.thread: threading.Thread | None = None
        self.launcher.start()
        self.bus = ZenohBus.open([self.launcher.connect], timeout=15, config_file=self.launcher.credentials_file("run"))
        decoder = m.Decoder()

        def on(sample):
            msg = decoder.decode(sample.payload)
            if msg is not None:
                self.q.put(msg)

        self.bus.subscribe("mrta/chemlab/**", on)
        self.thread = threading.Thread(target=self._poll, daemon=True)
        self.thread.start()

    def _poll(self) -> None:
        while not self.stop_event.is_set():
            self.launcher.step()
            time.sleep(0.05)

    def close(self) -> None:
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(timeout=5)
        for client in self.clients.values():
            client.close()
        if self.bus is not None:
            self.bus.close()
        self.launcher.stop()
        self._tmp.cleanup()

    # --- watching ------------------------------------------------------------------
    def mark(self) -> int:
        self._pump(0.0)
        return len(self.seen)

    def _pump(self, timeout: float) -> None:
        try:
            self.seen.append(self.q.get(timeout=timeout))
            while True:
                self.seen.append(self.q.get_nowait())
        except queue.Empty:
            pass

    def wait(self, pred, since: int = 0, timeout: float = 40.0):
        deadline = time.monotonic() + timeout
        checked = since
        while True:
            for msg in self.seen[checked:]:
                if pred(msg):
                    return msg
            checked = len(self.seen)
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out; launcher output:\n{self.out.getvalue()[-3000:]}")
            self._pump(0.1)

    def after(self, since: int, kind: type) -> list:
        self._pump(0.0)
        return [x for x in self.seen[since:] if isinstance(x, kind)]

    def verified(self, since: int = 0, timeout: float = 40.0) -> m.VerificationState:
        return self.wait(lambda x: isinstance(x, m.VerificationState) and x.verified, since, timeout)

    def heartbeat(self, process: str, since: int, pred=lambda hb: True) -> m.Heartbeat:
        return self.wait(lambda x: isinstance(x, m.Heartbeat) and x.process == process and pred(x), since)

    def publish(self, key: str, msg: m.Message) -> None:
        # As the identity that puts it: readings and disturbances name their sender in the key.
        self.publish_raw(key, m.encode(m.stamp(msg, writer_of(self.keys, key))))

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Publish as an identity the ACL lets put ``key`` (the run's own bus only reads)."""
        self.client(writer_of(self.keys, key)).publish(key, payload)

    def client(self, identity: str):
        """A session of the run's router, authenticated as ``identity`` (kept until close)."""
        from mrta.runtime.bus.zenoh_bus import ZenohBus

        if identity not in self.clients:
            self.clients[identity] = ZenohBus.open(
                [self.launcher.connect], timeout=15, config_file=self.launcher.credentials_file(identity)
            )
        return self.clients[identity]

    def check_no_task_lost_or_done_twice(self) -> None:
        """Every task completed once, or was given up out loud and its region repaired by a later one.

        A task may end ``aborted`` (PyBullet: a supplier it counted on was drained by another
        team first, so it delivers less; docs/report.md) or come back as ``TaskFailed``; the
        monitor then reports what is still missing and a new task finishes the repair.
        """
        self._pump(0.0)
        problems = repair_problems(self.seen)
        assert not problems, (problems, self.out.getvalue()[-4000:])
        first_plans = Counter(x.task_id for x in self.seen if isinstance(x, m.AllocationPlan) and x.revision == 0)
        assert all(n == 1 for n in first_plans.values()), first_plans


def repair_problems(seen: list) -> list[str]:
    """What breaks "nothing lost, nothing done twice" in a run's messages (empty when none)."""
    tasks = [x for x in seen if isinstance(x, m.VerifiedTask)]
    order = {t.id: i for i, t in reversed(list(enumerate(tasks)))}  # first heard
    region_of = {t.id: t.region for t in tasks}
    done = Counter(x.task_id for x in seen if isinstance(x, m.ExecutionProgress) and x.status == "completed")
    given_up = {x.task_id for x in seen if isinstance(x, m.ExecutionProgress) and x.status == "aborted"}
    given_up |= {x.task_id for x in seen if isinstance(x, m.TaskFailed)}
    problems = [f"{t} completed {n} times" for t, n in done.items() if n > 1]
    problems += _repaired_at_once(seen, tasks)
    for task_id, region in region_of.items():
        if task_id in done:
            continue
        later = [u for u, r in region_of.items() if r == region and u in done and order[u] > order[task_id]]
        if task_id not in given_up:
            problems.append(f"{task_id} ({region}) never ended")
        elif not later:
            problems.append(f"{task_id} ({region}) was given up and no later task repaired {region}")
    return problems


def _repaired_at_once(seen: list, tasks: list[m.VerifiedTask]) -> list[str]:
    """Completed repairs per region: each must begin after the one before it ended.

    A region broken again after its repair gets a new task (a disturbance); two tasks of one
    region under way at once that both complete are one repair done twice. Times are the
    publishers' ``sent`` stamps (one clock on one host): the order one listener hears two
    publishers in need not be the order they spoke in.
    """
    began: dict[str, float] = {}
    for t in tasks:  # a task sent again keeps its first time
        began[t.id] = min(began.get(t.id, t.sent), t.sent)
    ended: dict[str, float] = {}
    for x in seen:
        if isinstance(x, m.ExecutionProgress) and x.status == "completed" and x.task_id in began:
            ended.setdefault(x.task_id, x.sent)
    by_region: dict[str, list[str]] = {}
    for t in tasks:
        if t.id in ended and t.id not in by_region.setdefault(t.region, []):
            by_region[t.region].append(t.id)
    problems = []
    for region, ids in sorted(by_region.items()):
        ids.sort(key=lambda i: began[i])
        for before, after in pairwise(ids):
            if began[after] < ended[before]:
                problems.append(f"{region} repaired twice at once: {before} and {after} both completed")
    return problems


def writer_of(keys: Keys, key: str) -> str:
    """The identity (of the built-in launch file) that may put ``key``: sensors first."""
    from mrta.runtime.keys import matches
    from mrta.runtime.security.policy import KEY_POLICY

    for name, policy in KEY_POLICY.items():
        if policy.put and matches(getattr(keys, name)(), key):
            return "sensor" if "sensor" in policy.put else policy.put[0]
    return "sensor"  # heartbeats: nobody else's to forge, so the router drops them


def running_site(*overrides: tuple[str, str, str]):
    """Fixture body: a ``Site`` that is always closed, whatever the test did."""
    site = None
    try:
        site = Site(*overrides)
        yield site
    finally:
        if site is not None:
            site.close()
