"""``/maps/{map}/retention``: a map's retention policy (admin only): show it, set it, apply it."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from react_sg_client.schemas import RetentionRead, RetentionRunRead, RetentionUpdate
from service import retention
from service.api.deps import MapDep, ResourcesDep, SessionDep
from service.auth import require_admin

router = APIRouter(prefix="/maps/{map_name}/retention", tags=["retention"], dependencies=[Depends(require_admin)])


def retention_read(status: retention.RetentionStatus) -> RetentionRead:
    """The API view of a map's policy and usage."""
    usage = status.usage
    return RetentionRead(
        keep_sessions=status.keep_sessions,
        applied_sessions=status.applied_sessions,
        frames_kept=usage.frames_kept,
        frames_dropped=usage.frames_reduced,
        frame_bytes=usage.frame_bytes,
        kept_bytes=usage.reduced_bytes,
        frames_due=usage.frames_due,
    )


@router.get("", operation_id="get_retention")
def get_retention(map_info: MapDep, db: SessionDep) -> RetentionRead:
    """The map's retention policy, the whole and reduced frames it keeps, and how many its next run reduces."""
    return retention_read(retention.get_status(db, map_id=map_info.id))


@router.put("", operation_id="set_retention")
def set_retention(body: RetentionUpdate, map_info: MapDep, db: SessionDep) -> RetentionRead:
    """Set the policy (``keep_sessions``: the last N applied sessions keep whole frames; null: all). Drops nothing."""
    return retention_read(retention.set_policy(db, map_id=map_info.id, keep_sessions=body.keep_sessions))


@router.post("/apply", operation_id="apply_retention")
def apply_retention(map_info: MapDep, resources: ResourcesDep) -> RetentionRunRead:
    """Apply the policy now, in batches of frames (one transaction each); answers what was dropped. Idempotent."""
    outcome = retention.apply_retention(resources.sessions, map_id=map_info.id)
    return RetentionRunRead(
        keep_sessions=outcome.keep_sessions,
        frames_dropped=outcome.frames_dropped,
        bytes_dropped=outcome.bytes_dropped,
        kept_bytes=outcome.kept_bytes,
    )
