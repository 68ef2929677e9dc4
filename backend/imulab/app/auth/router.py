from __future__ import annotations

from fastapi import APIRouter

from .deps import AnyRole

router = APIRouter(prefix="/api", tags=["auth"])


@router.get("/me", summary="Who the caller is (name, role)")
def me(principal: AnyRole) -> dict:
    return {"name": principal.name, "role": principal.role, "token_id": principal.token_id}
