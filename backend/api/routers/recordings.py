"""Recording files before they become a session: what each holds, and which sensor is the thigh."""

from __future__ import annotations

from dataclasses import asdict
from typing import Annotated

from fastapi import APIRouter, File, HTTPException, UploadFile

from backend.api.deps import CurrentUser, SettingsDep
from backend.api.schemas.recordings import SensorPairingOut
from backend.formats.detect import describe_sensor_files
from backend.formats.errors import FormatError
from backend.services.staging import Staging, write_staged
from backend.services.uploads import upload_message

router = APIRouter(tags=["recordings"])


@router.post("/recordings/inspect", response_model=SensorPairingOut,
             responses={422: {"description": "the files cannot be read (the message names the file)"}})
def inspect_recording(user: CurrentUser, settings: SettingsDep,
                      files: Annotated[list[UploadFile], File(description="the files of one upload")],
                      ) -> SensorPairingOut:
    """The upload page asks this before it uploads: per file the device id, rate and duration, and the pairing
    the command line would make (``genulab analyze`` without ``--thigh-id``).  Nothing is stored."""
    if len(files) > 8:
        raise HTTPException(422, f"files: at most 8 files per session, got {len(files)}")
    staging = Staging(settings.ensure_data_dir() / "tmp", "inspect-")      # locked while in use (issue 15.8)
    try:
        staged = write_staged(staging.path, [(up.filename, up.file) for up in files])
        try:
            pairing = describe_sensor_files([s.path for s in staged])
        except FormatError as exc:
            raise HTTPException(422, upload_message(exc, {str(staging.path)})) from None
        # the user's own file names, not the staged ones
        names = {s.path.name: s.filename for s in staged}
        sensors = [dict(asdict(x), file=names.get(x.file, x.file)) for x in pairing.sensors]
        return SensorPairingOut(format=pairing.format, sensors=sensors, thigh=pairing.thigh, shank=pairing.shank,
                                decided_by=pairing.decided_by)
    finally:
        staging.cleanup()
