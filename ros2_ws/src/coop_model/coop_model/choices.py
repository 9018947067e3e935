"""A name checked against the names allowed, with the one probably meant: the wording
every option, parameter file and command shares (``unknown control law 'joint_spac'
(did you mean 'joint_space'?); known laws: ...``)."""
from __future__ import annotations

import difflib
from typing import Iterable, Sequence

__all__ = ["did_you_mean", "name_list", "check_unique", "check_names"]


def did_you_mean(name: object, known: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the known name closest to ``name``, whatever their
    case, or ``""`` when none is close (difflib's ratio below 0.6)."""
    by_lower = {}
    for option in known:
        by_lower.setdefault(str(option).lower(), option)
    close = difflib.get_close_matches(str(name).lower(), list(by_lower), n=1, cutoff=0.6)
    return f" (did you mean {by_lower[close[0]]!r}?)" if close else ""


def name_list(option: str, values: str | Sequence[str], error: type[Exception]) -> tuple[str, ...]:
    """The names a list option was given, as one argument or several, each of them
    separated by commas or spaces (``--laws a,b`` is ``--laws a b`` and ``--laws "a b"``);
    ``error`` for an empty name between two commas (``a,,b``)."""
    names: list[str] = []
    for value in [values] if isinstance(values, str) else values:
        parts = [part.strip() for part in value.split(",")]
        if len(parts) > 1 and not all(parts):
            raise error(f"{option}: an empty name in {value!r} (separate the names with "
                        f"commas or spaces)")
        names += [word for part in parts for word in part.split()]
    return tuple(names)


def check_unique(option: str, values: Sequence, error: type[Exception]) -> None:
    """``error`` naming ``option`` and the first value listed twice, if any."""
    seen = set()
    for value in values:
        if value in seen:
            raise error(f"{option}: {value!r} is listed twice; list each value once")
        seen.add(value)


def check_names(option: str, what: str, plural: str, names: Sequence[str],
                known: Sequence[str], error: type[Exception]) -> None:
    """``names`` is not empty, lists no name twice, and each is one of ``known``; else
    ``error``: ``--laws: unknown control law 'x' (did you mean ...); known laws: ...``
    (``what`` and ``plural`` name one and several; ``known`` listed in its order)."""
    listing = ", ".join(known)
    if not names:
        raise error(f"{option}: no {plural} given; known {plural}: {listing}")
    for name in names:
        if name not in known:
            raise error(f"{option}: unknown {what} {name!r}{did_you_mean(name, known)}; "
                        f"known {plural}: {listing}")
    check_unique(option, names, error)
