"""Synthetic standing-leg photos with markers at known 3D points (the test corpus of issue 6).

A leg (thigh and shank as tapered, shaded limbs, a foot, the other leg, shorts) stands in a room (wall,
floor, clutter); coloured marker discs sit on the skin at known 3D points; a pinhole camera (a phone held
nearly upright, 2–3 m away, small roll and pitch) photographs it from the lateral side or from the front.
Then lighting (a gradient, a colour tint, exposure), optical blur, sensor noise, JPEG compression, and
optionally an EXIF orientation tag with the pixels stored turned.

World frame: X anterior (the patient's facing direction), Y up, Z to the patient's right (as the
simulator's standing pose and :mod:`estimator.alignment`).  Everything returned is the truth the photo
was rendered from: marker pixel centres, the true segment tilts of the marker lines and of the segment
axes, the camera roll in the convention of :mod:`backend.photo.tilts` (true down in the image).

Run as a script to write the documentation figure: ``python -m tests.backend.photo.synthetic docs/img``.
"""

from __future__ import annotations

import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from estimator import quaternion as qt
from estimator.alignment import long_axis_world, tilts_from_long_axis
from estimator.calibration import segment_frame_from_long_axis

MARKER_BGR = {"blue": (200, 90, 20), "green": (60, 175, 30), "magenta": (180, 40, 210),
              "yellow": (30, 210, 230), "red": (40, 40, 215), "cyan": (210, 200, 40),
              "orange": (20, 120, 240)}
SKIN_BGR = {"very light": (190, 205, 240), "light": (150, 180, 225), "medium": (110, 150, 200),
            "olive": (90, 135, 175), "brown": (60, 95, 140), "dark": (40, 62, 98)}
MARKER_RADIUS_M = 0.012
# marker positions: offset from the joint centre in segment coordinates (X anterior, Y up, Z right);
# side markers lateral (greater trochanter, lateral epicondyle, lateral malleolus), front markers anterior
# (front of the hip joint, centre of the patella, middle of the ankle)
SIDE_OFFSETS = {"hip": ("thigh", (0.0, 0.0, 0.08)), "knee": ("thigh", (0.0, 0.0, 0.05)),
                "ankle": ("shank", (0.0, 0.0, 0.035))}
FRONT_OFFSETS = {"hip": ("thigh", (0.07, 0.0, 0.0)), "knee": ("thigh", (0.055, 0.0, 0.0)),
                 "ankle": ("shank", (0.045, 0.0, 0.0))}


@dataclass
class LegPose:
    """One standing leg: joint centres (3,) m and segment rotations R_world_segment (3, 3)."""

    side: str
    hip: np.ndarray
    knee: np.ndarray
    ankle: np.ndarray
    r_thigh: np.ndarray
    r_shank: np.ndarray

    @property
    def s(self) -> float:
        return 1.0 if self.side == "right" else -1.0


def pose_from_rotations(side: str, r_thigh, r_shank, l_thigh: float = 0.42, l_shank: float = 0.41) -> LegPose:
    s = 1.0 if side == "right" else -1.0
    ankle = np.array([0.0, 0.08, s * 0.09])
    knee = ankle + r_shank @ np.array([0.0, l_shank, 0.0])
    hip = knee + r_thigh @ np.array([0.0, l_thigh, 0.0])
    return LegPose(side, hip, knee, ankle, np.asarray(r_thigh, float), np.asarray(r_shank, float))


def pose_from_tilts(side: str, thigh_deg: tuple[float, float], shank_deg: tuple[float, float], **lengths) -> LegPose:
    """Leg whose thigh and shank have the given (sagittal, frontal) tilts in degrees, flexion axes horizontal."""
    z = np.array([0.0, 0.0, 1.0])
    rs = [qt.to_matrix(segment_frame_from_long_axis(z, long_axis_world(np.deg2rad(a), np.deg2rad(b), side)))
          for a, b in (thigh_deg, shank_deg)]
    return pose_from_rotations(side, rs[0], rs[1], **lengths)


def pose_from_truth(truth, k: int = 0) -> LegPose:
    """The simulator's leg at sample ``k`` (the standing pose for k in the standing window)."""
    return pose_from_rotations(truth.side, qt.to_matrix(truth.q_world_thigh[k]), qt.to_matrix(truth.q_world_shank[k]),
                               truth.body["L_thigh"], truth.body["L_shank"])


def marker_points(pose: LegPose, view: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """landmark → (centre (3,), outward normal (3,)) of each marker disc of ``view``."""
    offsets = SIDE_OFFSETS if view == "side" else FRONT_OFFSETS
    out = {}
    for landmark, (seg, off) in offsets.items():
        r = pose.r_thigh if seg == "thigh" else pose.r_shank
        o = np.array(off) * (np.array([1.0, 1.0, pose.s]))
        centre = getattr(pose, landmark) + r @ o
        out[landmark] = (centre, r @ (o / np.linalg.norm(o)))
    return out


def true_tilts(pose: LegPose, view: str) -> dict[str, float]:
    """Tilt (deg) of the marker lines of ``view`` in its plane (sagittal for side, frontal for front)."""
    pts = marker_points(pose, view)
    out = {}
    for seg, (a, b) in (("thigh", ("hip", "knee")), ("shank", ("knee", "ankle"))):
        u = pts[a][0] - pts[b][0]
        sag, fro = tilts_from_long_axis(u, pose.side)
        out[seg] = float(np.degrees(sag if view == "side" else fro))
    return out


def segment_tilts_deg(pose: LegPose) -> dict[str, tuple[float, float]]:
    """(sagittal, frontal) tilt in degrees of each segment's axis (joint centre to joint centre)."""
    return {seg: tuple(np.degrees(tilts_from_long_axis(r[:, 1], pose.side)))
            for seg, r in (("thigh", pose.r_thigh), ("shank", pose.r_shank))}


@dataclass
class Camera:
    """Pinhole camera: centre (3,), rows of ``r`` = image right, image down, forward (world coordinates)."""

    centre: np.ndarray
    r: np.ndarray
    f: float
    cx: float
    cy: float

    def project(self, p: np.ndarray) -> np.ndarray:
        pc = (np.atleast_2d(p) - self.centre) @ self.r.T
        return np.stack([self.f * pc[:, 0] / pc[:, 2] + self.cx, self.f * pc[:, 1] / pc[:, 2] + self.cy], axis=1)

    def depth(self, p: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(p) - self.centre) @ self.r[2]


def make_camera(pose: LegPose, view: str, *, width: int, height: int, distance: float = 2.5, f: float = 1200.0,
                roll_deg: float = 0.0, pitch_deg: float = 0.0, aim_offset: tuple[float, float] = (0.0, 0.0),
                facing: str | None = None) -> Camera:
    """Camera ``distance`` m from the leg at knee height, looking at it horizontally (then rolled by
    ``roll_deg`` about the view axis, pitched by ``pitch_deg``, its aim shifted by ``aim_offset`` m)."""
    s = pose.s
    target = 0.5 * (pose.hip + pose.ankle)
    if view == "side":
        facing = facing or ("right" if pose.side == "right" else "left")
        lateral = np.array([0.0, 0.0, s])             # the camera stands on the lateral side
        right = np.array([1.0, 0.0, 0.0]) * (1.0 if facing == "right" else -1.0)
        if facing != ("right" if pose.side == "right" else "left"):
            lateral = -lateral                           # photographed from the other side
        forward = -lateral
    else:
        forward = np.array([-1.0, 0.0, 0.0])
        right = np.array([0.0, 0.0, -1.0])
    down = np.cross(forward, right)
    centre = target - distance * forward + aim_offset[0] * right + np.array([0.0, aim_offset[1], 0.0])
    r = np.stack([right, down, forward])
    a, b = np.deg2rad(roll_deg), np.deg2rad(pitch_deg)
    roll = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    pitch = np.array([[1.0, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return Camera(centre=centre, r=pitch @ roll @ r, f=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)


def image_roll_deg(cam: Camera, at: np.ndarray) -> float:
    """True down at the world point ``at`` as an image angle (backend.photo.tilts convention)."""
    a, b = cam.project(np.stack([at, at - np.array([0.0, 0.05, 0.0])]))
    return float(np.degrees(np.arctan2(b[0] - a[0], b[1] - a[1])))


@dataclass
class Rendered:
    """A rendered photo: ``data`` file bytes (JPEG unless ``fmt="png"``); truth in pixels of the upright
    image; ``tilts_deg`` true marker-line tilts in the view's plane; ``roll_deg`` the camera roll."""

    data: bytes
    width: int
    height: int
    markers_px: dict[str, tuple[float, float]]
    tilts_deg: dict[str, float]
    roll_deg: float
    view: str
    upright: np.ndarray = field(repr=False, default=None)


S = 4  # fixed-point bits for sub-pixel drawing


def _fx(pts: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(pts) * (1 << S)).astype(np.int32)


def _limb(img, cam, a, b, ra, rb, colour, light_dir, n_shade=6, caps=True):
    """A tapered limb between 3D points a, b with radii ra, rb (m): shaded bands across its width."""
    pa, pb = cam.project(np.stack([a, b]))
    da, db = cam.depth(np.stack([a, b]))
    wa, wb = cam.f * ra / da, cam.f * rb / db
    d = pb - pa
    n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
    for k in range(n_shade, 0, -1):  # concentric bands, darker towards the edges (a cylinder)
        frac = k / n_shade
        shade = 0.55 + 0.45 * np.cos(0.5 * np.pi * frac * 0.95) + 0.08 * light_dir * (1 - frac)
        c = tuple(float(np.clip(v * shade, 0, 255)) for v in colour)
        poly = np.array([pa + n * wa * frac, pb + n * wb * frac, pb - n * wb * frac, pa - n * wa * frac])
        cv2.fillPoly(img, [_fx(poly)], c, cv2.LINE_AA, S)
    for p, w in ((pa, wa), (pb, wb)) if caps else ():
        cv2.circle(img, tuple(_fx(p)), int(w * (1 << S)), tuple(float(v * 0.6) for v in colour), -1, cv2.LINE_AA, S)
        cv2.circle(img, tuple(_fx(p)), int(w * (1 << S) * 0.85), tuple(float(v * 0.9) for v in colour), -1,
                   cv2.LINE_AA, S)


def _disc(img, cam, centre, normal, radius, colour):
    """A 3D disc (marker) as its projected outline polygon."""
    normal = normal / np.linalg.norm(normal)
    e1 = np.cross(normal, [0.0, 1.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    t = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    pts = centre + radius * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
    cv2.fillPoly(img, [_fx(cam.project(pts))], tuple(float(v) for v in colour), cv2.LINE_AA, S)


def _clutter(img, rng, n, avoid_box, marker_hues: bool):
    h, w = img.shape[:2]
    safe = [(40, 80, 200), (30, 140, 230), (40, 200, 230), (120, 120, 120), (60, 80, 110), (200, 200, 200),
            (30, 30, 30), (90, 110, 160), (160, 160, 150)]
    hard = [MARKER_BGR["blue"], MARKER_BGR["green"], MARKER_BGR["magenta"]]
    x0, y0, x1, y1 = avoid_box
    for _ in range(n):
        for _try in range(20):
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
            if not (x0 - 40 < cx < x1 + 40 and y0 - 40 < cy < y1 + 40):
                break
        kind = rng.integers(0, 4)
        use_hard = marker_hues and rng.random() < 0.4
        colour = tuple(float(v) for v in (hard[rng.integers(0, 3)] if use_hard else safe[rng.integers(0, len(safe))]))
        if use_hard:  # marker-coloured but elongated: a door frame, a book spine, a stripe on a poster
            long_side = rng.uniform(40, 200)
            box = cv2.boxPoints(((cx, cy), (long_side, long_side / rng.uniform(3.5, 10.0)), rng.uniform(0, 180)))
            cv2.fillPoly(img, [_fx(box)], colour, cv2.LINE_AA, S)
        elif kind == 0:  # rectangles of safe colours
            box = cv2.boxPoints(((cx, cy), (rng.uniform(8, 160), rng.uniform(8, 160)), rng.uniform(0, 180)))
            cv2.fillPoly(img, [_fx(box)], colour, cv2.LINE_AA, S)
        elif kind == 1:  # round things of safe colours (a clock, a ball, a lamp)
            cv2.circle(img, tuple(_fx((cx, cy))), int(rng.uniform(6, 40) * (1 << S)), colour, -1, cv2.LINE_AA, S)
        elif kind == 2:  # lines (cables, edges)
            p2 = (cx + rng.uniform(-200, 200), cy + rng.uniform(-200, 200))
            cv2.line(img, tuple(_fx((cx, cy))), tuple(_fx(p2)), colour, int(rng.integers(1, 6)), cv2.LINE_AA, S)
        else:  # irregular blotches (a plant, a bag)
            k = int(rng.integers(5, 11))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = rng.uniform(10, 60, k)
            poly = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1)
            cv2.fillPoly(img, [_fx(poly)], colour, cv2.LINE_AA, S)


def render(pose: LegPose, view: str, *, rng: np.random.Generator | int = 0, width: int = 1200, height: int = 1600,
           distance: float = 2.5, f: float = 1200.0, roll_deg: float = 0.0, pitch_deg: float = 0.0,
           aim_offset=(0.0, 0.0), skin: str = "light", tint: float = 0.0, exposure: float = 1.0,
           light_gradient: float = 0.2, clutter: int = 12, clutter_marker_hues: bool = True,
           noise_sd: float = 3.0, blur_sigma: float = 0.6, jpeg_quality: int = 90, fmt: str = "jpg",
           palette: dict[str, str] | None = None, omit: tuple[str, ...] = (), duplicate: str | None = None,
           marker_radius: float = MARKER_RADIUS_M, exif_orientation: int = 1, facing: str | None = None) -> Rendered:
    """Render one photo of ``pose`` from ``view`` ("side" or "front").  See the module docstring.

    tint: −1 (cool, bluish light) … +1 (warm, tungsten); exposure: brightness factor (1 = well lit);
    palette: landmark → marker colour name (default hip blue, knee green, ankle magenta); omit: landmarks
    without a marker; duplicate: a landmark whose marker colour appears a second time, same size, on the
    other thigh/shank; exif_orientation: store the pixels turned and tag them (1 = upright).
    """
    rng = np.random.default_rng(rng)
    palette = {"hip": "blue", "knee": "green", "ankle": "magenta", **(palette or {})}
    cam = make_camera(pose, view, width=width, height=height, distance=distance, f=f, roll_deg=roll_deg,
                      pitch_deg=pitch_deg, aim_offset=aim_offset, facing=facing)
    img = np.zeros((height, width, 3), np.float32)
    # room: wall and floor, split at the projected floor line
    wall = np.array(rng.uniform([150, 150, 150], [230, 225, 220]), np.float32)
    floor = np.array(rng.uniform([60, 80, 100], [140, 150, 170]), np.float32)
    floor_y = float(cam.project(np.array([pose.ankle[0], 0.0, pose.ankle[2]]))[0, 1])
    yy = np.arange(height, dtype=np.float32)[:, None, None]
    img[:] = np.where(yy < floor_y, wall, floor)
    img = np.ascontiguousarray(img)
    leg_px = cam.project(np.stack([pose.hip, pose.knee, pose.ankle]))
    box = (leg_px[:, 0].min() - 120, leg_px[:, 1].min() - 150, leg_px[:, 0].max() + 120, leg_px[:, 1].max() + 60)
    _clutter(img, rng, clutter, box, clutter_marker_hues)

    skin_bgr = np.array(SKIN_BGR[skin], np.float32)
    s = pose.s
    light_dir = rng.uniform(-1, 1)
    # the other leg (behind in the side view, beside it in the front view), then the measured leg
    other = LegPose(pose.side, pose.hip - np.array([0.0, 0.0, 2 * s * 0.09]) + np.array([0.02, 0, 0]),
                    pose.knee - np.array([0.0, 0.0, 2 * s * 0.09]) + np.array([0.03, 0, 0]),
                    pose.ankle - np.array([0.0, 0.0, 2 * s * 0.09]), pose.r_thigh, pose.r_shank)
    legs = [(other, 0.93), (pose, 1.0)]
    if view == "side":
        legs.sort(key=lambda lw: -float(cam.depth(lw[0].knee)[0]))  # far leg first
    for leg, shade in legs:
        c = skin_bgr * shade
        foot_tip = leg.ankle + np.array([0.2, -0.05, 0.0])
        _limb(img, cam, leg.ankle + np.array([-0.03, -0.04, 0]), foot_tip, 0.045, 0.035, c, light_dir)
        _limb(img, cam, leg.knee, leg.ankle, 0.055, 0.035, c, light_dir)
        _limb(img, cam, leg.hip + leg.r_thigh @ np.array([0, 0.02, 0]), leg.knee, 0.085, 0.055, c, light_dir)
    # shorts: a band above the hip markers, and the pelvis above it
    shorts = np.array(rng.uniform([40, 40, 40], [90, 90, 90]), np.float32)
    mid = 0.5 * (pose.hip + other.hip)
    _limb(img, cam, mid + np.array([0, 0.05, 0]), mid + np.array([0, 0.40, 0]), 0.20, 0.18, tuple(shorts), light_dir, 2,
          caps=False)
    # markers
    pts = marker_points(pose, view)
    truth_px = {}
    for landmark, (centre, normal) in pts.items():
        truth_px[landmark] = tuple(float(v) for v in cam.project(centre)[0])
        if landmark in omit:
            continue
        _disc(img, cam, centre, normal, marker_radius, MARKER_BGR[palette[landmark]])
    if duplicate is not None:  # the same colour once more, on the other leg at the same height
        centre, normal = pts[duplicate]
        _disc(img, cam, centre - np.array([0.0, 0.0, 2 * s * 0.09]) + (np.array([0.0, 0.0, 0.0]) if view == "front"
                                                                       else np.array([0.12, -0.1, 0.0])),
              normal if view == "front" else normal, marker_radius, MARKER_BGR[palette[duplicate]])
    # light: gradient, tint, exposure; optics; sensor noise
    xx = np.linspace(-1, 1, width, dtype=np.float32)[None, :, None]
    ygrad = np.linspace(-1, 1, height, dtype=np.float32)[:, None, None]
    g = 1.0 + light_gradient * (light_dir * xx + 0.3 * ygrad)
    tint_gain = np.array([1 - 0.15 * tint, 1.0, 1 + 0.12 * tint], np.float32)
    img = img * g * tint_gain * exposure
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    img = img + rng.normal(0.0, noise_sd, img.shape).astype(np.float32)
    upright = np.clip(img, 0, 255).astype(np.uint8)
    stored = _store_turned(upright, exif_orientation)
    if fmt == "png":
        data = cv2.imencode(".png", stored)[1].tobytes()
    else:
        data = cv2.imencode(".jpg", stored, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])[1].tobytes()
        if exif_orientation != 1:
            data = add_exif_orientation(data, exif_orientation)
    return Rendered(data=data, width=width, height=height, markers_px=truth_px, tilts_deg=true_tilts(pose, view),
                    roll_deg=image_roll_deg(cam, pose.knee), view=view, upright=upright)


def _store_turned(upright: np.ndarray, orientation: int) -> np.ndarray:
    """The stored pixels for EXIF ``orientation``, i.e. the inverse of the display transform (numpy, not
    the OpenCV calls of backend.photo.image, so the two are checked against each other)."""
    return {1: lambda a: a, 2: np.fliplr, 3: lambda a: np.rot90(a, 2), 4: np.flipud,
            5: lambda a: a.transpose(1, 0, 2), 6: lambda a: np.rot90(a, 1),
            7: lambda a: np.rot90(a, 2).transpose(1, 0, 2), 8: lambda a: np.rot90(a, -1)}[orientation](upright).copy()


def add_exif_orientation(jpeg: bytes, orientation: int, big_endian: bool = False) -> bytes:
    """Insert an APP1 EXIF segment with only the orientation tag (0x0112) after the JPEG's SOI."""
    o = ">" if big_endian else "<"
    tiff = (b"MM" if big_endian else b"II") + struct.pack(o + "HI", 42, 8)
    tiff += struct.pack(o + "H", 1) + struct.pack(o + "HHI", 0x0112, 3, 1) + struct.pack(o + "HH", orientation, 0)
    tiff += struct.pack(o + "I", 0)
    payload = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + jpeg[2:]


def random_conditions(rng: np.random.Generator, well_lit: bool = True) -> dict:
    """Varied but well-lit conditions: skin tone, tint, gradient, exposure, clutter, noise, JPEG quality,
    camera distance, focal length, roll, pitch and aim."""
    return dict(skin=str(rng.choice(list(SKIN_BGR))), tint=float(rng.uniform(-1, 1)),
                light_gradient=float(rng.uniform(0.05, 0.35)),
                exposure=float(rng.uniform(0.75, 1.15) if well_lit else rng.uniform(0.4, 1.4)),
                clutter=int(rng.integers(5, 25)), noise_sd=float(rng.uniform(1.0, 5.0)),
                jpeg_quality=int(rng.integers(70, 96)), distance=float(rng.uniform(2.0, 3.0)),
                f=float(rng.uniform(1150.0, 1900.0)), roll_deg=float(rng.uniform(-3.0, 3.0)),
                pitch_deg=float(rng.uniform(-1.0, 1.0)),
                aim_offset=(float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.05, 0.05))))


def write_figure(out_dir: Path) -> list[Path]:
    """The clinician-protocol figure: a side and a front photo of a right leg with an 8° flexion
    contracture and 4° varus, each annotated by the real detector, side by side (docs/img/)."""
    from backend.photo.pipeline import analyse_photo

    out_dir.mkdir(parents=True, exist_ok=True)
    pose = pose_from_tilts("right", (4.0, 1.0), (-4.0, 5.0))
    tiles = []
    for view, seed in (("side", 3), ("front", 4)):
        r = render(pose, view, rng=seed, skin="medium", clutter=10, clutter_marker_hues=False, f=1700.0,
                   distance=2.4, width=900, height=1200, noise_sd=0.0)
        res = analyse_photo(r.data, view, "right", roll_deg=r.roll_deg, name=f"{view} photo")
        tiles.append(cv2.imdecode(np.frombuffer(res.annotated, np.uint8), cv2.IMREAD_COLOR))
    h = min(t.shape[0] for t in tiles)
    fig = np.concatenate([cv2.resize(t, (int(t.shape[1] * h / t.shape[0]), h)) for t in tiles], axis=1)
    path = out_dir / "photo-protocol.png"
    cv2.imwrite(str(path), cv2.resize(fig, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA))
    return [path]


if __name__ == "__main__":
    for p in write_figure(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/img")):
        print(f"wrote {p}")
