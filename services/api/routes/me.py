"""``GET /api/me``: who the token belongs to (the dashboard shows what the role may do)."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from services.api.deps import CurrentToken

router = APIRouter(tags=["auth"])


class Me(BaseModel):
    name: str
    role: str
    token_id: int


@router.get("/api/me", response_model=Me)
def me(who: CurrentToken) -> Me:
    return Me(name=who.name, role=who.role.value, token_id=who.token_id)
