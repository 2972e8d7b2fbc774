"""Standing photos of a session and its photo alignment (issue 6): upload, detections and annotated
images, markers moved by hand, save → re-analysis with the alignment.

Photos are patient data: they are reached only through a session of the user's clinic (another clinic's
session is a 404, as everywhere), and every upload, view, change and save is audited.  Marker coordinates
are pixels of the upright (EXIF-turned) image — the one ``…/image`` returns — x to the right, y down.
"""

from __future__ import annotations

import logging
from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, HTTPException, Request, Response, UploadFile
from sqlalchemy import select

from backend.api.deps import CurrentUser, DbDep, RowId, client_address
from backend.api.routers.sessions import get_session_or_404
from backend.api.schemas.photos import AlignmentOut, AlignmentSaved, PhotoOut, PhotoPatch, PhotosOut, View
from backend.db.models import Analysis, SessionAlignment, SessionPhoto
from backend.services import audit
from backend.services.photos import (
    PhotoRejected,
    current_alignment,
    current_photos,
    move_markers,
    remove_alignment,
    save_alignment,
    store_photo,
)
from backend.services.staging import safe_filename
from backend.services.uploads import request_reanalysis

router = APIRouter(tags=["photos"])
log = logging.getLogger("genulab.api")


def _photo_out(sess_id: int, row: SessionPhoto) -> PhotoOut:
    det = row.detection or {}
    base = f"/api/sessions/{sess_id}/photos/{row.view}"
    return PhotoOut(id=row.id, view=row.view, filename=row.filename, size_bytes=row.size_bytes, width=row.width,
                    height=row.height, exif_orientation=row.exif_orientation, roll_deg=row.roll_deg,
                    facing=row.facing, uploaded_at=row.uploaded_at, updated_at=row.updated_at,
                    ok=not row.problems and bool(row.tilts), markers=row.points or {},
                    candidates=det.get("candidates") or {}, problems=list(row.problems or []), tilts=row.tilts,
                    plausibility=det.get("plausibility"),
                    image_url=f"{base}/image?v={row.id}",
                    annotated_url=f"{base}/annotated?v={row.id}-{int(row.updated_at.timestamp())}")


def _alignment_out(db, sess, row: SessionAlignment | None) -> AlignmentOut | None:
    if row is None:
        return None
    current = db.get(Analysis, sess.current_analysis_id) if sess.current_analysis_id else None
    return AlignmentOut(id=row.id, created_at=row.created_at, side_photo_id=row.side_photo_id,
                        front_photo_id=row.front_photo_id, standing_angles_deg=row.document["standing_angles_deg"],
                        document=row.document,
                        used_by_current_result=bool(current is not None and current.alignment_id == row.id))


def _photo_or_404(db, sess, view: str) -> SessionPhoto:
    row = current_photos(db, sess.id)[view]
    if row is None:
        raise HTTPException(404, f"no {view} photo uploaded for session {sess.id}")
    return row


@router.get("/sessions/{session_id}/photos", response_model=PhotosOut)
def list_photos(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> PhotosOut:
    """The current side and front photos (detections, tilts, problems) and the saved alignment."""
    sess = get_session_or_404(db, user, session_id)
    photos = current_photos(db, sess.id)
    current = db.get(Analysis, sess.current_analysis_id) if sess.current_analysis_id else None
    calibration = (current.quality or {}).get("calibration") if current is not None else None
    out = PhotosOut(session_id=sess.id, **{v: _photo_out(sess.id, r) if r else None for v, r in photos.items()},
                    alignment=_alignment_out(db, sess, current_alignment(db, sess.id)), calibration=calibration)
    audit.record(db, user, "photos_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    return out


@router.put("/sessions/{session_id}/photos/{view}", response_model=PhotoOut, status_code=201,
            responses={413: {"description": "upload too large"},
                       422: {"description": "not a usable image, or clearly another view or the other leg "
                                             "(the message says why and what to do)"}})
def upload_photo(session_id: RowId, view: View, request: Request, user: CurrentUser, db: DbDep,
                 file: Annotated[UploadFile, File(description="the photo (JPEG, PNG or WebP)")],
                 roll_deg: Annotated[float | None, Form(ge=-30, le=30, description=(
                     "the phone's roll when the photo was taken, degrees (true down's angle from the image's "
                     "down, counter-clockwise on screen); omit if unknown"))] = None,
                 facing: Annotated[Literal["right", "left"] | None, Form(description=(
                     "side photo: the image edge the patient faces (default: the measured leg's side)"))] = None,
                 ) -> PhotoOut:
    """Upload (or replace) the side or front photo; markers are detected at once.  Marker problems (one
    missing, two candidates, …) do not reject the photo: they are listed in ``problems`` and the markers
    can be placed by hand with PATCH.  A photo that clearly is the other view (a side photo in the front
    slot) or of the other leg is refused with 422 saying what it looks like and what to do; when the
    check is unsure the photo is kept and ``plausibility.note`` says so.  The previous photo of the view is
    kept in the database."""
    sess = get_session_or_404(db, user, session_id)
    content = file.file.read()
    name = safe_filename(file.filename, 0)
    try:
        row = store_photo(db, sess, user_id=user.id, view=view, filename=name, content=content, roll_deg=roll_deg,
                          facing=facing)
    except PhotoRejected as exc:
        raise HTTPException(422, str(exc)) from None     # the message names the photo itself
    audit.record(db, user, "photo_uploaded", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), view=view, photo_id=row.id, filename=name)
    db.commit()
    return _photo_out(sess.id, row)


@router.get("/sessions/{session_id}/photos/{view}", response_model=PhotoOut)
def get_photo(session_id: RowId, view: View, request: Request, user: CurrentUser, db: DbDep) -> PhotoOut:
    sess = get_session_or_404(db, user, session_id)
    row = _photo_or_404(db, sess, view)
    audit.record(db, user, "photos_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), view=view)
    db.commit()
    return _photo_out(sess.id, row)


def _image_response(data: bytes, media_type: str) -> Response:
    # patient data: never cached by shared caches
    return Response(data, media_type=media_type, headers={"Cache-Control": "private, no-store"})


@router.get("/sessions/{session_id}/photos/{view}/image", response_class=Response,
            responses={200: {"content": {"image/jpeg": {}}}})
def get_photo_image(session_id: RowId, view: View, request: Request, user: CurrentUser, db: DbDep) -> Response:
    """The photo upright (EXIF orientation applied) as JPEG: the image the marker coordinates refer to."""
    from backend.photo.image import encode_jpeg, load_photo

    sess = get_session_or_404(db, user, session_id)
    row = _photo_or_404(db, sess, view)
    body = encode_jpeg(load_photo(row.content, row.filename).bgr, 92)
    audit.record(db, user, "photo_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), view=view, photo_id=row.id, kind="image")
    db.commit()
    return _image_response(body, "image/jpeg")


@router.get("/sessions/{session_id}/photos/{view}/original", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}}})
def get_photo_original(session_id: RowId, view: View, request: Request, user: CurrentUser, db: DbDep) -> Response:
    """The uploaded file, byte for byte."""
    sess = get_session_or_404(db, user, session_id)
    row = _photo_or_404(db, sess, view)
    audit.record(db, user, "photo_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), view=view, photo_id=row.id, kind="original")
    db.commit()
    resp = _image_response(row.content, "application/octet-stream")
    resp.headers["Content-Disposition"] = f'attachment; filename="{row.filename}"'
    return resp


@router.get("/sessions/{session_id}/photos/{view}/annotated", response_class=Response,
            responses={200: {"content": {"image/jpeg": {}}}})
def get_photo_annotated(session_id: RowId, view: View, request: Request, user: CurrentUser, db: DbDep) -> Response:
    """What was found, drawn on a ≤ 1600 px copy (markers, other candidates, lines, tilts, problems)."""
    sess = get_session_or_404(db, user, session_id)
    row = _photo_or_404(db, sess, view)
    audit.record(db, user, "photo_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), view=view, photo_id=row.id, kind="annotated")
    db.commit()
    return _image_response(row.annotated or b"", "image/jpeg")


@router.patch("/sessions/{session_id}/photos/{view}", response_model=PhotoOut,
              responses={422: {"description": "a marker outside the image, or a bad value"}})
def patch_photo(session_id: RowId, view: View, body: PhotoPatch, request: Request, user: CurrentUser,
                db: DbDep) -> PhotoOut:
    """Move markers by hand (or back to the detected ones), change the camera roll or the facing; the
    tilts and the annotated image are recomputed.  Nothing is used until the alignment is saved."""
    sess = get_session_or_404(db, user, session_id)
    row = _photo_or_404(db, sess, view)
    markers = {k: (None if v is None else (v.x, v.y)) for k, v in body.markers.items()}
    kw = {}
    if "roll_deg" in body.model_fields_set:
        kw["roll_deg"] = body.roll_deg
    if "facing" in body.model_fields_set:
        kw["facing"] = body.facing
    try:
        move_markers(db, sess, row, markers, **kw)
    except PhotoRejected as exc:
        raise HTTPException(422, str(exc)) from None
    audit.record(db, user, "photo_markers_changed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), view=view, photo_id=row.id,
                 markers={k: (None if v is None else [round(v[0], 1), round(v[1], 1)]) for k, v in markers.items()},
                 **{k: v for k, v in kw.items()})
    db.commit()
    return _photo_out(sess.id, row)


def _queue_reanalysis(request: Request, db, sess) -> tuple[int, bool]:
    """(analysis id, whether it must be enqueued after the commit): a queued analysis that has not started
    will read the newest alignment when it runs, so it is reused; otherwise a new one is requested (one that
    is running keeps its calibration, and the new one supersedes it when done)."""
    queued = db.scalar(select(Analysis).where(Analysis.session_id == sess.id, Analysis.status == "queued")
                       .order_by(Analysis.id.desc()).limit(1))
    if queued is not None:
        return queued.id, False
    return request_reanalysis(db, sess.id).id, True


def _enqueue(request: Request, analysis_id: int) -> None:
    try:
        request.app.state.queue.enqueue_analysis(analysis_id)
    except Exception:   # queue unreachable: stored; the recovery loop enqueues it later
        log.warning("could not enqueue analysis %s", analysis_id, exc_info=True)


@router.get("/sessions/{session_id}/alignment", response_model=AlignmentOut,
            responses={404: {"description": "no photo alignment saved"}})
def get_alignment(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> AlignmentOut:
    sess = get_session_or_404(db, user, session_id)
    row = current_alignment(db, sess.id)
    if row is None:
        raise HTTPException(404, f"no photo alignment saved for session {sess.id}")
    audit.record(db, user, "photos_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), alignment_id=row.id)
    db.commit()
    return _alignment_out(db, sess, row)


@router.post("/sessions/{session_id}/alignment", response_model=AlignmentSaved, status_code=202,
             responses={409: {"description": "a photo is missing or cannot be used (the message says why)"}})
def post_alignment(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> AlignmentSaved:
    """Save the alignment from the two current photos and re-analyse the session with it (the current
    result is served until the new one is done)."""
    sess = get_session_or_404(db, user, session_id)
    try:
        row = save_alignment(db, sess, user_id=user.id)
    except PhotoRejected as exc:
        raise HTTPException(409, str(exc)) from None
    analysis_id, enqueue = _queue_reanalysis(request, db, sess)
    audit.record(db, user, "alignment_saved", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), alignment_id=row.id, analysis_id=analysis_id,
                 standing_angles_deg=row.document["standing_angles_deg"])
    db.commit()
    if enqueue:
        _enqueue(request, analysis_id)
    return AlignmentSaved(alignment=_alignment_out(db, sess, row), analysis_id=analysis_id, status="queued")


@router.delete("/sessions/{session_id}/alignment", response_model=AlignmentSaved, status_code=202,
               responses={404: {"description": "no photo alignment saved"}})
def delete_alignment(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> AlignmentSaved:
    """Stop using the photo alignment (it is kept, marked removed) and re-analyse with the default
    standing calibration."""
    sess = get_session_or_404(db, user, session_id)
    row = remove_alignment(db, sess.id, user_id=user.id)
    if row is None:
        raise HTTPException(404, f"no photo alignment saved for session {sess.id}")
    analysis_id, enqueue = _queue_reanalysis(request, db, sess)
    audit.record(db, user, "alignment_removed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), alignment_id=row.id, analysis_id=analysis_id)
    db.commit()
    if enqueue:
        _enqueue(request, analysis_id)
    return AlignmentSaved(alignment=None, analysis_id=analysis_id, status="queued")
