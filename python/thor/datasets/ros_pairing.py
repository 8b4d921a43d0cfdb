"""Nearest-stamp pairing of a message stream, in bounded memory.

A recording is read as one stream in log-time order.  Each *primary* message (a depth image)
is paired, per partner topic (colour, labels), with the partner message whose header stamp is
nearest to its own, within ``tolerance_ns``, among the partner messages logged at most
``lag_ns`` before or after it (ties: the earlier stamp).  A primary is answered as soon as
its answer cannot change: every partner topic has shown a stamp at or past ``stamp +
tolerance`` (header stamps increase along each topic, as drivers publish them), or the
stream has moved ``lag_ns`` past it, or the stream ended.  Memory holds the messages of at
most about ``lag_ns`` of recording, whatever its length.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["NearestPairing", "Paired"]


@dataclass(frozen=True)
class _Item:
    stamp: int
    log: int
    value: Any


@dataclass(frozen=True)
class Paired:
    """A primary message (``value``, its header ``stamp`` and ``log`` time, ns) and, per
    partner topic, the paired partner's value or ``None``."""

    value: Any
    stamp: int
    log: int
    partners: dict[str, Any]


class NearestPairing:
    """Pairs primaries with partners as the module docstring says; feed it the stream in log
    order with :meth:`add_primary` / :meth:`add_partner` (each returns the primaries answered
    so far, in primary order), then :meth:`finish`."""

    def __init__(self, partners: Sequence[str], tolerance_ns: int, lag_ns: int) -> None:
        self.tolerance = int(tolerance_ns)
        self.lag = int(lag_ns)
        self._pending: deque[_Item] = deque()
        self._buffers: dict[str, deque[_Item]] = {t: deque() for t in partners}
        self._last: dict[str, int | None] = dict.fromkeys(partners)
        self._now: int | None = None
        self._last_primary: int | None = None

    def _tick(self, log: int) -> None:
        self._now = log if self._now is None else max(self._now, log)

    def add_primary(self, stamp: int, log: int, value: Any) -> list[Paired]:
        """A primary message; returns the primaries now answered."""
        self._tick(log)
        self._pending.append(_Item(stamp, log, value))
        self._last_primary = stamp
        return self._drain(final=False)

    def add_partner(self, topic: str, stamp: int, log: int, value: Any) -> list[Paired]:
        """A message of partner ``topic``; returns the primaries now answered."""
        self._tick(log)
        self._buffers[topic].append(_Item(stamp, log, value))
        last = self._last[topic]
        self._last[topic] = stamp if last is None else max(last, stamp)
        return self._drain(final=False)

    def finish(self) -> list[Paired]:
        """The end of the stream: every pending primary, answered."""
        return self._drain(final=True)

    def buffered(self) -> int:
        """Messages held (pending primaries and partner candidates)."""
        return len(self._pending) + sum(len(b) for b in self._buffers.values())

    def _ready(self, item: _Item) -> bool:
        assert self._now is not None
        if self._now > item.log + self.lag:
            return True
        return all(last is not None and last >= item.stamp + self.tolerance for last in self._last.values())

    def _answer(self, item: _Item) -> Paired:
        partners: dict[str, Any] = {}
        for topic, buf in self._buffers.items():
            best: _Item | None = None
            for cand in buf:
                dt = abs(cand.stamp - item.stamp)
                if dt > self.tolerance or abs(cand.log - item.log) > self.lag:
                    continue
                if best is None or (dt, cand.stamp) < (abs(best.stamp - item.stamp), best.stamp):
                    best = cand
            partners[topic] = None if best is None else best.value
        return Paired(item.value, item.stamp, item.log, partners)

    def _drain(self, final: bool) -> list[Paired]:
        out: list[Paired] = []
        while self._pending and (final or self._ready(self._pending[0])):
            out.append(self._answer(self._pending.popleft()))
        self._prune()
        return out

    def _prune(self) -> None:
        """Drop the partners no pending or future primary can be paired with."""
        ref_stamp: int | None
        if self._pending:
            ref_log, ref_stamp = self._pending[0].log, self._pending[0].stamp
        else:
            assert self._now is not None
            ref_log, ref_stamp = self._now, self._last_primary
        for buf in self._buffers.values():
            while buf and (
                buf[0].log < ref_log - self.lag or (ref_stamp is not None and buf[0].stamp < ref_stamp - self.tolerance)
            ):
                buf.popleft()
