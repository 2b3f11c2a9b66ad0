"""Bounded logs (issue 20, item 3): repeated warnings rate-limited, bus values cut short."""

from __future__ import annotations

import logging

from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryHub
from mrta.runtime.logbound import SHORT, Limiter, install, short
from tests.test_processes import build


def test_a_repeated_warning_is_logged_a_few_times_then_counted(caplog):
    now = [0.0]
    limiter = Limiter(logging.getLogger("test.limited"), first=3, every=5.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="test.limited"):
        for i in range(1000):
            now[0] = i * 0.01  # 10 s of a flood at 100 a second
            limiter.warning("unknown", "reading for unknown %s", i)
    lines = [r.getMessage() for r in caplog.records]
    assert lines[:2] == ["reading for unknown 0", "reading for unknown 1"]
    assert "more like it are counted" in lines[2]
    assert len(lines) == 4 and lines[3] == "reading for unknown 502 (and 499 more like it in 5 s)"  # one per 5 s
    assert limiter.count("unknown") == 1000


def test_a_huge_value_from_the_bus_makes_a_short_line(chemlab, caplog):
    huge = "x" * 200_000
    assert len(short(huge)) < SHORT + 30 and short(huge).endswith(f"(+{200_000 - SHORT} chars)")
    monitor = build("monitor", chemlab, MemoryHub())
    with caplog.at_level(logging.WARNING):
        for _ in range(50):
            monitor.on_reading(m.ResourceReading(region=huge, resource="water", amount=1.0), "")
    assert 1 <= len(caplog.records) <= 3  # refused and counted, logged once per sender (or the first few)
    assert all(len(r.getMessage()) < 400 for r in caplog.records)
    monitor.bus.close()


def test_every_record_is_bounded_once_installed(capsys):
    root = logging.getLogger()
    handler = logging.StreamHandler()
    root.addHandler(handler)
    try:
        install()
        logging.getLogger("test.bounded").warning("refused %s: %s", "y" * 100_000, {"k": "z" * 100_000})
    finally:
        root.removeHandler(handler)
    line = capsys.readouterr().err
    assert len(line) < 5000 and "chars)" in line
