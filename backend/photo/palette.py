"""Marker colours: hue ranges in degrees (0–360) with minimum saturation and brightness (0–1).

A range whose start is above its end wraps through 0° (red: 345°→15°) and is thresholded as two ranges,
because OpenCV's hue axis is linear.  No white balance is applied before thresholding: a grey-world
correction shifts magenta towards blue on skin-dominated photos, so the ranges are instead wide enough for
warm and cool light (they were checked on the synthetic photos in tests/backend/photo).
"""

from __future__ import annotations

from dataclasses import dataclass

from backend.photo.errors import PhotoError

LANDMARKS = ("hip", "knee", "ankle")


@dataclass(frozen=True)
class MarkerColour:
    """``hue_deg`` (start, end) degrees, wrapping when start > end; ``min_saturation``/``min_value`` 0–1."""

    name: str
    hue_deg: tuple[float, float]
    min_saturation: float = 0.35
    min_value: float = 0.15

    @property
    def hue_ranges(self) -> list[tuple[float, float]]:
        """One or two non-wrapping (start, end) ranges, degrees."""
        lo, hi = self.hue_deg
        return [(lo, hi)] if lo <= hi else [(lo, 360.0), (0.0, hi)]

    @property
    def centre_hue_deg(self) -> float:
        lo, hi = self.hue_deg
        return (lo + ((hi - lo) % 360.0) / 2.0) % 360.0


# Skin is orange-red (hue ≈ 0–40°, saturation 0.15–0.65), so red and orange markers are unreliable on skin.
COLOURS = {
    "blue": MarkerColour("blue", (190.0, 262.0), 0.35, 0.12),
    "green": MarkerColour("green", (75.0, 170.0), 0.30, 0.12),
    "magenta": MarkerColour("magenta", (268.0, 345.0), 0.30, 0.12),
    "red": MarkerColour("red", (348.0, 12.0), 0.55, 0.15),
    "yellow": MarkerColour("yellow", (45.0, 70.0), 0.45, 0.25),
    "cyan": MarkerColour("cyan", (172.0, 198.0), 0.35, 0.12),
}

DEFAULT_PALETTE = {"hip": COLOURS["blue"], "knee": COLOURS["green"], "ankle": COLOURS["magenta"]}


def parse_colour(text: str, *, field: str = "palette") -> MarkerColour:
    """A colour name from :data:`COLOURS` or a hue range ``"START-END"`` in degrees (wrapping if START > END)."""
    t = str(text).strip().lower()
    if t in COLOURS:
        return COLOURS[t]
    parts = t.split("-")
    try:
        if len(parts) != 2:
            raise ValueError
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise PhotoError(f"{field}: {text!r} is neither a colour ({', '.join(COLOURS)}) nor a hue range "
                         "START-END in degrees") from None
    if not (0.0 <= lo <= 360.0 and 0.0 <= hi <= 360.0) or lo == hi:
        raise PhotoError(f"{field}: hue range {text!r} must have two different ends between 0 and 360 degrees")
    return MarkerColour(t, (lo, hi))


def parse_palette(spec: str | dict | None) -> dict[str, MarkerColour]:
    """``"hip=blue,knee=green,ankle=magenta"`` or ``{"hip": "blue", …}`` (missing landmarks keep their
    default) → {landmark: MarkerColour}.  :class:`PhotoError` naming the bad entry."""
    palette = dict(DEFAULT_PALETTE)
    if spec is None or spec == "" or spec == {}:
        return palette
    if isinstance(spec, str):
        items = {}
        for part in spec.split(","):
            if "=" not in part:
                raise PhotoError(f"palette: {part.strip()!r} must look like LANDMARK=COLOUR (e.g. hip=blue)")
            k, v = part.split("=", 1)
            items[k.strip().lower()] = v.strip()
    elif isinstance(spec, dict):
        items = {str(k).lower(): v for k, v in spec.items()}
    else:
        raise PhotoError("palette: expected LANDMARK=COLOUR pairs")
    for k, v in items.items():
        if k not in LANDMARKS:
            raise PhotoError(f"palette: unknown landmark {k!r}; expected {', '.join(LANDMARKS)}")
        palette[k] = parse_colour(v, field=f"palette {k}")
    for a in LANDMARKS:
        for b in LANDMARKS:
            if a < b and _overlap(palette[a], palette[b]):
                raise PhotoError(f"palette: the {a} and {b} colours overlap ({palette[a].name} and {palette[b].name}); "
                                 "each landmark needs its own colour")
    return palette


def _overlap(a: MarkerColour, b: MarkerColour) -> bool:
    return any(lo1 < hi2 and lo2 < hi1 for lo1, hi1 in a.hue_ranges for lo2, hi2 in b.hue_ranges)
