"""What an analysis can warn about: one table of codes, each with the clinician's title and meaning.

A warning is an :class:`AnalysisWarning` — a stable ``code`` from :data:`WARNING_KINDS` and the estimator's
full ``text`` for this recording (numbers included).  Screens and reports look the code up in the table for
the plain-word title and what it means for the angles; they never parse the text.  The table is served by
the API (``GET /api/warnings``), so the dashboard and the PDF report read the same words.

Readers of files (``backend.formats``) and the live recorder (``backend.devices``) attach their own notes
to :attr:`Recording.warnings` with the ``input_*`` codes.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class WarningKind:
    """``title``: a few words a clinician reads first; ``meaning``: one or two sentences on what it means
    for the angles and what to do."""

    code: str
    title: str
    meaning: str


@dataclass(frozen=True)
class AnalysisWarning:
    """One warning of one analysis: ``code`` (a key of :data:`WARNING_KINDS`) and the full ``text``."""

    code: str
    text: str

    def __post_init__(self) -> None:
        if self.code not in WARNING_KINDS:
            raise ValueError(f"unknown warning code {self.code!r}")

    def __str__(self) -> str:
        return self.text

    @property
    def kind(self) -> WarningKind:
        return WARNING_KINDS[self.code]

    def to_dict(self) -> dict:
        return {"code": self.code, "text": self.text}

    @classmethod
    def from_dict(cls, value: dict | str) -> AnalysisWarning:
        """From :meth:`to_dict`'s output; a bare string (a note from before codes existed) becomes a note."""
        if isinstance(value, str):
            return cls("note", value)
        return cls(str(value["code"]), str(value["text"]))


_KINDS = (
    # the estimator's own
    WarningKind("band_widened", "Wider uncertainty band",
                "This recording is outside what the band was calibrated on (no quiet standing, a vertical "
                "knee axis, vibrating sensors, or sensors that fit the knee model worse than any calibration "
                "recording), so the shaded band was widened to at least twice its usual width. The reasons "
                "follow; where they say so, even the wider band may be too narrow."),
    # older analyses gave the misfit its own warning; rows stored then still carry this code
    # (newer analyses say it inside band_widened, so one recording gets one statement about its band)
    WarningKind("band_may_be_narrow", "Uncertainty band may be too narrow",
                "The two sensors fit the knee model worse than any recording the band was calibrated on, so the "
                "band was widened further, and the real error may still be larger."),
    WarningKind("sensor_vibration", "Sensor vibrating on its strap",
                "A sensor rattled on its segment (a loose strap), so the signals were smoothed to what a knee "
                "does; strap it tighter for the next recording."),
    WarningKind("no_standing", "No quiet standing at the start",
                "Angles are relative to the quietest posture of the recording, not to upright standing."),
    WarningKind("not_a_knee", "Sensors may be misplaced",
                "Check that one sensor is on the thigh and one on the shank of the same leg and that neither "
                "slipped. The angles are not reliable."),
    WarningKind("sensors_swapped", "Thigh and shank sensors probably swapped",
                "The knee centre lies above the sensor named thigh and below the one named shank, the reverse of "
                "a real leg. Flexion looks right either way, but varus/valgus and rotation then have the wrong "
                "sign. Swap the two sensors and analyse again."),
    WarningKind("vertical_axis", "Not a standing knee", "Only the flexion angle is meaningful in this recording."),
    WarningKind("little_flexion", "Little knee bending",
                "Varus/valgus and rotation are less reliable when the knee hardly bends."),
    WarningKind("saturation", "Sensor out of range",
                "During the fastest movements a sensor hit its limit; angles there may be wrong."),
    WarningKind("photo_not_used", "Photo alignment not used",
                "The angles are relative to the standing pose, not to the photos."),
    WarningKind("photo_without_standing", "Photos and sensors may show different postures",
                "No quiet standing was found, so the photos must show the quietest posture of the recording for "
                "the standing angles to be right."),
    # the readers' (backend.formats, devices)
    WarningKind("input_samples_filled", "Dropped samples filled in",
                "A few samples were missing and were filled in from their neighbours; the text gives, per "
                "sensor, the share filled and the longest gap. So few and short, they hardly change the angles."),
    WarningKind("input_mostly_filled", "Many samples were filled in",
                "Many samples were missing (a tenth or more of a sensor's), or a gap was long (over 50 ms), "
                "and they were filled in from their neighbours: the curves in the filled parts are "
                "interpolated, not measured, and the uncertainty band does not account for them. Keep the "
                "sensors in range of the receiver (and charged) and record again if those parts matter."),
    WarningKind("input_trimmed", "Only the time both sensors recorded",
                "One sensor started earlier or stopped later than the other; that part was left out, so the "
                "angles cover a little less than the whole recording."),
    WarningKind("input_capture_ended_early", "Recording ended early",
                "The live recording stopped by itself (a sensor or the receiver was disconnected); only what was "
                "recorded until then is stored and analysed. Record again if the movement was not finished."),
    WarningKind("input_truncated", "File cut short",
                "The file ends in the middle of a row or message: the recording stopped abruptly (a crash, an "
                "unplugged receiver) or the copy was cut short. Everything complete before that point is "
                "analysed and the incomplete last piece was left out, but whatever was recorded after it is not "
                "in the file, so the curves may end before the movement did. If a complete copy exists, "
                "analyse that one."),
    WarningKind("input_damaged_data", "Damaged parts of the file skipped",
                "Some bytes of the file could not be decoded and were left out; the rest was read as usual. If "
                "much was skipped, copy or export the recording from MT Manager again."),
    WarningKind("input_device_error", "The receiver reported an error",
                "The receiver or a sensor reported an error during the recording (the text below says which). "
                "Check the curves around that moment and record again if they look wrong."),
    WarningKind("input_rate_mismatch", "Two different sampling rates",
                "The file, or the file and the rate given, state different sampling rates; the one named below "
                "was used. If it is wrong, the timing of the curves is off."),
    WarningKind("input_duplicates_dropped", "Repeated samples left out",
                "The receiver sent some samples twice; the copies were left out. The angles are not affected."),
    WarningKind("input_no_retransmissions", "Lost samples were not resent",
                "The receiver could not resend samples lost on the radio link during this live recording, so "
                "short gaps were filled in from their neighbours."),
    WarningKind("input_device_not_stopped", "A sensor did not stop cleanly",
                "What was recorded is kept and analysed. Switch the sensors off and on before the next "
                "recording."),
    WarningKind("input_clock_offset", "Sensors may be one sample apart",
                "The two sensors have no shared clock, and their clocks do not line up to a whole sample: thigh "
                "and shank may be one sample apart, which blurs the fastest movements slightly."),
    # a reader's remark without a code of its own (a code names each remark genulab writes today)
    WarningKind("input_note", "Remark on reading the file",
                "How genulab read the file (the text below); it does not limit the angles unless the text "
                "says so."),
    # anything without a code of its own (e.g. stored before codes existed, or a code this version does not
    # know)
    WarningKind("note", "Remark from the analysis",
                "A remark stored with this analysis that genulab has no explanation for; its text is below."),
)
WARNING_KINDS: dict[str, WarningKind] = {k.code: k for k in _KINDS}


def warning_table() -> list[dict]:
    """The table as JSON-able rows ``{"code", "title", "meaning"}``, in a stable order."""
    return [{"code": k.code, "title": k.title, "meaning": k.meaning} for k in _KINDS]
