"""Is this photo the view and the leg it was given as?  (issue 14.6; docs/photos.md "Plausibility check")

A side photo put in the Front slot, or a photo of the other leg, gives tilts that look fine and are wrong
(the sagittal sign follows the facing direction, the frontal sign the leg).  Two things tell the views and
the legs apart in a standing photo, measured on colour runs along image rows around the three markers
(the colour of the leg or shoe sampled right there, so skin tone, socks and shoes all work; a run is the
stretch of a row, left and right of the marker line, whose colour matches that sample up to brightness):

* **the foot** (row just below the ankle marker): in a side photo it reaches forward from under the ankle
  about half a shank length towards the patient's facing direction and only a little backwards (the heel);
  in a front photo it is foreshortened to a short, nearly symmetric run;
* **the other leg** (rows along the shank): in a front photo the other shank stands beside the marked one,
  a similar run across a gap of background; in a side photo it is behind (hidden or overlapping).  From the
  front the patient's right is the image's left, so the other leg on the image's right means the marked leg
  is the right one.

Lengths are in units of the knee–ankle marker distance ``L`` (the shank), so the photo's size and the
distance do not matter.  A measurement whose run does not end (the background has the leg's colour: a beige
wall, a wooden floor) says nothing.  Each cue gives a vote with a strength; the photo is **refused** only
when the votes are clear and contradict the slot or the session's leg, otherwise it is accepted with a
``note`` and a ``confidence``.  Thresholds were chosen on synthetic photos (tests/backend/photo/
synthetic.py) of some seeds and scored on others (bench/photo_plausibility.py); no real photos were
available.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

# colour match: log-chromaticity distance and brightness ratio to the sampled reference
MAX_CHROMA = 0.10          # max |log(p) − log(c) − mean| over B, G, R
BRIGHTNESS = (0.45, 1.45)  # p / c allowed (limb shading towards the edges, light gradient)
UNBOUNDED = 1.3            # a run longer than this (× L) on one side: the background matches, no measurement
# foot (row band just below the ankle marker)
FOOT_ROW = 0.10            # × L below the ankle marker
FOOT_LONG = 0.33           # a side photo's foot reaches at least this far forward (× L)
FOOT_SHORT = 0.24          # a front photo's foot: both ends within this (× L)
# other leg beside (rows along the shank)
SHANK_ROWS = (0.35, 0.5, 0.65, 0.8)   # fractions of the way from knee to ankle
MAX_GAP = 1.6              # the other shank's near edge within this many own widths
WIDTH_RATIO = (0.5, 2.0)   # its width relative to the marked shank's


@dataclass
class Plausibility:
    """What the photo looks like.  ``view``: "side", "front" or None (unclear); ``leg``: "right", "left" or
    None; ``facing`` (side-looking photos): the image edge the foot points to; ``confidence`` 0–1 that the
    photo is what it was given as; ``refusal``: a one-line message when the photo clearly is not; ``note``:
    a plain-words remark when the check could not tell (or nothing to say: None); ``evidence``: the
    measurements (× L) for the record."""

    checked: bool
    view: str | None = None
    leg: str | None = None
    facing: str | None = None
    confidence: float = 0.0
    refusal: str | None = None
    note: str | None = None
    evidence: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"checked": self.checked, "looks_like_view": self.view, "looks_like_leg": self.leg,
                "foot_points_to": self.facing, "confidence": round(float(self.confidence), 2),
                "refused": self.refusal is not None, "note": self.note or self.refusal,
                "evidence": {k: (round(float(v), 3) if isinstance(v, (float, np.floating)) else v)
                             for k, v in self.evidence.items()}}


def _sample(img: np.ndarray, x: float, y: float, half: int) -> np.ndarray | None:
    h, w = img.shape[:2]
    xi, yi = int(round(x)), int(round(y))
    if not (0 <= xi < w and 0 <= yi < h):
        return None
    patch = img[max(0, yi - half):yi + half + 1, max(0, xi - half):xi + half + 1].reshape(-1, 3)
    return np.median(patch, axis=0)


def _row_match(row: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """bool per pixel of ``row`` (N, 3 float): the colour of ``ref`` up to brightness."""
    v = np.log(row + 4.0) - np.log(ref + 4.0)
    k = v.mean(axis=1, keepdims=True)
    chroma = np.abs(v - k).max(axis=1)
    return (chroma < MAX_CHROMA) & (k[:, 0] > np.log(BRIGHTNESS[0])) & (k[:, 0] < np.log(BRIGHTNESS[1]))


def _runs(mask: np.ndarray, min_len: int = 1) -> list[tuple[int, int]]:
    """[start, end) of the True runs of a 1-D bool array, at least ``min_len`` long."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True) if e - s >= min_len]


def _close_gaps(mask: np.ndarray, gap: int) -> np.ndarray:
    if gap <= 0:
        return mask
    k = np.ones(2 * gap + 1, np.uint8)
    m = cv2.morphologyEx(mask.astype(np.uint8)[None, :], cv2.MORPH_CLOSE, k[None, :])[0]
    return m.astype(bool)


@dataclass
class _Row:
    left: float | None    # extent of the run left of x0 (× L), None: unbounded
    right: float | None
    run: tuple[int, int]
    mask: np.ndarray


def _row_run(img: np.ndarray, x0: float, y: float, band: int, ref: np.ndarray, L: float, gap: int) -> _Row | None:
    h, w = img.shape[:2]
    yi = int(round(y))
    if not (0 <= yi < h):
        return None
    row = img[max(0, yi - band):yi + band + 1].mean(axis=0)
    mask = _close_gaps(_row_match(row, ref), gap)
    xi = int(round(x0))
    if not (0 <= xi < w) or not mask[xi]:
        return None
    run = next((r for r in _runs(mask) if r[0] <= xi < r[1]), None)
    if run is None:
        return None
    left = (x0 - run[0]) / L
    right = (run[1] - 1 - x0) / L
    return _Row(left=None if (run[0] == 0 or left > UNBOUNDED) else left,
                right=None if (run[1] == w or right > UNBOUNDED) else right, run=run, mask=mask)


def measure(bgr: np.ndarray, points: dict[str, tuple[float, float]], marker_radius_px: float) -> dict:
    """The measurements (× L) the votes are made from; see the module docstring."""
    hip, knee, ankle = (np.asarray(points[k], float) for k in ("hip", "knee", "ankle"))
    L = float(np.linalg.norm(ankle - knee))
    out: dict = {"L_px": L}
    if L < 20:
        return out
    sigma = max(1.0, marker_radius_px / 3.0)
    img = cv2.GaussianBlur(bgr, (0, 0), sigma).astype(np.float32)
    half = max(2, int(round(1.2 * marker_radius_px)))
    band = max(1, int(round(marker_radius_px / 2)))
    gap = max(1, int(round(marker_radius_px / 3)))
    # the foot: the row band below the ankle marker, colour sampled there
    fy = ankle[1] + FOOT_ROW * L
    ref = _sample(img, ankle[0], fy, half)
    if ref is not None:
        r = _row_run(img, ankle[0], fy, band, ref, L, gap)
        if r is not None:
            out["foot_left"], out["foot_right"] = r.left, r.right
    # the other leg beside the shank
    beside = {"left": 0, "right": 0}
    rows = 0
    widths = []
    for f in SHANK_ROWS:
        p = knee + f * (ankle - knee)
        ref = _sample(img, p[0], p[1], half)
        if ref is None:
            continue
        r = _row_run(img, p[0], p[1], band, ref, L, gap)
        if r is None or r.left is None or r.right is None:
            continue
        rows += 1
        wd = r.run[1] - r.run[0]
        widths.append(wd / L)
        for side, sign in (("left", -1), ("right", 1)):
            for s, e in _runs(r.mask, max(2, int(WIDTH_RATIO[0] * wd))):
                if e - s > WIDTH_RATIO[1] * wd:
                    continue
                g = (s - r.run[1]) if sign > 0 else (r.run[0] - e)
                if 0 < g <= MAX_GAP * wd:
                    beside[side] += 1
                    break
    out["shank_rows"] = rows
    out["shank_width"] = float(np.median(widths)) if widths else None
    out["other_leg_left"], out["other_leg_right"] = beside["left"], beside["right"]
    return out


def _foot_vote(m: dict) -> tuple[str | None, str | None, str]:
    """(view vote, the image edge the foot points to, words)."""
    fl, fr = m.get("foot_left"), m.get("foot_right")
    if fl is None or fr is None:
        return None, None, "the foot could not be told from the background"
    long_, short = max(fl, fr), min(fl, fr)
    if long_ >= FOOT_LONG and short <= 0.5 * long_:
        edge = "right" if fr > fl else "left"
        return "side", edge, f"the foot points sideways, to the image's {edge} edge"
    if long_ <= FOOT_SHORT:
        return "front", None, "the foot is foreshortened, pointing at the camera"
    return None, None, "the foot is neither clearly sideways nor foreshortened"


def _other_leg_vote(m: dict) -> tuple[str | None, str | None, str]:
    """(view vote, the image side the other leg stands on, words)."""
    rows, bl, br = m.get("shank_rows", 0), m.get("other_leg_left", 0), m.get("other_leg_right", 0)
    if rows < 3:
        return None, None, "the shank could not be told from the background"
    for side, n, other in (("left", bl, br), ("right", br, bl)):
        if n >= 3 and other == 0:
            return "front", side, f"the other leg stands beside it, on the image's {side}"
    if bl == 0 and br == 0:
        return "side", None, "no other leg stands beside it"
    return None, None, "something of the leg's colour stands beside it, not clearly the other leg"


def _leg_from_other(side: str) -> str:
    # from the front the patient's right is on the image's left: the other leg on the image's right → right leg
    return "right" if side == "right" else "left"


# what to do, in the words of the dashboard ("api") and of `genulab align` ("cli")
HINTS = {"api": {"side": "put it in the Side slot", "front": "put it in the Front slot",
                 "facing": "set the facing to {edge}", "leg": " of a {leg}-knee session",
                 "use_leg": "upload it to a {leg}-knee session"},
         "cli": {"side": "give it as --side-photo", "front": "give it as --front-photo",
                 "facing": "say so with --facing {edge}", "leg": " with --leg {leg}",
                 "use_leg": "run with --leg {leg}"}}


@dataclass(frozen=True)
class _Cues:
    """The votes of the two cues: the view each says (or None), what else it saw, and its words."""

    foot_view: str | None
    foot_edge: str | None          # the image edge the foot points to
    foot_words: str
    leg_view: str | None
    other_side: str | None         # the image side the other leg stands on
    leg_words: str


def judge(m: dict, view: str, leg: str, facing: str | None, name: str, wording: str = "api") -> Plausibility:
    """The votes of the two cues → a :class:`Plausibility` for a photo given as ``view`` of ``leg``
    (``facing``: the image edge the patient faces in a side photo, as expected; ``wording``: "api" or
    "cli", the words of what to do)."""
    hint = HINTS[wording]
    cues = _Cues(*_foot_vote(m), *_other_leg_vote(m))
    p = Plausibility(checked=True, evidence=dict(m))
    votes = [v for v in (cues.foot_view, cues.leg_view) if v is not None]
    _read_votes(p, votes, cues)
    clear = len(votes) == 2 and votes[0] == votes[1]
    why = ", and ".join(w for w, v in ((cues.foot_words, cues.foot_view), (cues.leg_words, cues.leg_view))
                        if v == p.view)
    if clear:
        return _judge_clear(p, view, leg, facing, name, hint, why)
    # unsure: accepted, with a note
    _note_unsure(p, votes, cues, view, leg, facing)
    return p


def _read_votes(p: Plausibility, votes: list[str], cues: _Cues) -> None:
    """The view the votes agree on (or the only one), and the facing or leg that view's cue tells."""
    if len(votes) == 2 and votes[0] == votes[1]:
        p.view = votes[0]
    elif len(votes) == 1:
        p.view = votes[0]
    if p.view == "side" and cues.foot_edge is not None:
        p.facing = cues.foot_edge
    if p.view == "front" and cues.other_side is not None:
        p.leg = _leg_from_other(cues.other_side)


def _judge_clear(p: Plausibility, view: str, leg: str, facing: str | None, name: str, hint: dict,
                 why: str) -> Plausibility:
    """Both cues agree on ``p.view``: refused when it is not the view, facing or leg given, else accepted."""
    if p.view != view:
        return _refuse_other_view(p, view, leg, name, hint, why)
    if p.view == "side" and p.facing and facing and p.facing != facing:
        p.refusal = (f"{name}: this looks like a side photo of the {p.facing} leg (the foot points to the image's "
                     f"{p.facing} edge, so the patient faces it; a side photo of the {leg} leg faces the image's "
                     f"{facing} edge); take it from the {leg} side, or, if the patient really faced the image's "
                     f"{p.facing} edge, " + hint["facing"].format(edge=p.facing))
        p.leg = p.facing
        p.confidence = 0.0
        return p
    if p.view == "front" and p.leg and p.leg != leg:
        p.refusal = (f"{name}: this looks like a front photo of the {p.leg} leg ({why}; from the front the "
                     f"patient's right leg is on the image's left), but this session is of the {leg} knee; put "
                     f"the markers on the {leg} leg and take the photo again, or "
                     + hint["use_leg"].format(leg=p.leg))
        p.confidence = 0.0
        return p
    p.confidence = 0.95
    if p.view == "side":
        p.leg = leg if p.facing == facing else None
    return p


def _refuse_other_view(p: Plausibility, view: str, leg: str, name: str, hint: dict, why: str) -> Plausibility:
    """The refusal of a photo that clearly is of the other view (and, if it tells, of the other leg)."""
    extra = ""
    if p.view == "front" and p.leg and p.leg != leg:
        extra = f", and of the {p.leg} leg while this session is of the {leg} knee"
    elif p.view == "side" and p.facing:
        p.leg = p.facing   # by the protocol a right leg's side photo faces the image's right edge
        if p.leg != leg:
            extra = (f", and probably of the {p.leg} leg (the patient faces the image's {p.facing} edge) "
                     f"while this session is of the {leg} knee")
    p.refusal = (f"{name}: this looks like a {p.view} photo, not a {view} photo ({why}){extra}; "
                 + hint[p.view] + (hint["leg"].format(leg=p.leg) if extra else ""))
    p.confidence = 0.0
    return p


def _note_unsure(p: Plausibility, votes: list[str], cues: _Cues, view: str, leg: str, facing: str | None) -> None:
    """The note and confidence of a photo accepted although the cues are missing, disagree or are alone."""
    foot_words, leg_words = cues.foot_words, cues.leg_words
    if not votes:
        p.confidence = 0.5
        p.note = (f"could not check that this is a {view} photo of the {leg} leg ({foot_words}; {leg_words}); "
                  "check it by eye")
    elif len(votes) == 2:
        p.confidence = 0.3
        p.view = None
        p.note = (f"could not tell whether this is a side or a front photo ({foot_words}, but {leg_words}); "
                  f"check by eye that it is a {view} photo of the {leg} leg")
    else:
        agree = p.view == view
        p.confidence = 0.7 if agree else 0.3
        only = foot_words if cues.foot_view else leg_words
        other = leg_words if cues.foot_view else foot_words
        p.note = (f"{'probably' if agree else 'possibly not'} a {view} photo: {only}, but {other}"
                  + ("" if agree else f"; check by eye that it is a {view} photo of the {leg} leg"))
        if agree and p.view == "side" and p.facing and facing and p.facing != facing:
            p.confidence = 0.3
            p.note += (f"; the foot seems to point to the image's {p.facing} edge, not the {facing} edge the "
                       f"patient should face: check the leg and the facing")
        if agree and p.view == "front" and p.leg and p.leg != leg:
            p.confidence = 0.3
            p.note += f"; the other leg seems to stand on the wrong side for the {leg} leg: check the leg"


def check_photo(bgr: np.ndarray, points: dict[str, tuple[float, float]], marker_radius_px: float, view: str,
                leg: str, facing: str | None, name: str, wording: str = "api") -> Plausibility:
    """Measure and judge one photo with all three markers placed (see the module docstring)."""
    if not all(k in points for k in ("hip", "knee", "ankle")):
        return Plausibility(checked=False, note="view and leg not checked: not all three markers are placed")
    m = measure(bgr, points, marker_radius_px)
    if "foot_left" not in m and m.get("shank_rows", 0) == 0:
        return Plausibility(checked=False, confidence=0.5, evidence=m,
                            note="view and leg not checked: the leg could not be measured")
    return judge(m, view, leg, facing, name, wording)
