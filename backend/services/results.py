"""The stored result of an analysis: an ``.npz`` of float64 arrays (the same numbers the CLI writes)."""

from __future__ import annotations

import io
import logging

import numpy as np

from backend.formats.angles_csv import ANGLE_COLUMNS

log = logging.getLogger("genulab.jobs")


def encode_result(kinematics) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **{c: np.asarray(getattr(kinematics, c), dtype=np.float64) for c in ANGLE_COLUMNS})
    return buf.getvalue()


def decode_result(blob: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(blob)) as z:
        return {c: z[c] for c in ANGLE_COLUMNS}
