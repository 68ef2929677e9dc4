"""Reject JSON bodies with repeated object keys.

``json.loads`` keeps the last of two ``"+x"`` faces silently; a fixture that
sends a face twice has a bug we must report, not hide.
"""

from __future__ import annotations

import json

from fastapi import Request

from ..core.errors import InputError


def _hook(path):
    def hook(pairs):
        seen = set()
        for k, _ in pairs:
            if k in seen:
                raise InputError(k if not path else f"{path}.{k}", f"key {k!r} appears twice in one object; send it once")
            seen.add(k)
        return dict(pairs)
    return hook


async def reject_duplicate_keys(request: Request) -> None:
    body = await request.body()
    if not body or b'"' not in body:
        return
    try:
        json.loads(body, object_pairs_hook=_hook(""))
    except InputError as exc:
        # Duplicates below the top level are faces/cases: name the container too.
        if exc.field in ("+x", "-x", "+y", "-y", "+z", "-z"):
            raise InputError(f"faces.{exc.field}", exc.message) from None
        raise
    except ValueError:
        return  # malformed JSON: FastAPI reports it with its position
