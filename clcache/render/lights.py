"""Emitter packing and the power-proportional light-selection cdf (see ``cl/render/lights.h``),
built by render/device_scene.py. Point and spot lights, then distant lights, follow the
emissive triangles in the records and the cdf (kind LIGHT_KIND_POINT or LIGHT_KIND_DISTANT in a
record's row 3), then the environment (the constant infinite lights, summed, and at most
one image map: the last record; its map and distribution: render/environment.py). A distant
light's photons leave a disk as wide as the scene's bounding sphere, so its power is its
irradiance times that disk's area; the environment's enter through such a disk from every
direction: pi R^2 times the integral of its radiance over the sphere (4 pi^2 R^2 L for a
constant one)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.layouts import (EMITTER_ROWS, LIGHT_KIND_DISTANT, LIGHT_KIND_INFINITE,
                            LIGHT_KIND_POINT, LIGHT_ROWS)
from ..scene.model import FALLOFFS, Scene
from .environment import NO_MAP, environment, pack_environment

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def triangle_areas(tris: np.ndarray) -> np.ndarray:
    """Areas of (F,3,3) triangles, in float64."""
    t = tris.astype(np.float64)
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


@dataclass
class LightTable:
    emitters: np.ndarray     # (2E, 4) float32: (L, twosided), (pdf_area, 0, 0, 0)
    slots: np.ndarray        # (N,) int32 BVH slots of emissive triangles with power > 0
    records: np.ndarray      # (LIGHT_ROWS N, 4) float32: a light sample's data, light_records
    cdf: np.ndarray          # (N+1,) float32, cdf[0] = 0, cdf[N] = 1
    power: np.ndarray        # (N + P,) float64 power (luminance x area x sides x pi) per
    total_power: float       # triangle, then per point light
    points: int = 0          # point and spot lights after the triangles
    distant: int = 0         # distant lights after those
    infinite: int = 0        # 1 where the environment is the last record
    env: np.ndarray = field(default_factory=lambda: NO_MAP)  # its map (render/environment.py)
    envmap: bool = False     # whether it has a map

    @property
    def count(self) -> int:
        return len(self.slots) + self.points + self.distant + self.infinite


def point_power(intensity: np.ndarray, cos_total: np.ndarray, cos_start: np.ndarray
                ) -> np.ndarray:
    """Luminous power of point lights (4 pi I) and spots (pbrt-v4's estimate: 2 pi I (1 -
    (cos_start + cos_total) / 2)), for choosing among lights."""
    lum = intensity @ LUMINANCE
    return np.where(cos_total <= -1.0, 4 * np.pi * lum,
                    2 * np.pi * lum * (1 - 0.5 * (cos_start + cos_total)))


def build_light_table(scene: Scene, slot_face: np.ndarray, slot_tris: np.ndarray,
                      positions: np.ndarray | None = None, unit: float = 1.0,
                      sphere: tuple = ((0.0, 0.0, 0.0), 1.0)) -> LightTable:
    """Lights from the faces in BVH slot order (``slot_face[s]`` is the scene face of slot s),
    then the point lights at ``positions`` (device units; their intensities x ``unit``^2,
    as the irradiance I / d^2 is in device units), then the distant lights, whose photons
    leave a disk of the bounding ``sphere`` (centre, radius: device units)."""
    ne = len(scene.emitters)
    emit = np.zeros((max(EMITTER_ROWS * ne, EMITTER_ROWS), 4), np.float32)
    radiance = np.array([e.radiance for e in scene.emitters], np.float64).reshape(-1, 3)
    sides = np.array([2.0 if e.twosided else 1.0 for e in scene.emitters]).reshape(-1)
    for i, e in enumerate(scene.emitters):
        emit[EMITTER_ROWS * i, :3] = e.radiance
        emit[EMITTER_ROWS * i, 3] = 1.0 if e.twosided else 0.0
    fe = scene.face_emitter[slot_face]
    cand = np.nonzero(fe >= 0)[0]
    lum = (radiance @ LUMINANCE) * sides if ne else np.zeros(0)
    power = lum[fe[cand]] * triangle_areas(slot_tris[cand]) * np.pi if len(cand) else np.zeros(0)
    keep = power > 0
    slots, power = cand[keep].astype(np.int32), power[keep]
    pl = scene.point_lights
    inten = np.array([p.intensity for p in pl], np.float64).reshape(-1, 3) * unit ** 2
    ct = np.array([p.cos_total for p in pl], np.float64)
    cs = np.array([p.cos_start for p in pl], np.float64)
    ppow = point_power(inten, ct, cs) if pl else np.zeros(0)
    pkeep = np.flatnonzero(ppow > 0)
    dl = scene.distant_lights
    centre, radius = np.asarray(sphere[0], np.float64), float(sphere[1])
    dpow = np.array([np.dot(d.irradiance, LUMINANCE) * np.pi * radius ** 2 for d in dl])
    dkeep = np.flatnonzero(dpow > 0)
    envmap, env = environment(scene.infinite_lights)
    env_buf = NO_MAP
    if envmap is not None:
        env_buf, integral = pack_environment(envmap, env)
        epow = integral * np.pi * radius ** 2
    else:
        epow = float(np.dot(env, LUMINANCE)) * 4 * np.pi ** 2 * radius ** 2
    ekeep = [epow] if epow > 0 else []
    total = float(power.sum() + ppow[pkeep].sum() + dpow[dkeep].sum() + sum(ekeep))
    if total > 0:
        # area pdf per unit luminance; past float32 (lights 1e-20 of the scene's size, below
        # what its positions resolve) it is held at FLT_MAX, where such a light adds ~nothing
        emit[1::EMITTER_ROWS, 0][:ne] = np.minimum(lum * np.pi / total,
                                                    np.finfo(np.float32).max)
        cdf = np.concatenate([[0.0], np.cumsum(np.concatenate(
            [power, ppow[pkeep], dpow[dkeep], ekeep])) / total])
        cdf[-1] = 1.0
    else:
        cdf = np.zeros(1)
    records = light_records(slot_tris[slots], emit, fe[slots])
    if len(pkeep):
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        points = np.zeros((len(pkeep), LIGHT_ROWS, 4), np.float32)
        for row, i in enumerate(pkeep):
            p = pl[i]
            points[row, 0] = (*pos[i], ppow[i] / total)  # position, selection probability
            points[row, 1] = (*p.direction, 1.0)
            points[row, 2] = (ct[i], cs[i], FALLOFFS.index(p.falloff), 0.0)
            points[row, 3, 3] = LIGHT_KIND_POINT
            points[row, 4, :3] = inten[i]
        records = np.concatenate([records, points.reshape(-1, 4)])
        power = np.concatenate([power, ppow[pkeep]])
    if len(dkeep):
        dist = np.zeros((len(dkeep), LIGHT_ROWS, 4), np.float32)
        for row, i in enumerate(dkeep):
            d = dl[i]
            dist[row, 0] = (*centre, dpow[i] / total)      # sphere centre, selection probability
            dist[row, 1] = (*(-np.asarray(d.direction)), 1.0)   # towards the light
            dist[row, 2, 0] = radius
            dist[row, 3, 3] = LIGHT_KIND_DISTANT
            dist[row, 4, :3] = d.irradiance
        records = np.concatenate([records, dist.reshape(-1, 4)])
        power = np.concatenate([power, dpow[dkeep]])
    if ekeep:
        rec = np.zeros((LIGHT_ROWS, 4), np.float32)
        rec[0] = (*centre, epow / total)
        rec[1, 3] = 1.0
        rec[2, 0] = radius
        rec[3, 3] = LIGHT_KIND_INFINITE
        rec[4, :3] = env
        records = np.concatenate([records, rec])
        power = np.concatenate([power, ekeep])
    return LightTable(emit, slots, records, cdf.astype(np.float32), power, total,
                      len(pkeep), len(dkeep), len(ekeep), env_buf,
                      bool(ekeep) and envmap is not None)


def light_records(tris: np.ndarray, emit: np.ndarray, emitter: np.ndarray) -> np.ndarray:
    """Per light triangle, LIGHT_ROWS float4 (cl/render/lights.h): (v0, pdf_area), (v1 - v0, twosided),
    (v2 - v0, 0), (unit normal, 0), (L, 0). A light sample then reads one record instead of
    nine scattered vertex coordinates and the emitter's rows. The edges are the float32
    differences the device would form; the normal is taken in float64, so a sliver with
    positive power still gets a unit normal."""
    t = np.asarray(tris, np.float32).reshape(-1, 3, 3)
    rec = np.zeros((len(t), LIGHT_ROWS, 4), np.float32)
    rec[:, 0, :3] = t[:, 0]
    rec[:, 1, :3] = t[:, 1] - t[:, 0]
    rec[:, 2, :3] = t[:, 2] - t[:, 0]
    cr = np.cross(rec[:, 1, :3].astype(np.float64), rec[:, 2, :3].astype(np.float64))
    rec[:, 3, :3] = cr / np.maximum(np.linalg.norm(cr, axis=1, keepdims=True), 1e-300)
    rec[:, 0, 3] = emit[EMITTER_ROWS * emitter + 1, 0]
    rec[:, 1, 3] = emit[EMITTER_ROWS * emitter, 3]
    rec[:, 4, :3] = emit[2 * emitter, :3]
    return rec.reshape(-1, 4)
