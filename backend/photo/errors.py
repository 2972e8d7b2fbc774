"""The one error type of the photo alignment: a one-line reason naming the photo, plus what was found."""

from __future__ import annotations


class PhotoError(ValueError):
    """A photo that cannot give the segment tilts.  ``str(err)`` names the photo and says why and what to do.

    ``annotated``: JPEG bytes of the photo with what was found drawn on it (None when the file is not an
    image at all); ``photo``: "side" or "front" (or None); ``detection``: the partial
    :class:`backend.photo.detect.PhotoDetection` when markers were searched for.
    """

    def __init__(self, message: str, *, photo: str | None = None, annotated: bytes | None = None,
                 detection=None) -> None:
        super().__init__(message)
        self.photo = photo
        self.annotated = annotated
        self.detection = detection
        self.reason = message
