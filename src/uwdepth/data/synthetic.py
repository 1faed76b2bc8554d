"""The embedded benchmark: procedurally rendered forward-looking canyon dives.

Each scene is a seeded heightfield canyon (seabed relief, boulders, outcrops and
walls) seen from a smoothly moving camera. Rays are marched through the
heightfield; hit points get a Lambertian albedo from 3-D procedural texture in
world coordinates, so every frame of a scene sees the same surface colours
(multi-view consistent). Lighting is sun from above, moving surface caustics and
an optional vehicle light; water is applied through :mod:`uwdepth.physics`.
Every underwater frame has an in-air twin: same geometry and pose, no water.

Coordinates: world X right, Y along the canyon, Z up (metres). Cameras use the
OpenCV convention (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uwdepth.data import physics
from uwdepth.data.layout import FLSEA_CANYONS_INTRINSICS

MAX_RANGE_M = 15.0  # rays that travel this far without a hit are open water
GRID_STEP_M = 0.04


@dataclass(frozen=True)
class SceneSpec:
    """What distinguishes one rendered scene; all of it follows from the seed."""

    name: str
    seed: int
    frames: int
    width: int
    height: int
    water: str
    speed: float  # metres per frame along the canyon
    vehicle_light: bool
    altitude: float | None = None  # metres above the seabed; None: drawn from the seed (1.3 to 2.0)
    pitch_deg: float = -14.0  # the camera's mean tilt below the horizon


@dataclass
class RenderedFrame:
    """One frame and its twin. image/image_air: [H,W,3] uint8 RGB; depth: [H,W] z-depth in
    metres, 0 on open water; background: [H,W] bool; pose: [4,4] camera-to-world."""

    image: np.ndarray
    image_air: np.ndarray
    depth: np.ndarray
    background: np.ndarray
    pose: np.ndarray


def intrinsics_for(width: int, height: int) -> np.ndarray:
    """FLSea's canyon intrinsics scaled to width x height. Returns K [3,3]."""
    flsea = FLSEA_CANYONS_INTRINSICS  # the benchmark keeps FLSea's field of view
    sx, sy = width / flsea.width, height / flsea.height
    fx, fy, cx, cy = flsea.fx, flsea.fy, flsea.cx, flsea.cy
    return np.array([[fx * sx, 0, cx * sx], [0, fy * sy, cy * sy], [0, 0, 1]], dtype=np.float64)


# ---------------------------------------------------------------- procedural noise
def _hash3(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random value in [0,1) per integer lattice point."""
    h = (ix.astype(np.uint32) * np.uint32(73856093)) ^ (iy.astype(np.uint32) * np.uint32(19349663))
    h ^= iz.astype(np.uint32) * np.uint32(83492791) ^ np.uint32((seed * 2654435761) & 0xFFFFFFFF)
    h ^= h >> np.uint32(13)
    h *= np.uint32(1274126177)
    h ^= h >> np.uint32(16)
    return h.astype(np.float32) / np.float32(2**32)


def value_noise3(points: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """Smooth 3-D value noise. points: [N,3] metres; scale: feature size in metres. Returns [N] in [0,1]."""
    p = points / scale
    base = np.floor(p)
    frac = p - base
    w = frac * frac * (3.0 - 2.0 * frac)  # smoothstep keeps the texture free of lattice creases
    i = base.astype(np.int64)
    out = np.zeros(len(points), dtype=np.float32)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                corner = _hash3(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
                weight = ((w[:, 0] if dx else 1 - w[:, 0]) * (w[:, 1] if dy else 1 - w[:, 1])
                          * (w[:, 2] if dz else 1 - w[:, 2]))
                out += corner * weight.astype(np.float32)
    return out


def fbm3(points: np.ndarray, scale: float, octaves: int, seed: int) -> np.ndarray:
    """Fractal sum of value noise, roughly in [0,1]. points: [N,3]."""
    total = np.zeros(len(points), dtype=np.float32)
    amplitude, norm = 1.0, 0.0
    for octave in range(octaves):
        total += amplitude * value_noise3(points, scale / 2**octave, seed + 101 * octave)
        norm += amplitude
        amplitude *= 0.5
    return total / norm


def _smooth_grid(rng: np.random.Generator, shape: tuple[int, int], cells: float) -> np.ndarray:
    """Random field with features about `cells` grid steps wide, roughly in [-1,1]. Returns shape."""
    coarse = (max(2, int(shape[0] / cells) + 2), max(2, int(shape[1] / cells) + 2))
    lattice = rng.uniform(-1, 1, coarse).astype(np.float32)
    return cv2.resize(lattice, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


# ---------------------------------------------------------------- geometry
SAMPLE_ROW = 1024  # points per row of a remap lookup
@dataclass
class Canyon:
    """A heightfield canyon. height: [Ny,Nx] metres; origin: world (x,y) of cell (0,0)."""

    height: np.ndarray
    origin: tuple[float, float]
    step: float
    centre_line: np.ndarray  # [Ny] world x of the canyon axis per row

    def sample(self, field: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear lookup of a grid field at world points. x,y: [N]. Returns [N]."""
        n = np.size(x)
        # remap wants both sides of its maps under 32767: lay the points out in rows of 1024
        padded = -(-n // SAMPLE_ROW) * SAMPLE_ROW
        map_x = np.zeros(padded, np.float32)
        map_y = np.zeros(padded, np.float32)
        map_x[:n] = (np.ravel(x) - self.origin[0]) / self.step
        map_y[:n] = (np.ravel(y) - self.origin[1]) / self.step
        out = cv2.remap(field, map_x.reshape(-1, SAMPLE_ROW), map_y.reshape(-1, SAMPLE_ROW), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(-1)[:n]

    def axis_x(self, y: np.ndarray | float) -> np.ndarray:
        """World x of the canyon axis at world y."""
        rows = (np.asarray(y) - self.origin[1]) / self.step
        return np.interp(rows, np.arange(len(self.centre_line)), self.centre_line)


def build_canyon(rng: np.random.Generator, length_m: float) -> Canyon:
    """Seabed relief, boulders, outcrops and two walls along a meandering axis."""
    half_extent = 14.0
    origin = (-half_extent, -6.0)
    ny = int((length_m + MAX_RANGE_M + 12.0) / GRID_STEP_M)
    nx = int(2 * half_extent / GRID_STEP_M)
    ys = origin[1] + GRID_STEP_M * np.arange(ny)
    xs = origin[0] + GRID_STEP_M * np.arange(nx)
    gx, gy = np.meshgrid(xs, ys)

    phase = rng.uniform(0, 2 * np.pi, 2)
    centre = 1.6 * np.sin(ys / 9.0 + phase[0]) + 0.8 * np.sin(ys / 4.3 + phase[1])
    half_width = rng.uniform(2.6, 4.0) + 0.8 * _smooth_grid(rng, (ny, 1), 150)[:, 0]
    wall_height = rng.uniform(2.5, 4.5)

    # Gentle descent with undulations makes some far floor fall out of view: open water.
    slope = rng.uniform(0.02, 0.07)
    floor = -slope * gy + 0.5 * _smooth_grid(rng, (ny, nx), 120) + 0.18 * _smooth_grid(rng, (ny, nx), 25)
    floor += 0.04 * _smooth_grid(rng, (ny, nx), 4)
    across = np.abs(gx - centre[:, None]) - half_width[:, None]
    wall_profile = 1.0 / (1.0 + np.exp(-across / 0.35))  # steep but finite slope keeps marching safe
    wall = wall_height * (0.8 + 0.4 * _smooth_grid(rng, (ny, nx), 60)) * wall_profile
    wall += 0.5 * wall_profile * _smooth_grid(rng, (ny, nx), 10)
    height = floor + wall

    for _ in range(int(length_m * 1.3)):  # boulders (small) and outcrops (large, near walls)
        outcrop = rng.uniform() < 0.25
        by = rng.uniform(ys[0] + 2, ys[-1] - 2)
        row = int((by - origin[1]) / GRID_STEP_M)
        side = rng.choice([-1, 1])
        bx = centre[row] + (side * half_width[row] * rng.uniform(0.6, 1.0) if outcrop
                            else rng.uniform(-1, 1) * half_width[row] * 0.8)
        radius = rng.uniform(0.8, 1.8) if outcrop else rng.uniform(0.25, 0.8)
        bump = rng.uniform(0.5, 1.1) * radius * (1.6 if outcrop else 1.0)
        r0, r1 = max(0, row - int(radius / GRID_STEP_M) - 1), min(ny, row + int(radius / GRID_STEP_M) + 2)
        c = int((bx - origin[0]) / GRID_STEP_M)
        c0, c1 = max(0, c - int(radius / GRID_STEP_M) - 1), min(nx, c + int(radius / GRID_STEP_M) + 2)
        d2 = ((gx[r0:r1, c0:c1] - bx) ** 2 + (gy[r0:r1, c0:c1] - by) ** 2) / radius**2
        dome = bump * np.sqrt(np.clip(1.0 - d2, 0.0, None))
        height[r0:r1, c0:c1] = np.maximum(height[r0:r1, c0:c1], height[r0:r1, c0:c1].min() + dome)
    height = cv2.GaussianBlur(height.astype(np.float32), (0, 0), 1.0)  # soften dome rims
    return Canyon(height=height, origin=origin, step=GRID_STEP_M, centre_line=centre.astype(np.float64))


# ---------------------------------------------------------------- camera path
def rotation_from_angles(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world rotation [3,3] for a camera looking along world +Y, then yawed
    (about world Z, positive to the left), pitched (positive up) and rolled."""
    base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # columns: camera x, y, z in world
    cz, sz = np.cos(yaw), np.sin(yaw)
    yaw_m = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    cp, sp = np.cos(pitch), np.sin(pitch)
    pitch_m = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])  # about camera x; positive tilts z up
    cr, sr = np.cos(roll), np.sin(roll)
    roll_m = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return yaw_m @ base @ pitch_m @ roll_m


def camera_path(rng: np.random.Generator, canyon: Canyon, frames: int, speed: float, altitude: float | None = None,
                *, pitch_deg: float = -14.0) -> np.ndarray:
    """Smooth camera-to-world poses [frames,4,4] following the canyon at a near-constant altitude
    (drawn from rng unless given), tilted pitch_deg on average."""
    i = np.arange(frames, dtype=np.float64)
    ph = rng.uniform(0, 2 * np.pi, 6)
    y = speed * i
    x = canyon.axis_x(y) + 0.5 * np.sin(i / 37.0 + ph[0])
    ground = canyon.sample(canyon.height, x, y).astype(np.float64)
    ground = np.convolve(np.pad(ground, 15, mode="edge"), np.ones(31) / 31, mode="valid")
    drawn = rng.uniform(1.3, 2.0)  # drawn either way, so that a given altitude changes nothing else
    z = ground + (drawn if altitude is None else altitude) + 0.25 * np.sin(i / 23.0 + ph[1])
    heading = np.gradient(x) / max(speed, 1e-6)
    yaw = -np.arctan(heading) + 0.06 * np.sin(i / 29.0 + ph[2])
    pitch = np.deg2rad(pitch_deg + 4.0 * np.sin(i / 41.0 + ph[3]))
    roll = np.deg2rad(2.0 * np.sin(i / 19.0 + ph[4]))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for k in range(frames):
        poses[k, :3, :3] = rotation_from_angles(yaw[k], pitch[k], roll[k])
        poses[k, :3, 3] = (x[k], y[k], z[k])
    return poses


# ---------------------------------------------------------------- ray marching
def march(canyon: Canyon, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Distance along each unit ray to the heightfield, np.inf when nothing is hit
    within MAX_RANGE_M. origin: [3]; dirs: [N,3] unit vectors. Returns [N].

    Sphere-tracing-like steps bracket each ray's first crossing; the brackets of all rays are then
    bisected together, in one lookup per halving rather than one per step that found a crossing.
    Every ray's arithmetic is the same either way, so the distances are too."""
    n = len(dirs)
    hit = np.full(n, np.inf)
    active, t, d = np.arange(n), np.full(n, 0.05), dirs  # the rays still marching, their t and directions
    last_step = np.zeros(n)
    top = float(canyon.height.max())
    crossed, lows, highs = [], [], []
    for _ in range(160):
        if active.size == 0:
            break
        p = origin + t[:, None] * d
        above = p[:, 2] - canyon.sample(canyon.height, p[:, 0], p[:, 1])
        inside = above <= 0
        if inside.any():  # bracketed a crossing between the last step and this one
            crossed.append(active[inside])
            lows.append(t[inside] - last_step[inside])
            highs.append(t[inside])
        step = np.maximum(0.3 * above, 0.01)
        escaped = (t > MAX_RANGE_M) | ((d[:, 2] > 0) & (p[:, 2] > top))
        keep = ~inside & ~escaped
        last_step = step[keep]
        active, t, d = active[keep], (t + step)[keep], d[keep]
    if crossed:
        idx, lo, hi = np.concatenate(crossed), np.concatenate(lows), np.concatenate(highs)
        ray = dirs[idx]
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            q = origin + mid[:, None] * ray
            below = q[:, 2] <= canyon.sample(canyon.height, q[:, 0], q[:, 1])
            hi = np.where(below, mid, hi)
            lo = np.where(below, lo, mid)
        hit[idx] = hi
    return np.where(hit <= MAX_RANGE_M, hit, np.inf)


# ---------------------------------------------------------------- shading
ALBEDOS = {  # linear RGB; red rock and green growth make the red-channel prior imperfect
    "sand": (0.72, 0.64, 0.48),
    "rock": (0.50, 0.30, 0.22),
    "dark_rock": (0.26, 0.25, 0.24),
    "growth": (0.20, 0.42, 0.18),
}


def albedo_at(points: np.ndarray, normal_z: np.ndarray, seed: int) -> np.ndarray:
    """Lambertian albedo from world-space texture. points: [N,3]; normal_z: [N]. Returns [N,3]."""
    steep = np.clip((0.85 - normal_z) / 0.35, 0, 1)
    patches = fbm3(points, 1.6, 3, seed + 1)
    growth = np.clip((fbm3(points, 0.9, 2, seed + 2) - 0.52) * 6, 0, 1) * (1 - 0.5 * steep)
    red_rock = np.clip((patches - 0.45) * 5, 0, 1)
    rock = red_rock[:, None] * ALBEDOS["rock"] + (1 - red_rock[:, None]) * ALBEDOS["dark_rock"]
    ground = steep[:, None] * rock + (1 - steep[:, None]) * ALBEDOS["sand"]
    colour = growth[:, None] * ALBEDOS["growth"] + (1 - growth[:, None]) * ground
    detail = 0.55 + 0.9 * fbm3(points, 0.12, 3, seed + 3)  # fine texture for photometric matching
    return (colour * detail[:, None]).astype(np.float32)


def caustics_at(points: np.ndarray, time_s: float, seed: int) -> np.ndarray:
    """Moving bright network of surface caustics. points: [N,3]. Returns [N] in [0,1]."""
    q = np.column_stack([points[:, 0], points[:, 1], np.full(len(points), 0.35 * time_s)])
    ridge = 1.0 - np.abs(2.0 * fbm3(q, 0.7, 2, seed + 7) - 1.0)
    return ridge**8


SUN = np.array([0.25, 0.15, 0.96]) / np.linalg.norm([0.25, 0.15, 0.96])


def render_scene(spec: SceneSpec, fps: float = 20.0):
    """Yield a :class:`RenderedFrame` per frame of the scene, deterministically from spec.seed.

    Also returns intrinsics via ``intrinsics_for(spec.width, spec.height)``.
    """
    rng = np.random.default_rng(spec.seed)
    water = physics.WATER_TYPES[spec.water]
    canyon = build_canyon(rng, spec.frames * spec.speed)
    grad_y, grad_x = np.gradient(canyon.height, canyon.step)
    poses = camera_path(rng, canyon, spec.frames, spec.speed, spec.altitude, pitch_deg=spec.pitch_deg)
    noise_rng = np.random.default_rng(spec.seed + 99991)

    K = intrinsics_for(spec.width, spec.height)
    u, v = np.meshgrid(np.arange(spec.width) + 0.5, np.arange(spec.height) + 0.5)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    rays_cam = pix @ np.linalg.inv(K).T  # z = 1: z-depth = range / |ray|
    ray_norm = np.linalg.norm(rays_cam, axis=1)
    rays_cam_unit = rays_cam / ray_norm[:, None]
    rows = (v.ravel() / spec.height)[:, None]
    veil = np.asarray(water.veiling_light, np.float32) * (1.18 - 0.36 * rows)  # brighter towards the surface
    sky = np.array([0.62, 0.70, 0.80], np.float32) * (1.1 - 0.3 * rows)

    for k in range(spec.frames):
        pose = poses[k]
        dirs = rays_cam_unit @ pose[:3, :3].T
        origin = pose[:3, 3]
        rng_m = march(canyon, origin, dirs)
        hit = np.isfinite(rng_m)
        pts = origin + rng_m[hit, None] * dirs[hit]
        nx = -canyon.sample(grad_x, pts[:, 0], pts[:, 1])
        ny = -canyon.sample(grad_y, pts[:, 0], pts[:, 1])
        normals = np.column_stack([nx, ny, np.ones(len(pts))])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        albedo = albedo_at(pts, normals[:, 2], spec.seed)
        sun = np.clip(normals @ SUN, 0, None)[:, None]
        air_light = albedo * (0.35 + 0.75 * sun)
        light = 0.30 + 0.55 * sun + 0.9 * caustics_at(pts, k / fps, spec.seed)[:, None] * normals[:, 2:3].clip(0)
        if spec.vehicle_light:
            cos_out = np.clip(-(normals * dirs[hit]).sum(1), 0, None)
            spot = rays_cam_unit[hit, 2] ** 6  # beam falls off away from the optical axis
            light = light + (2.5 * spot * cos_out / np.maximum(rng_m[hit], 0.5) ** 2)[:, None]
        radiance = np.zeros((len(dirs), 3), np.float32)
        radiance[hit] = albedo * light
        under = physics.form_image(radiance.reshape(spec.height, spec.width, 3),
                                   rng_m.reshape(spec.height, spec.width), water,
                                   veil.reshape(spec.height, spec.width, 3))
        air = np.broadcast_to(sky, (len(dirs), 3)).copy()
        air[hit] = air_light
        depth = np.where(hit, rng_m / ray_norm, 0.0).reshape(spec.height, spec.width)
        yield RenderedFrame(
            image=_to_uint8(under, noise_rng),
            image_air=_to_uint8(air.reshape(spec.height, spec.width, 3), noise_rng),
            depth=depth.astype(np.float32),
            background=~hit.reshape(spec.height, spec.width),
            pose=pose.copy(),
        )


def _to_uint8(linear: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Shot + read noise, gamma 1/2.2 and 8-bit quantisation. linear: [H,W,3]."""
    signal = np.clip(linear, 0, None)
    noisy = signal + rng.normal(0, 1, signal.shape) * np.sqrt(0.003**2 + 0.0004 * signal)
    encoded = np.clip(noisy, 0, 1) ** (1 / 2.2)
    return np.round(encoded * 255).astype(np.uint8)
