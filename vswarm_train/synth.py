"""Synthetic tripod flights with ground truth: the data every later stage is tested on.

A fixed camera (``camera.Camera``, pinhole + equidistant distortion) films a painted outdoor scene
(sky, ground, trees, buildings, poles, wires and fences) while a 3D quadcopter (body, four arms,
motors, translucent rotor discs, landing gear) flies a smooth random path 1-12 m away. The drone is
projected through the camera model, so its size follows its range, and is motion-blurred by its
speed during the exposure. Frames get sensor noise and a slow illumination drift; ``distractors``
adds a walker in the distance and a tree swaying in the wind.

The truth box of a frame is the extent of every *visible* drone pixel (rotor discs included), over
the whole exposure, in pixel xyxy: opacity above ``TRUTH_ALPHA`` and a difference from the scene
behind it of at least ``VISIBLE_CONTRAST`` gray levels.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .boxes import BoxXYXY
from .camera import Camera, point_at
from .errors import OutputExistsError
from .files import atomic_write_bytes
from .formats import write_data_yaml, write_json, write_yolo
from .media import encode_image, open_video_writer
from .settings import check_settings, setting

TRUTH_ALPHA = 0.15  # opacity above which a drone pixel can count as visible in the truth box
VISIBLE_CONTRAST = 8.0  # gray levels (4 sigma of sensor noise) a visible pixel differs by
SUBPIXEL_SHIFT = 4  # cv2 drawing with 1/16 px precision


@dataclass
class FlightConfig:
    """One synthetic flight; every length in metres, every angle in degrees."""

    frames: int = setting(200, "frames per flight")
    fps: float = setting(10.0, "frames per second of the video")
    width: int = setting(720, "px, frame width (the paper's Firefly: 720)")
    height: int = setting(540, "px, frame height (the paper's Firefly: 540)")
    drone_size: float = setting(
        0.5, "m, side of the cube that holds the whole drone, rotors included"
    )
    min_range: float = setting(1.5, "m, closest approach to the camera (>= 1)")
    max_range: float = setting(12.0, "m, farthest range")
    max_azimuth: float = setting(45.0, "deg, the flight stays inside +-this bearing left and right")
    min_elevation: float = setting(-5.0, "deg, lowest elevation")
    max_elevation: float = setting(30.0, "deg, highest elevation")
    noise_sigma: float = setting(2.0, "gray levels of sensor noise")
    illumination_drift: float = setting(0.06, "relative amplitude of the slow brightness change")
    shutter: float = setting(0.5, "exposure as a fraction of the frame interval (motion blur)")
    distractors: bool = setting(False, "add a distant walker and a tree swaying in the wind")

    def __post_init__(self) -> None:
        ranges_ok = 1 <= self.min_range < self.max_range
        check_settings(
            "synthetic flight settings",
            self,
            at_least_one=("frames",),
            positive=("fps", "width", "height", "drone_size"),
            non_negative=("noise_sigma", "illumination_drift"),
            probability=("shutter",),
            problems=() if ranges_ok else ["min_range must be >= 1 m and below max_range"],
        )


# ---------------------------------------------------------------------------------------------
# Scene


def _smooth_noise(rng: np.random.Generator, h: int, w: int, cell: int) -> np.ndarray:
    """Zero-mean noise in about [-1, 1] with features about ``cell`` px wide."""
    small = rng.standard_normal((max(2, h // cell + 2), max(2, w // cell + 2))).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w]


def _draw_tree(img: np.ndarray, rng: np.random.Generator, x: int, base_y: int, height: int, dx=0):
    trunk_w = max(2, height // 14)
    cv2.rectangle(img, (x - trunk_w // 2, base_y - height // 2), (x + trunk_w // 2, base_y), 45, -1)
    for _ in range(6):
        cx = x + dx + int(rng.normal(0, height * 0.12))
        cy = base_y - int(height * rng.uniform(0.55, 0.85))
        axes = (int(height * rng.uniform(0.15, 0.28)), int(height * rng.uniform(0.12, 0.22)))
        cv2.ellipse(img, (cx, cy), axes, 0, 0, 360, float(rng.uniform(55, 85)), -1, cv2.LINE_AA)


@dataclass
class Scene:
    """A static background plus the callables that draw its moving distractors at time t."""

    background: np.ndarray  # float32 gray, H x W
    horizon: int
    sway_tree: tuple[int, int, int, int] | None = None  # x, base_y, height, seed
    walker: tuple[float, float, float, float] | None = None  # x0 px, y px, speed px/s, height px

    def sway_tree_box(self) -> BoxXYXY | None:
        """Pixel xyxy of everything the swaying tree covers over its whole sway (None: none).

        Truth for benchmarks: a labeller may be judged apart where the drone crosses it.
        """
        if self.sway_tree is None:
            return None
        x, base_y, height, seed = self.sway_tree
        canvas = np.full(self.background.shape, -1.0, np.float32)
        for dx in range(-2, 3):  # round() of the sway in render, |1.2 sin + 0.8 sin| <= 2
            _draw_tree(canvas, np.random.default_rng(seed), x, base_y, height, dx)
        ys, xs = np.nonzero(canvas >= 0)
        return BoxXYXY(float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))

    def render(self, t: float) -> np.ndarray:
        img = self.background.copy()
        if self.sway_tree is not None:
            x, base_y, height, seed = self.sway_tree
            dx = round(
                1.2 * math.sin(2 * math.pi * 0.4 * t) + 0.8 * math.sin(2 * math.pi * 1.1 * t)
            )
            _draw_tree(img, np.random.default_rng(seed), x, base_y, height, dx)
        if self.walker is not None:
            x0, y, speed, hpx = self.walker
            w = img.shape[1]
            x = (x0 + speed * t) % w
            body = np.array([[x - hpx * 0.12, y - hpx * 0.8], [x + hpx * 0.12, y]], np.float32)
            cv2.rectangle(img, tuple(body[0].astype(int)), tuple(body[1].astype(int)), 50, -1)
            cv2.circle(img, (int(x), int(y - hpx * 0.9)), max(1, int(hpx * 0.1)), 60, -1)
        return img


def make_scene(rng: np.random.Generator, width: int, height: int, distractors: bool) -> Scene:
    """Paint a random outdoor background: sky, ground, trees, buildings, poles, wires, fence."""
    h, w = height, width
    horizon = int(h * rng.uniform(0.5, 0.72))
    yy = np.arange(h, dtype=np.float32)[:, None]
    sky_top, sky_low = rng.uniform(195, 235), rng.uniform(165, 200)
    sky = sky_top + (sky_low - sky_top) * (yy / max(1, horizon))
    img = np.broadcast_to(sky, (h, w)).astype(np.float32).copy()
    img += 8 * _smooth_noise(rng, h, w, 90)  # clouds
    ground_level = rng.uniform(85, 125)
    img[horizon:] = ground_level + 10 * _smooth_noise(rng, h - horizon, w, 25)
    img[horizon:] += 5 * _smooth_noise(rng, h - horizon, w, 4)
    for _ in range(rng.integers(1, 4)):  # buildings
        bw, bh = int(rng.uniform(0.06, 0.18) * w), int(rng.uniform(0.06, 0.2) * h)
        bx = int(rng.uniform(0, w - bw))
        shade = float(rng.uniform(70, 150))
        cv2.rectangle(img, (bx, horizon - bh), (bx + bw, horizon + 2), shade, -1)
        for wy in range(horizon - bh + 6, horizon - 6, 14):
            for wx in range(bx + 5, bx + bw - 8, 14):
                cv2.rectangle(img, (wx, wy), (wx + 5, wy + 6), shade - 40, -1)
    for _ in range(rng.integers(3, 9)):  # trees along the horizon
        _draw_tree(
            img,
            rng,
            int(rng.uniform(0, w)),
            horizon + int(rng.uniform(0, 12)),
            int(rng.uniform(0.08, 0.3) * h),
        )
    poles = sorted(int(rng.uniform(0, w)) for _ in range(rng.integers(2, 5)))
    pole_top = horizon - int(rng.uniform(0.1, 0.3) * h)
    for px in poles:  # poles and the wires between them: thin lines like drone arms
        cv2.line(img, (px, horizon + 15), (px, pole_top), 40, 2, cv2.LINE_AA)
        cv2.line(img, (px - 10, pole_top + 6), (px + 10, pole_top + 6), 40, 2, cv2.LINE_AA)
    for a, b in itertools.pairwise(poles):
        cv2.line(img, (a, pole_top + 6), (b, pole_top + 9), 60, 1, cv2.LINE_AA)
    fence_y = horizon + int(rng.uniform(0.15, 0.3) * (h - horizon))
    for fy in (fence_y, fence_y + 12):
        cv2.line(img, (0, fy), (w, fy + 3), 150, 2, cv2.LINE_AA)
    for fx in range(int(rng.uniform(0, 30)), w, 30):
        cv2.line(img, (fx, fence_y - 6), (fx, fence_y + 20), 140, 2, cv2.LINE_AA)
    scene = Scene(img, horizon)
    if distractors:
        scene.sway_tree = (
            int(rng.uniform(0.1, 0.9) * w),
            horizon + 5,
            int(0.22 * h),
            int(rng.integers(1 << 30)),
        )
        scene.walker = (
            float(rng.uniform(0, w)),
            float(horizon + 0.08 * (h - horizon)),
            float(rng.choice([-1, 1]) * rng.uniform(3, 6)),
            float(rng.uniform(8, 12)),
        )
    return scene


# ---------------------------------------------------------------------------------------------
# Drone


def _rotation(yaw: float, roll: float, pitch: float) -> np.ndarray:
    """Body (x forward, y left, z up) to camera (X right, Y down, Z forward) rotation."""
    body_to_level = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=np.float64)
    cy, sy, cr, sr, cp, sp = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
    )
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return body_to_level @ rz @ ry @ rx


def _circle(center: np.ndarray, radius: float, n=20) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return center + radius * np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)


def render_drone_masks(
    camera: Camera, position: np.ndarray, rotation: np.ndarray, size: float
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]] | None:
    """Opaque and rotor-disc masks (float32 in [0, 1]) of a drone, cropped to its region.

    Returns (opaque, discs, (x0, y0)) with the crop's top-left corner in image pixels, or None if
    the drone is behind the camera or outside the image.
    """
    s = size
    arm = 0.3 * s  # motor distance from the centre
    rotor_r = 0.2 * s
    motors = [
        np.array([arm * math.cos(a), arm * math.sin(a), 0.05 * s])
        for a in (math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4)
    ]
    body = np.array(
        [
            [x, y, z]
            for x in (-0.1 * s, 0.1 * s)
            for y in (-0.08 * s, 0.08 * s)
            for z in (-0.04 * s, 0.06 * s)
        ]
    )
    gear = [
        (
            np.array([0.08 * s * sx, 0.1 * s * sy, -0.04 * s]),
            np.array([0.1 * s * sx, 0.14 * s * sy, -0.25 * s]),
        )
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    discs = [_circle(m + np.array([0, 0, 0.03 * s]), rotor_r) for m in motors]
    parts = [body, *discs, *[np.stack(g) for g in gear], np.stack(motors), np.zeros((1, 3))]
    world = [p @ rotation.T + position for p in parts]
    uv = [camera.project(p) for p in world]
    allpts = np.concatenate(uv)
    if np.isnan(allpts).any():
        return None
    depth = float(position[2])
    px_per_m = camera.fu / depth
    pad = int(px_per_m * 0.05 * s) + 4
    x0, y0 = np.floor(allpts.min(axis=0)).astype(int) - pad
    x1, y1 = np.ceil(allpts.max(axis=0)).astype(int) + pad
    if x1 < 0 or y1 < 0 or x0 >= camera.width or y0 >= camera.height:
        return None
    shape = (y1 - y0, x1 - x0)
    opaque = np.zeros(shape, np.uint8)
    disc_mask = np.zeros(shape, np.uint8)
    scale = 1 << SUBPIXEL_SHIFT

    def fix(p: np.ndarray) -> np.ndarray:
        return np.round((p - [x0, y0]) * scale).astype(np.int32)

    def thick(metres: float) -> int:
        return max(1, round(px_per_m * metres))

    motor_uv = fix(uv[-2])
    centre_uv = fix(uv[-1])[0]
    for m in motor_uv:  # arms, then motors
        cv2.line(
            opaque, tuple(centre_uv), tuple(m), 255, thick(0.025 * s), cv2.LINE_AA, SUBPIXEL_SHIFT
        )
        cv2.circle(
            opaque,
            tuple(m),
            max(scale, int(px_per_m * 0.03 * s * scale)),
            255,
            -1,
            cv2.LINE_AA,
            SUBPIXEL_SHIFT,
        )
    hull = cv2.convexHull(fix(uv[0]))
    cv2.fillConvexPoly(opaque, hull, 255, cv2.LINE_AA, SUBPIXEL_SHIFT)
    for g in uv[5:9]:
        a, b = fix(g)
        cv2.line(opaque, tuple(a), tuple(b), 255, thick(0.012 * s), cv2.LINE_AA, SUBPIXEL_SHIFT)
    for d in uv[1:5]:
        cv2.fillPoly(disc_mask, [fix(d)], 255, cv2.LINE_AA, SUBPIXEL_SHIFT)
    return opaque.astype(np.float32) / 255, disc_mask.astype(np.float32) / 255, (int(x0), int(y0))


DRONE_GRAY = 30.0  # body, arms, motors: dark
DISC_GRAY = 45.0  # the blur of spinning blades
DISC_OPACITY = 0.45


def composite_drone(
    img: np.ndarray, masks: list[tuple[np.ndarray, np.ndarray, tuple[int, int]]]
) -> BoxXYXY | None:
    """Blend the exposure's drone renders (one per sub-frame) into ``img``; return the truth box."""
    if not masks:
        return None
    h, w = img.shape
    alpha_sum = np.zeros_like(img)
    colour_sum = np.zeros_like(img)
    for opaque, disc, (x0, y0) in masks:
        ya, yb = max(0, y0), min(h, y0 + opaque.shape[0])
        xa, xb = max(0, x0), min(w, x0 + opaque.shape[1])
        if ya >= yb or xa >= xb:
            continue
        o = opaque[ya - y0 : yb - y0, xa - x0 : xb - x0]
        d = disc[ya - y0 : yb - y0, xa - x0 : xb - x0] * DISC_OPACITY
        a = o + d * (1 - o)
        alpha_sum[ya:yb, xa:xb] += a
        colour_sum[ya:yb, xa:xb] += o * DRONE_GRAY + d * (1 - o) * DISC_GRAY
    n = len(masks)
    alpha = alpha_sum / n
    colour = np.divide(colour_sum, alpha_sum, out=np.zeros_like(img), where=alpha_sum > 0)
    before = img.copy()
    img[:] = img * (1 - alpha) + colour * alpha
    # Visible: drawn with some opacity *and* differing from what lies behind it by more than
    # noise; a rotor disc over a dark tree, as dark as the tree, is not part of the box.
    ys, xs = np.nonzero((alpha > TRUTH_ALPHA) & (np.abs(img - before) >= VISIBLE_CONTRAST))
    if len(xs) == 0:
        return None
    return BoxXYXY(float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))


# ---------------------------------------------------------------------------------------------
# Flight path


class SmoothPath:
    """Range, azimuth and elevation as sums of slow random sinusoids; yaw drifts."""

    def __init__(self, rng: np.random.Generator, cfg: FlightConfig):
        self.cfg = cfg
        self.terms = {
            key: [
                (rng.uniform(0.3, 1.0), rng.uniform(1 / 30, 1 / 8), rng.uniform(0, 2 * np.pi))
                for _ in range(3)
            ]
            for key in ("range", "azimuth", "elevation", "yaw")
        }

    def _signal(self, key: str, t: float) -> float:
        """In [-1, 1]."""
        terms = self.terms[key]
        total = sum(a * math.sin(2 * math.pi * f * t + p) for a, f, p in terms)
        return total / sum(a for a, _, _ in terms)

    def position(self, t: float) -> np.ndarray:
        c = self.cfg
        rng_m = c.min_range + (c.max_range - c.min_range) * (0.5 + 0.5 * self._signal("range", t))
        az = math.radians(c.max_azimuth * self._signal("azimuth", t))
        mid, half = (c.max_elevation + c.min_elevation) / 2, (c.max_elevation - c.min_elevation) / 2
        el = math.radians(mid + half * self._signal("elevation", t))
        return point_at(rng_m, az, el)

    def rotation(self, t: float, dt: float) -> np.ndarray:
        acc = (self.position(t + dt) - 2 * self.position(t) + self.position(t - dt)) / dt**2
        roll = float(np.clip(acc[0] * 0.05, -0.3, 0.3))
        pitch = float(np.clip(acc[2] * 0.05, -0.3, 0.3))
        return _rotation(math.pi * self._signal("yaw", t), roll, pitch)


# ---------------------------------------------------------------------------------------------
# Flights


def _finish_frame(img: np.ndarray, rng: np.random.Generator, gain: float, sigma: float):
    out = img * gain + rng.normal(0, sigma, img.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


def render_flight_frames(cfg: FlightConfig, seed: int, camera: Camera | None = None):
    """Yield (index, time s, gray uint8 frame, truth dict) for each frame of one flight."""
    rng = np.random.default_rng(seed)
    cam = camera or Camera.default_for(cfg.width, cfg.height)
    scene = make_scene(rng, cfg.width, cfg.height, cfg.distractors)
    path = SmoothPath(rng, cfg)
    dt = 1.0 / cfg.fps
    drift_phase = rng.uniform(0, 2 * np.pi)
    tree = scene.sway_tree_box()
    for i in range(cfg.frames):
        t = i * dt
        img = scene.render(t)
        exposure = cfg.shutter * dt
        pos = path.position(t)
        speed_px = np.linalg.norm(path.position(t) - path.position(t - exposure)) * cam.fu / pos[2]
        steps = int(np.clip(math.ceil(speed_px / 1.5), 1, 8))
        masks = []
        for k in range(steps):
            ts = t - exposure * (1 - (k + 0.5) / steps)
            m = render_drone_masks(cam, path.position(ts), path.rotation(ts, dt), cfg.drone_size)
            if m is not None:
                masks.append(m)
        box = composite_drone(img, masks) if len(masks) == steps else None
        if box is None and masks:  # partly behind the image edge on some sub-frames
            box = composite_drone(img, masks)
        gain = 1 + cfg.illumination_drift * math.sin(2 * math.pi * t / 40 + drift_phase)
        frame = _finish_frame(img, rng, gain, cfg.noise_sigma)
        in_view = (
            box is not None
            and box.x1 > 0
            and box.y1 > 0
            and box.x2 < cam.width
            and box.y2 < cam.height
        )
        az = math.degrees(math.atan2(pos[0], pos[2]))
        el = math.degrees(math.atan2(-pos[1], math.hypot(pos[0], pos[2])))
        truth = {
            "index": i,
            "time": round(t, 6),
            "box_xyxy": box.as_list() if box else None,
            "in_view": bool(in_view),
            "position_m": [round(float(v), 4) for v in pos],
            "range_m": round(float(np.linalg.norm(pos)), 4),
            "bearing_deg": {"azimuth": round(az, 3), "elevation": round(el, 3)},
            "swaying_tree_xyxy": tree.as_list() if tree else None,
        }
        yield i, t, frame, truth


def write_flight(
    folder: Path, cfg: FlightConfig, seed: int, progress: Callable[[], None] | None = None
) -> Path:
    """Write one flight: ``flight.mp4`` (or ``.avi``), ``camera.yaml`` and ``truth.json``."""
    folder.mkdir(parents=True, exist_ok=True)
    cam = Camera.default_for(cfg.width, cfg.height)
    cam.save(folder / "camera.yaml")
    writer, video = open_video_writer(folder, cfg.fps, (cfg.width, cfg.height))
    frames = []
    try:
        for _, _, frame, truth in render_flight_frames(cfg, seed, cam):
            writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
            frames.append(truth)
            if progress:
                progress()
    finally:
        writer.release()
    doc = {
        "video": video.name,
        "camera": "camera.yaml",
        "fps": cfg.fps,
        "width": cfg.width,
        "height": cfg.height,
        "drone_size_m": cfg.drone_size,
        "seed": seed,
        "box_format": "pixel xyxy, 0-based, exclusive right/bottom edge",
        "frames": frames,
    }
    write_json(folder / "truth.json", doc)
    return video


# ---------------------------------------------------------------------------------------------
# A YOLO dataset straight from truth


def render_dataset_image(
    rng: np.random.Generator, cfg: FlightConfig, cam: Camera
) -> tuple[np.ndarray, list[BoxXYXY]]:
    """A random scene with 0-3 drones at random poses; returns the gray image and drone boxes."""
    scene = make_scene(rng, cfg.width, cfg.height, cfg.distractors)
    img = scene.render(float(rng.uniform(0, 30)))
    n = int(rng.choice([0, 1, 2, 3], p=[0.1, 0.5, 0.25, 0.15]))
    boxes = []
    for _ in range(n):
        rng_m = rng.uniform(cfg.min_range, cfg.max_range)
        az = math.radians(rng.uniform(-cfg.max_azimuth, cfg.max_azimuth))
        el = math.radians(rng.uniform(cfg.min_elevation, cfg.max_elevation))
        pos = point_at(rng_m, az, el)
        rot = _rotation(rng.uniform(-np.pi, np.pi), rng.normal(0, 0.1), rng.normal(0, 0.1))
        m = render_drone_masks(cam, pos, rot, cfg.drone_size)
        box = composite_drone(img, [m]) if m is not None else None
        if box is not None and box.width >= 2 and box.height >= 2:
            boxes.append(box.clip(cfg.width, cfg.height))
    gain = 1 + rng.uniform(-cfg.illumination_drift, cfg.illumination_drift) * 3
    return _finish_frame(img, rng, gain, cfg.noise_sigma), boxes


def write_flights(
    out: Path,
    flights: int,
    cfg: FlightConfig,
    seed: int = 0,
    *,
    overwrite: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
) -> list[Path]:
    """Write ``flights`` flights ``out/flight_000``, ... (flight k from seed ``seed + k``);
    returns their videos. Each is checked before any is written: an existing flight is kept
    unless ``overwrite``. ``progress(flight, frames done, frames)`` reports each frame."""
    folders = [Path(out) / f"flight_{k:03d}" for k in range(flights)]
    for folder in folders:
        if (folder / "truth.json").exists() and not overwrite:
            raise OutputExistsError(
                f"{folder}: flight exists already (pass `overwrite=True` to replace it)"
            )
    videos = []
    for k, folder in enumerate(folders):
        done = iter(range(1, cfg.frames + 1))
        report = (
            (lambda n=folder.name, d=done: progress(n, next(d), cfg.frames)) if progress else None
        )
        videos.append(write_flight(folder, cfg, seed + k, progress=report))
    return videos


def write_dataset(
    root: Path,
    images: int,
    seed: int,
    cfg: FlightConfig,
    val_fraction: float = 0.2,
    progress: Callable[[], None] | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Write a YOLO dataset (``images/{train,val}``, ``labels/...``, ``data.yaml``) from truth;
    an existing one is kept unless ``overwrite``."""
    if (Path(root) / "data.yaml").exists() and not overwrite:
        raise OutputExistsError(
            f"{root}: a dataset exists already (pass `overwrite=True` to replace it)"
        )
    rng = np.random.default_rng(seed)
    cam = Camera.default_for(cfg.width, cfg.height)
    n_val = max(1, round(images * val_fraction)) if images > 1 else 0
    for i in range(images):
        split = "val" if i >= images - n_val else "train"
        img, boxes = render_dataset_image(rng, cfg, cam)
        name = f"synth_{i:06d}"
        atomic_write_bytes(root / "images" / split / f"{name}.png", encode_image(img, ".png"))
        write_yolo(root / "labels" / split / f"{name}.txt", boxes, cfg.width, cfg.height)
        if progress:
            progress()
    write_data_yaml(root / "data.yaml", root.resolve(), ["images/train"], ["images/val"])
    return root / "data.yaml"
