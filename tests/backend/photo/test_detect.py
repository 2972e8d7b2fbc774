"""Marker detection and tilts on the synthetic photo corpus (tests/backend/photo/synthetic.py).

Acceptance (issue 6): tilt error ≤ 0.5° per segment on well-lit photos under varied lighting, skin tones,
clutter, noise, JPEG compression and small camera roll; the failure corpus (marker missing, duplicate
colour blob, very dark, over-exposed, wrong or swapped colours) → the clear error every time.
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.photo.detect import colour_mask
from backend.photo.errors import PhotoError
from backend.photo.palette import COLOURS, parse_palette
from backend.photo.pipeline import analyse_photo
from tests.backend.photo.synthetic import SKIN_BGR, pose_from_tilts, random_conditions, render

POSES = {"right": pose_from_tilts("right", (4.0, 1.5), (-4.5, 5.5)),
         "left": pose_from_tilts("left", (-2.0, -1.0), (3.0, -4.0))}


@pytest.mark.parametrize("leg", ["right", "left"])
@pytest.mark.parametrize("view", ["side", "front"])
def test_tilts_within_half_a_degree_on_well_lit_photos(leg, view):
    rng = np.random.default_rng({"right": 10, "left": 20}[leg] + (view == "front"))
    errors, pixel_errors, skins = [], [], set()
    for _ in range(12):
        cond = random_conditions(rng)
        skins.add(cond["skin"])
        r = render(POSES[leg], view, rng=rng, **cond)
        res = analyse_photo(r.data, view, leg, roll_deg=r.roll_deg)   # the phone's roll reading
        assert res.ok, (cond, res.problems)
        for seg, (tilt, sd) in res.tilts.items():
            errors.append(np.degrees(tilt) - r.tilts_deg[seg])
            assert 0 < sd < np.deg2rad(0.5)
        pixel_errors += [np.hypot(res.points[k][0] - r.markers_px[k][0], res.points[k][1] - r.markers_px[k][1])
                         for k in r.markers_px]
    errors = np.abs(errors)
    print(f"{leg} {view}: tilt error max {errors.max():.2f}°, RMS {np.sqrt(np.mean(errors**2)):.2f}°; "
          f"centroid error max {max(pixel_errors):.2f} px; skins {sorted(skins)}")
    assert errors.max() <= 0.5
    assert max(pixel_errors) < 0.6   # sub-pixel centroids
    assert len(skins) >= 4


@pytest.mark.parametrize("skin", list(SKIN_BGR))
def test_every_skin_tone_under_warm_and_cool_light(skin):
    rng = np.random.default_rng(7)
    for tint in (-1.0, 1.0):
        for view in ("side", "front"):
            r = render(POSES["right"], view, rng=rng, skin=skin, tint=tint, roll_deg=1.0)
            res = analyse_photo(r.data, view, "right", roll_deg=r.roll_deg)
            assert res.ok, (skin, tint, view, res.problems)
            assert max(abs(np.degrees(res.tilts[s][0]) - r.tilts_deg[s]) for s in res.tilts) <= 0.5


def test_camera_roll_unknown_shifts_tilts_by_the_roll_and_cancels_in_the_knee():
    r = render(POSES["right"], "side", rng=3, roll_deg=2.5)
    assert abs(r.roll_deg) > 2.0
    known = analyse_photo(r.data, "side", "right", roll_deg=r.roll_deg)
    unknown = analyse_photo(r.data, "side", "right")
    for seg in ("thigh", "shank"):
        assert abs(np.degrees(known.tilts[seg][0]) - r.tilts_deg[seg]) < 0.5
        # the side photo's anterior is the image's right: the tilt carries the roll with its sign
        assert np.degrees(unknown.tilts[seg][0] - known.tilts[seg][0]) == pytest.approx(r.roll_deg, abs=0.01)
    flex = lambda res: res.tilts["thigh"][0] - res.tilts["shank"][0]  # noqa: E731
    assert flex(unknown) == pytest.approx(flex(known), abs=1e-9)


def test_facing_override_for_a_photo_from_the_other_side():
    r = render(POSES["right"], "side", rng=4, facing="left")   # right leg photographed facing the left edge
    wrong = analyse_photo(r.data, "side", "right", roll_deg=r.roll_deg)
    right = analyse_photo(r.data, "side", "right", roll_deg=r.roll_deg, facing="left")
    assert right.ok and right.facing == "left"
    assert abs(np.degrees(right.tilts["thigh"][0]) - r.tilts_deg["thigh"]) < 0.5
    assert np.degrees(wrong.tilts["thigh"][0]) == pytest.approx(-np.degrees(right.tilts["thigh"][0]), abs=0.01)


def test_exif_turned_phone_photo_gives_upright_coordinates():
    r = render(POSES["left"], "front", rng=5, exif_orientation=6)
    res = analyse_photo(r.data, "front", "left", roll_deg=r.roll_deg)
    assert res.ok and res.exif_orientation == 6 and (res.width, res.height) == (r.width, r.height)
    for k, (x, y) in r.markers_px.items():
        assert np.hypot(res.points[k][0] - x, res.points[k][1] - y) < 0.6


def test_png_and_large_photos():
    r = render(POSES["right"], "front", rng=6, fmt="png", width=2400, height=3200, f=2600.0)
    res = analyse_photo(r.data, "front", "right", roll_deg=r.roll_deg)
    assert res.ok
    assert max(abs(np.degrees(res.tilts[s][0]) - r.tilts_deg[s]) for s in res.tilts) <= 0.5


FAILURES = {
    "marker missing": (dict(omit=("knee",)), "no green (knee) marker found"),
    "duplicate colour blob": (dict(duplicate="hip"), "two equally good blue (hip) candidates"),
    "duplicate ankle colour": (dict(duplicate="ankle"), "two equally good magenta (ankle) candidates"),
    "very dark": (dict(exposure=0.1), "under-exposed"),
    "over-exposed": (dict(exposure=3.5), "over-exposed"),
    "wrong colours": (dict(palette={"hip": "yellow", "knee": "red", "ankle": "orange"}), "marker found"),
    "swapped colours": (dict(palette={"hip": "magenta", "ankle": "blue"}), "expected hip above knee above ankle"),
}


@pytest.mark.parametrize("kind", list(FAILURES))
def test_failure_corpus_gives_the_clear_error_every_time(kind):
    overrides, message = FAILURES[kind]
    rng = np.random.default_rng(100 + list(FAILURES).index(kind))
    for leg in ("right", "left"):
        for view in ("side", "front"):
            for _ in range(2):
                cond = random_conditions(rng) | overrides
                r = render(POSES[leg], view, rng=rng, **cond)
                res = analyse_photo(r.data, view, leg, roll_deg=r.roll_deg, name=f"{view} photo")
                assert not res.ok and not res.tilts
                assert any(message in p for p in res.problems), (kind, leg, view, res.problems)
                assert res.annotated[:2] == b"\xff\xd8"  # the annotated image shows what was found


def test_markers_placed_by_hand_replace_detection():
    pose = POSES["right"]
    r = render(pose, "side", rng=8, omit=("knee",))
    res = analyse_photo(r.data, "side", "right", roll_deg=r.roll_deg)
    assert not res.ok
    fixed = analyse_photo(r.data, "side", "right", roll_deg=r.roll_deg, points={"knee": r.markers_px["knee"]})
    assert fixed.ok and fixed.manual == {"knee"}
    assert abs(np.degrees(fixed.tilts["shank"][0]) - r.tilts_deg["shank"]) < 0.5
    # moving the knee 20 px towards the image's right (anterior) tilts the thigh forwards, the shank back
    x, y = fixed.points["knee"]
    moved = analyse_photo(r.data, "side", "right", roll_deg=r.roll_deg, points={"knee": (x + 20.0, y)})
    assert moved.tilts["thigh"][0] > fixed.tilts["thigh"][0] and moved.tilts["shank"][0] < fixed.tilts["shank"][0]
    with pytest.raises(PhotoError, match="outside"):
        analyse_photo(r.data, "side", "right", points={"knee": (5000.0, 10.0)})
    with pytest.raises(PhotoError, match="unknown landmark"):
        analyse_photo(r.data, "side", "right", points={"toe": (50.0, 10.0)})
    with pytest.raises(PhotoError, match="camera roll"):
        analyse_photo(r.data, "side", "right", roll_deg=float("nan"))


def test_red_like_hues_use_two_ranges():
    red = COLOURS["red"]
    assert len(red.hue_ranges) == 2
    # HSV_FULL pixels just below 360° and just above 0°, saturated and bright: both in the mask
    hsv = np.array([[[int(355 / 360 * 256), 220, 200], [int(5 / 360 * 256), 220, 200],
                     [int(30 / 360 * 256), 220, 200], [int(180 / 360 * 256), 220, 200]]], np.uint8)
    assert colour_mask(hsv, red)[0].tolist() == [255, 255, 0, 0]
    assert colour_mask(hsv, COLOURS["magenta"])[0].tolist() == [0, 0, 0, 0]


def test_palette_parsing():
    p = parse_palette("hip=yellow, ankle=200-230")
    assert p["hip"].name == "yellow" and p["knee"].name == "green" and p["ankle"].hue_deg == (200.0, 230.0)
    assert parse_palette("knee=350-10")["knee"].hue_ranges == [(350.0, 360.0), (0.0, 10.0)]
    for bad, msg in (("hip", "LANDMARK=COLOUR"), ("toe=blue", "unknown landmark"), ("hip=teal", "neither a colour"),
                     ("hip=green", "overlap"), ("hip=10-10", "two different ends")):
        with pytest.raises(PhotoError, match=msg):
            parse_palette(bad)
    # a custom palette is used by the detector
    r = render(POSES["right"], "front", rng=9, palette={"knee": "yellow"})
    res = analyse_photo(r.data, "front", "right", roll_deg=r.roll_deg, palette=parse_palette("knee=yellow"))
    assert res.ok, res.problems
