"""The "did you mean" hint of every error about an unknown name (config key, scene, field)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(
    word: str, options: Iterable[str], *, n: int = 1, cutoff: float = 0.6, ignore_case: bool = False
) -> str:
    """``" (did you mean 'x'?)"`` naming up to ``n`` of ``options`` close to ``word``, else ``""``.

    Closeness is difflib's ratio (``cutoff`` as in :func:`difflib.get_close_matches`). With
    ``ignore_case`` the comparison is case-insensitive but the hint keeps the option's own
    spelling, so ``"n"`` suggests ``"N"``. Append it to the message, e.g.
    ``f"unknown scene {name!r}{did_you_mean(name, known)}"``; callers that want to list the
    options when nothing is close write ``did_you_mean(...) or f" (expected one of: ...)"``.
    """
    options = [str(o) for o in options]
    if ignore_case:
        by_key = {o.lower(): o for o in reversed(options)}  # first spelling wins on a clash
        close = [by_key[c] for c in difflib.get_close_matches(word.lower(), list(by_key), n=n, cutoff=cutoff)]
    else:
        close = difflib.get_close_matches(word, options, n=n, cutoff=cutoff)
    return f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
