"""Who sent a sample, from its key; how old it is, from the receiver's clock.

The ACL lets an identity put readings and disturbances only under
``…/<region>/<its name>`` and heartbeats only under ``heartbeat/<its name>``
(``mrta.runtime.keys``), so the key, never a payload field, says who sent a sample. A
payload naming another sender (``source``, ``process``) is a forgery or a bug: it is
refused, counted with the decoder's drops (reason ``refused``) and logged once per sender
and reason, never acted on.

Time is the receiver's: a ``sent`` more than ``FUTURE`` seconds ahead of our clock is
refused (a reading stamped in the year 2500 must not outrank every later one), and one a
little ahead (clocks drift) is taken as sent now. Order by ``(epoch, seq)`` is kept only
within one sender (``mrta.runtime.messages.newer``). Every check is O(1): they run on the
path from a reading to a plan.
"""

from __future__ import annotations

import logging
import time
from typing import TypeVar

import msgspec

from mrta.runtime import messages as m
from mrta.runtime.logbound import short

log = logging.getLogger("mrta.security")

# Seconds a sender's clock may run ahead of the receiver's (NTP keeps hosts within ms).
FUTURE = 2.0
# (sender, reason) pairs already logged; beyond this many, refusals are only counted.
MAX_LOGGED = 1024
# Receipts kept, (kind, region, sender) cells: keys name any region, memory must not follow.
MAX_CELLS = 4096

Stamped = TypeVar("Stamped", m.ResourceReading, m.Disturbance)


class Gate:
    """The checks a receiver makes before it acts on a sample; refusals go to ``decoder``."""

    def __init__(self, decoder: m.Decoder, owner: str = "") -> None:
        self.decoder = decoder
        self.owner = owner
        self._logged: set[tuple[str, str]] = set()
        # (kind, region, sender) -> resource -> sent of the latest sample taken / the latest refused:
        # the receipts a consumer answers ``…/<region>/<sender>/ack`` with.
        self.heard: dict[tuple[str, str, str], dict[str, float]] = {}
        self.refused: dict[tuple[str, str, str], dict[str, m.Refusal]] = {}

    def refuse(self, what: str, key: str, sender: str, reason: str, detail: str) -> None:
        """Count a refused sample; log it the first time this sender gives this reason."""
        self.decoder.dropped["refused"] += 1
        seen = (sender, reason)
        if seen in self._logged:
            log.debug("refused %s on %s: %s", what, key, detail)
            return
        if len(self._logged) < MAX_LOGGED:
            self._logged.add(seen)
        log.warning(
            "%srefused %s on %s: %s (logged once per sender; %d refused so far)",
            f"{self.owner}: " if self.owner else "",
            what,
            short(key),
            short(detail),
            self.decoder.dropped["refused"],
        )

    def by_key(self, msg: Stamped, key: str) -> Stamped | None:
        """A reading or disturbance as its sender (the key's last chunk) really sent it, or None.

        ``…/<kind>/<region>/<sender>``: the payload's region and source must agree with the
        key (an empty source is filled in), and ``sent`` must not be ahead of our clock.
        """
        parts = key.split("/")
        what = type(msg).__name__
        if len(parts) != 5:
            self.refuse(what, key, key, "layout", "not under <kind>/<region>/<sender>")
            return None
        region, sender = parts[3], parts[4]
        if msg.source and msg.source != sender:
            self.refuse_sample(msg, key, "source", f"its payload says source={msg.source!r}, the key {sender!r}")
            return None
        if msg.region != region:
            self.refuse_sample(msg, key, "region", f"its payload says region={msg.region!r}, the key {region!r}")
            return None
        now = time.time()
        if msg.sent > now + FUTURE:
            self.refuse_sample(msg, key, "future", f"sent {msg.sent - now:.1f} s ahead of this host's clock")
            return None
        if msg.sent > now or not msg.source:
            # A clock a little fast: as if sent now, so it cannot outrank later samples.
            return msgspec.structs.replace(msg, source=sender, sent=min(msg.sent, now))
        return msg

    def took(self, msg: Stamped, key: str) -> None:
        """Say in the receipt for ``key``'s sender that we took ``msg`` (a repeat included).

        Called by the consumer once it has judged the sample, so a receipt never shows one
        it is about to refuse; a sample refused once stays refused, repeats too.
        """
        parts = key.split("/")
        if len(parts) != 5:
            return
        cell = (parts[2], parts[3], parts[4])
        refused = self.refused.get(cell, {}).get(msg.resource)
        if refused is not None and refused.sent == msg.sent:
            return
        heard = self.heard.get(cell)
        if heard is None and len(self.heard) < MAX_CELLS:
            heard = self.heard[cell] = {}
        if heard is not None:
            heard[msg.resource] = msg.sent

    def refuse_sample(self, msg: Stamped, key: str, reason: str, detail: str) -> None:
        """Refuse a reading or disturbance, and say so in the receipt its sender asks for."""
        parts = key.split("/")
        sender = parts[4] if len(parts) == 5 else key
        self.refuse(type(msg).__name__, key, sender, reason, detail)
        if len(parts) == 5:
            cell = (parts[2], parts[3], sender)
            if cell in self.refused or len(self.refused) < MAX_CELLS:
                self.refused.setdefault(cell, {})[msg.resource] = m.Refusal(sent=msg.sent, why=detail)
            self.heard.get(cell, {}).pop(msg.resource, None)

    def receipt(self, selector: str) -> list[tuple[str, bytes]]:
        """Answer ``…/<region>/<sender>/ack`` (on the bus thread): what we took from that sender."""
        parts = selector.split("?", 1)[0].split("/")
        if len(parts) != 6 or parts[5] != "ack" or "*" in parts[3] or "*" in parts[4]:
            return []  # a receipt is asked for one region and one sender
        cell = (parts[2], parts[3], parts[4])
        receipt = m.Receipt(
            region=parts[3],
            by=parts[4],
            heard=dict(self.heard.get(cell, {})),
            refused=dict(self.refused.get(cell, {})),
        )
        return [("/".join(parts), m.encode(m.stamp(receipt, self.owner)))]

    def heartbeat(self, hb: m.Heartbeat, key: str) -> m.Heartbeat | None:
        """A heartbeat of the process its key names (``heartbeat/<process>``), or None."""
        process = key.rsplit("/", 1)[-1]
        if hb.process != process:
            self.refuse("heartbeat", key, process, "process", f"its payload says process={hb.process!r}")
            return None
        return hb
