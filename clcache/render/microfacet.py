"""Host-side microfacet integrals for the tables a BSDF record carries (render/materials.py):
the rough coating of Mitsuba 3's ``roughplastic`` lets a fraction t(cos theta) of the light
through it, which the kernels read from a table of ``ROUGH_TABLE`` values on cos theta in
[0, 1] (linear interpolation, as Mitsuba's 64-entry table), plus the diffuse light's mean
internal reflectance. Both are expectations over the normals visible from a direction,
computed here by midpoint quadrature over the (D cos) normal distribution, which follows the
lobe however narrow it is.

Mitsuba's conventions: eta = interior / exterior index, separable Smith masking G1 (GGX exact,
Beckmann by the rational fit pbrt and Mitsuba share).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..core.layouts import MAT_TABLE_ROWS

#: entries of a roughplastic's transmittance table (cos theta = i / (ROUGH_TABLE - 1))
ROUGH_TABLE = 4 * MAT_TABLE_ROWS
_QUAD = 192  # quadrature points along each of the two axes of the normals' distribution


def fresnel_dielectric(cos_i: np.ndarray, eta: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance for light arriving at cos_i > 0 from the side of
    index 1 onto index eta (eta < 1: from the denser side; 1 at total internal reflection)."""
    c = np.clip(cos_i, 0.0, 1.0)
    s2 = (1.0 - c * c) / (eta * eta)
    ct = np.sqrt(np.clip(1.0 - s2, 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):  # c = ct = 0: grazing, F = 1
        rs = (c - eta * ct) / (c + eta * ct)
        rp = (eta * c - ct) / (eta * c + ct)
    return np.where((s2 >= 1.0) | (c == 0), 1.0, 0.5 * (rs * rs + rp * rp))


def smith_g1(v: np.ndarray, m: np.ndarray, alpha: float, beckmann: bool) -> np.ndarray:
    """Smith's masking of unit directions v (..., 3) over normals m, 0 where v sees m's back."""
    z2 = v[..., 2] ** 2
    t2 = alpha * alpha * (v[..., 0] ** 2 + v[..., 1] ** 2) / np.maximum(z2, 1e-300)
    if beckmann:
        a = 1.0 / np.sqrt(np.maximum(t2, 1e-300))
        g = np.where(a >= 1.6, 1.0, (3.535 * a + 2.181 * a * a) / (1 + 2.276 * a + 2.577 * a * a))
    else:
        g = 2.0 / (1.0 + np.sqrt(1.0 + t2))
    return np.where((v * m).sum(-1) * v[..., 2] > 0, g, 0.0)


def _normals(alpha: float, beckmann: bool) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature normals (N, 3) and weights of the density D(m) cos theta_m, midpoints in
    v with u = 1 - (1 - v)^4 of the inverse CDF: the tail that grazing directions see (large
    theta_m) gets points too (uniform u lost 2 % of the visible normals at cos 0.05)."""
    v = (np.arange(_QUAD) + 0.5) / _QUAD
    u1 = 1.0 - (1.0 - v) ** 4
    du = 4.0 * (1.0 - v) ** 3 / _QUAD
    u2 = (np.arange(_QUAD) + 0.5) / _QUAD
    u1, u2 = np.meshgrid(u1, u2, indexing="ij")
    w = np.broadcast_to(du[:, None] / _QUAD, u1.shape).reshape(-1)
    t2 = -alpha * alpha * np.log1p(-u1) if beckmann else alpha * alpha * u1 / (1.0 - u1)
    cos_t = 1.0 / np.sqrt(1.0 + t2)
    sin_t = np.sqrt(t2) * cos_t
    phi = 2 * np.pi * u2
    m = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=-1).reshape(-1, 3)
    return m, w


def _visible(wi: np.ndarray, m: np.ndarray, w: np.ndarray, alpha: float,
             beckmann: bool) -> np.ndarray:
    """Weights of the normals m as seen from wi (the visible normals' density over D cos):
    G1(wi, m) max(0, wi.m) / (cos_i cos_m)."""
    c = m @ wi
    return w * smith_g1(wi[None, :], m, alpha, beckmann) * np.maximum(c, 0) / (wi[2] * m[:, 2])


@lru_cache(maxsize=64)
def coating_tables(alpha: float, eta: float, beckmann: bool) -> tuple[np.ndarray, float]:
    """(t, r): the rough interface's transmittance t(cos theta) at cos theta = i / 63 (at least
    1e-6), the fraction of light from outside that refracts in unmasked, and r, the mean
    internal reflectance of the light the diffuse base sends up, 2 mean(R(mu) mu) over the
    same points with R the interface's reflectance from inside (as Mitsuba 3's roughplastic
    defines them)."""
    m, w = _normals(alpha, beckmann)
    mu = np.maximum(np.linspace(0.0, 1.0, ROUGH_TABLE), 1e-6)
    t, r_in = np.empty(ROUGH_TABLE), np.empty(ROUGH_TABLE)
    for i, c in enumerate(mu):
        wi = np.array([np.sqrt(1 - c * c), 0.0, c])
        vw = _visible(wi, m, w, alpha, beckmann)
        cm = m @ wi
        # refraction into the coating (index eta): the refracted direction and its masking
        f_out = fresnel_dielectric(cm, eta)
        s2 = (1 - cm * cm) / (eta * eta)
        ct = np.sqrt(np.clip(1 - s2, 0, None))
        wt = -wi[None, :] / eta + (cm / eta - ct)[:, None] * m
        t[i] = (vw * (1 - f_out) * smith_g1(wt, m, alpha, beckmann)).sum()
        # reflection from inside (relative index 1 / eta), total internal reflection included
        f_in = fresnel_dielectric(cm, 1.0 / eta)
        wr = 2 * cm[:, None] * m - wi[None, :]
        r_in[i] = (vw * f_in * smith_g1(wr, m, alpha, beckmann)).sum()
    t.flags.writeable = False
    return t, float(2.0 * np.mean(r_in * mu))


def fresnel_diffuse_reflectance(eta: float) -> float:
    """The hemispherical mean of the Fresnel reflectance, 2 int F(mu) mu dmu, for light
    arriving on an interface of relative index eta (< 1: from the denser side): numerical,
    where Mitsuba uses fits that agree within 0.1 % for the indices of plastics."""
    mu = (np.arange(4096) + 0.5) / 4096
    return float(2.0 * np.mean(fresnel_dielectric(mu, eta) * mu))
