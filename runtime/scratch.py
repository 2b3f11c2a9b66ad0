"""Temporary directories of a run (credentials, journals) that outlive no one for long.

A launcher removes its own at stop; one killed by SIGKILL cannot. So each directory's
name carries the pid of the process that made it (``mrta-credentials-<pid>-…``), and
the next launcher removes those whose maker is gone. A directory of a live process, or
of another user, is never touched.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
from pathlib import Path

from mrta.runtime.lifeline import pid_alive

log = logging.getLogger("mrta.scratch")

PREFIXES = ("mrta-credentials", "mrta-state")
_NAME = re.compile(rf"^(?:{'|'.join(PREFIXES)})-(?:.*-)?pid(\d+)-")  # a site's name may come between


def make(prefix: str) -> Path:
    """A fresh 0700 directory named ``<prefix>-pid<ours>-…`` in the temporary folder."""
    return Path(tempfile.mkdtemp(prefix=f"{prefix}-pid{os.getpid()}-"))


def sweep(folder: str | Path | None = None) -> list[Path]:
    """Remove the run directories of processes that are gone; the ones removed."""
    root = Path(folder or tempfile.gettempdir())
    removed: list[Path] = []
    try:
        entries = list(root.iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = _NAME.match(entry.name)
        if match is None or pid_alive(int(match.group(1))):
            continue
        try:
            if entry.is_symlink() or not entry.is_dir() or entry.stat().st_uid != os.getuid():
                continue
        except OSError:
            continue
        shutil.rmtree(entry, ignore_errors=True)
        if not entry.exists():
            removed.append(entry)
    if removed:
        log.info("removed %d directory(ies) left by runs that were killed", len(removed))
    _sweep_empty_hang_files(root)
    return removed


_HANG = re.compile(r"^mrta-hang-(\d+)\.txt$")


def _sweep_empty_hang_files(root: Path) -> None:
    """The lifeline's dump files that stayed empty (their process was killed): nothing to tell."""
    for entry in root.glob("mrta-hang-*.txt"):
        match = _HANG.match(entry.name)
        try:
            if match and not pid_alive(int(match.group(1))) and entry.stat().st_size == 0:
                entry.unlink()
        except OSError:
            continue
