"""Durations as people read and write them, in one place: the long form of messages (``2 h 05 min``),
the compact form of table columns and progress lines (``2h05m``), and the ``--for`` and ``--until``
parsers.

Pure functions of a number of seconds; every command that shows or takes a duration calls these.
"""

from __future__ import annotations

import math
import re

from lqrrepro.errors import LqrreproError


def format_duration(seconds: float) -> str:
    """``3 d 4 h``, ``2 h 05 min``, ``7 min 30 s``, ``12 s`` (rounded to the second)."""
    s = int(round(seconds))
    if s >= 86400:
        return f"{s // 86400} d {s // 3600 % 24} h"
    if s >= 3600:
        return f"{s // 3600} h {s // 60 % 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"


def format_compact(seconds: float, *, days: bool = False) -> str:
    """``2h05m`` from an hour on, else ``7m30s`` (whole seconds, cut not rounded), a negative duration
    with a leading ``-``; with ``days``, ``3d04h`` from a day on. For columns, where width counts."""
    s = int(abs(seconds))
    if days and s >= 86400:
        text = f"{s // 86400}d{s // 3600 % 24:02d}h"
    elif s >= 3600:
        text = f"{s // 3600}h{s // 60 % 60:02d}m"
    else:
        text = f"{s // 60}m{s % 60:02d}s"
    return text if seconds >= 0 else f"-{text}"


DURATION_FORMS = "a number and a unit, e.g. 2h30m, 90m, 45s, 1.5h or 1d (units d, h, m, s)"
_DURATION_PART = re.compile(r"(\d+(?:\.\d*)?|\.\d+)([dhms])")
_DURATION_UNITS = {"d": 86400.0, "h": 3600.0, "m": 60.0, "s": 1.0}


def parse_duration(text: str, option: str = "--for") -> float:
    """Seconds in ``text``: parts of a number and a unit, largest unit first (``2h30m``, ``90m``,
    ``45s``, ``1.5h``, ``1d12h``). Anything else, or no time at all, is an :class:`LqrreproError` that
    names ``option`` and the value. :func:`format_duration` writes the other way."""
    value = text.strip().lower()
    parts = _DURATION_PART.findall(value)  # [(number, unit)]
    units = "".join(u for _, u in parts)
    ordered = units == "".join(u for u in "dhms" if u in units)  # each unit once, the largest first
    if parts and ordered and "".join(n + u for n, u in parts) == value:
        seconds = math.fsum(float(n) * _DURATION_UNITS[u] for n, u in parts)
        if seconds > 0:
            return seconds
        raise LqrreproError(f"{option} {text}: the time must be more than 0; use {DURATION_FORMS}")
    if value.startswith("-"):
        raise LqrreproError(f"{option} {text}: the time must be more than 0; use {DURATION_FORMS}")
    if re.fullmatch(r"\d+(\.\d*)?", value):
        if float(value) == 0:
            raise LqrreproError(f"{option} {text}: the time must be more than 0; use {DURATION_FORMS}")
        raise LqrreproError(f"{option} {text}: give a unit, e.g. {text}s or {text}m; use {DURATION_FORMS}")
    raise LqrreproError(f"{option} {text}: not a duration; use {DURATION_FORMS}")


UNTIL_FORMS = (
    "HH:MM or HH:MM:SS (the next such local time, e.g. 06:45), or an ISO date-time (2026-12-24T06:45)"
)


def parse_until(text: str, now: float, option: str = "--until") -> float:
    """The Unix time ``text`` names, after ``now`` (a Unix time): ``HH:MM`` or ``HH:MM:SS`` is the next
    such local time (today, or tomorrow if it has passed); an ISO date-time is local time unless it
    carries an offset and must lie after ``now``. Otherwise an :class:`LqrreproError` naming the value."""
    import datetime as dt

    value = text.strip()
    clock = re.fullmatch(r"(\d{1,2}):(\d{2})(?::(\d{2}))?", value)
    if clock:
        hour, minute, second = int(clock.group(1)), int(clock.group(2)), int(clock.group(3) or 0)
        if hour > 23 or minute > 59 or second > 59:
            raise LqrreproError(f"{option} {text}: not a time of day; use {UNTIL_FORMS}")
        today = dt.datetime.fromtimestamp(now)
        for day in (today, today + dt.timedelta(days=1)):
            at = day.replace(hour=hour, minute=minute, second=second, microsecond=0)
            if at.timestamp() > now:
                break
        return at.timestamp()
    try:
        at = dt.datetime.fromisoformat(value)
    except ValueError:
        raise LqrreproError(f"{option} {text}: not a time; use {UNTIL_FORMS}") from None
    if at.timestamp() <= now:
        raise LqrreproError(
            f"{option} {text}: that time has passed (it is {dt.datetime.fromtimestamp(now):%Y-%m-%d %H:%M} "
            f"here); use {UNTIL_FORMS}"
        )
    return at.timestamp()
