"""cl/render/bsdf.h on the device (kernels in cl/render/bsdf_test.cl) against numpy: sampling matches the pdf
(chi-square, as Mitsuba 3's test suite does), the pdf's normalisation, sample weights against
bsdf_eval, energy, reciprocity, Fresnel, delta-lobe directions, and the material layout."""
import re
from pathlib import Path

import numpy as np
import pyopencl as cl
import pytest
from scipy import stats

from clcache.core.layouts import (MAT_FLAG_BECKMANN as FLAG_BECKMANN,
                                  MAT_FLAG_SMOOTH as FLAG_SMOOTH,
                                  MAT_FLAG_TWOSIDED as FLAG_TWOSIDED, MAT_STRIDE)
from clcache.render.materials import KIND_IDS, material_defines, material_record, pack_materials
from clcache.scene.model import Camera, Material, Scene, Texture

CL = Path(__file__).resolve().parents[1] / "cl"
ALL = {**{f"MAT_{k.upper()}": 1 for k in KIND_IDS}, "MAT_ROUGH_DIELECTRIC": 1, "TEX_IMAGE": 1,
       "TEX_CHECKER": 1}
REFLECTION, TRANSMISSION, DIFFUSE, GLOSSY, SPECULAR, STRAIGHT = 1, 2, 4, 8, 16, 32
RADIANCE, IMPORTANCE = 0, 1
AL_ETA, AL_K = (1.65746, 0.880369, 0.521229), (9.22387, 6.26952, 4.837)
PERFECT = dict(eta=(0.0, 0.0, 0.0), k=(1e4, 1e4, 1e4))  # F = 1: the furnace conductor


def scene_of(materials, uv=False):
    """One triangle per material."""
    n = len(materials)
    v = np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), (n, 1))
    return Scene("t", v, np.arange(3 * n).reshape(n, 3), np.arange(n, dtype=np.int32),
                 np.full(n, -1, np.int32), list(materials), [], Camera(np.eye(4), 40.0),
                 uv=np.zeros((3 * n, 2)) if uv else None)


class Bsdf:
    """The test kernels over a list of materials (constant-valued: no texture buffers)."""

    def __init__(self, device, materials, defines=ALL, records=None, texels=None):
        self.d = device
        self.defines = defines
        self.mats = device.to_device(pack_materials(scene_of(materials))
                                     if records is None else records)
        self.recs = device.to_device(np.zeros((4, 4), np.float32) if texels is None
                                     else texels[0])
        self.texels = device.to_device(np.zeros((4, 4), np.uint8) if texels is None
                                       else texels[1])

    def _k(self, name):
        return self.d.kernel("render/bsdf_test.cl", name, self.defines)

    def _run(self, name, n, *args, outs=1):
        bufs = [self.d.empty(16 * n) for _ in range(outs)]
        self.d.run(self._k(name), n, np.int32(n), *args, *bufs)
        res = []
        for b in bufs:
            a = np.empty((n, 4), np.float32)
            cl.enqueue_copy(self.d.queue, a, b)
            res.append(a)
        return res

    @staticmethod
    def _v4(a):
        a = np.asarray(a, np.float32).reshape(-1, 3)
        return np.concatenate([a, np.zeros((len(a), 1), np.float32)], axis=1)

    def _common(self, ids, n, uv):
        ids = np.broadcast_to(np.asarray(ids, np.int32), (n,)).copy()
        uv = np.zeros((n, 2), np.float32) if uv is None else \
            np.broadcast_to(np.asarray(uv, np.float32), (n, 2)).copy()
        return (self.mats, self.recs, self.texels, self.d.to_device(ids), self.d.to_device(uv))

    def sample(self, ids, wo, u, mode=RADIANCE, uv=None):
        wo, u = self._v4(wo), self._v4(u)
        n = len(u)
        wo = np.broadcast_to(wo, (n, 4)).copy()
        a, w, f = self._run("sample_bsdf", n, *self._common(ids, n, uv), self.d.to_device(wo),
                            self.d.to_device(u), np.int32(mode), outs=3)
        return dict(wi=a[:, :3].astype(np.float64), pdf=a[:, 3].astype(np.float64),
                    w=w[:, :3].astype(np.float64), flags=w[:, 3].astype(np.int64),
                    f=f[:, :3].astype(np.float64), pdf_eval=f[:, 3].astype(np.float64))

    def eval(self, ids, wo, wi, uv=None):
        wo, wi = self._v4(wo), self._v4(wi)
        n = max(len(wo), len(wi))
        wo = np.broadcast_to(wo, (n, 4)).copy()
        wi = np.broadcast_to(wi, (n, 4)).copy()
        (o,) = self._run("eval_bsdf", n, *self._common(ids, n, uv), self.d.to_device(wo),
                         self.d.to_device(wi))
        return o[:, :3].astype(np.float64), o[:, 3].astype(np.float64)

    def load(self, ids, uv=None):
        n = len(np.atleast_1d(ids)) if uv is None else len(uv)
        bufs = self._common(ids, n, uv)
        out = self.d.empty(64 * n)
        self.d.run(self._k("load_material"), n, np.int32(n), *bufs, out)
        a = np.empty((n, 4, 4), np.float32)
        cl.enqueue_copy(self.d.queue, a, out)
        return a

    def fresnel(self, cos, eta, k=None):
        n = len(cos)
        conductor = k is not None
        eta = np.broadcast_to(np.asarray(eta, np.float32).reshape(-1, 3 if conductor else 1),
                              (n, 3 if conductor else 1))
        a = np.zeros((n, 4), np.float32)
        a[:, 0] = cos
        a[:, 1:1 + eta.shape[1]] = eta
        kk = np.zeros((n, 4), np.float32)
        if conductor:
            kk[:, :3] = k
        (o,) = self._run("fresnel", n, np.int32(conductor), self.d.to_device(a),
                         self.d.to_device(kk))
        return o


def sph(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                     np.cos(theta)], axis=-1)


def uniforms(n, seed):
    return np.random.default_rng(seed).random((n, 3), dtype=np.float32)


# ---- materials under test -----------------------------------------------------------------

def conductor(au, av=None, dist="ggx", **kw):
    p = dict(eta=AL_ETA, k=AL_K, uroughness=au, vroughness=au if av is None else av,
             distribution=dist, reflectance=(1.0, 1.0, 1.0))
    p.update(kw)
    return Material("c", "conductor", params=p)


def substrate(au, av=None, kd=(0.5, 0.4, 0.3), ks=(0.04, 0.04, 0.04), dist="ggx"):
    return Material("s", "substrate", params=dict(Kd=kd, Ks=ks, uroughness=au,
                                                  vroughness=au if av is None else av,
                                                  distribution=dist))


GLOSSY_CASES = {
    "diffuse": Material("d", "diffuse", (0.6, 0.5, 0.4),
                        params=dict(reflectance=(0.6, 0.5, 0.4))),
    "ggx-0.3": conductor(0.3),
    "ggx-0.12": conductor(0.12),
    "ggx-aniso": conductor(0.1, 0.4),
    "beckmann-0.3": conductor(0.3, dist="beckmann"),
    "beckmann-aniso": conductor(0.4, 0.15, dist="beckmann"),
    "substrate-0.15": substrate(0.15),
    "substrate-aniso": substrate(0.1, 0.35),
    "substrate-beckmann": substrate(0.25, dist="beckmann"),
    "uber": Material("u", "uber", params=dict(Kd=(0.9, 0.8, 0.7), opacity=(0.6, 0.5, 0.4))),
    "uber-full": Material("u", "uber", params=dict(Kd=(0.5, 0.4, 0.3), Ks=(0.3, 0.3, 0.2),
                                                   Kr=(0.2, 0.2, 0.2), opacity=(0.8, 0.7, 0.9),
                                                   uroughness=0.2, eta=1.5)),
    "plastic": Material("p", "plastic", params=dict(Kd=(0.5, 0.4, 0.3), Ks=(0.3, 0.3, 0.3),
                                                    uroughness=0.2)),
    "plastic-ks-only": Material("p", "plastic", params=dict(Kd=(0, 0, 0), Ks=(0.5, 0.5, 0.5),
                                                            uroughness=0.3)),
    "roughplastic-ggx": Material("r", "roughplastic", params=dict(
        Kd=(0.6, 0.5, 0.4), Ks=(1.0, 1.0, 1.0), eta=1.49, alpha=0.2, distribution="ggx")),
    "roughplastic-beckmann": Material("r", "roughplastic", params=dict(
        Kd=(0.3, 0.5, 0.7), Ks=(0.8, 0.8, 0.8), eta=1.6, alpha=0.35, distribution="beckmann",
        nonlinear=True)),
    "smoothplastic": Material("r", "roughplastic", params=dict(
        Kd=(0.6, 0.5, 0.4), Ks=(1.0, 1.0, 1.0), eta=1.49, alpha=0.0)),
    "roughglass-ggx": Material("g", "dielectric", params=dict(eta=1.5, roughness=0.3,
                                                              distribution="ggx")),
    "roughglass-beckmann": Material("g", "dielectric", params=dict(
        eta=1.33, roughness=0.15, distribution="beckmann")),
}
NAMES = list(GLOSSY_CASES)
WO = {"normal": (0.02, 0.3), "45": (np.radians(45), 1.0), "75": (np.radians(75), -2.0),
      "below": (np.radians(140), 2.5)}


@pytest.fixture(scope="module")
def glossy(device):
    return Bsdf(device, list(GLOSSY_CASES.values()))


# ---- numerical integration over the sphere on a (theta, phi) grid -------------------------
# Bins uniform in theta (not cos theta): a narrow lobe about the pole spans several of them.

NT, NP, SUB = 24, 48, 8


def grid_dirs(sub=SUB):
    """Sub-sample midpoints of each (theta, phi) bin: directions (NT, NP, sub*sub, 3) and their
    solid-angle weights sin(theta) dtheta dphi."""
    t = (np.arange(NT * sub) + 0.5) / (NT * sub) * np.pi
    p = (np.arange(NP * sub) + 0.5) / (NP * sub) * 2 * np.pi - np.pi
    tt, pp = np.meshgrid(t, p, indexing="ij")
    d = sph(tt, pp)
    w = np.sin(tt) * (np.pi / (NT * sub)) * (2 * np.pi / (NP * sub))

    def bins(a):
        return a.reshape(NT, sub, NP, sub, -1).transpose(0, 2, 1, 3, 4).reshape(
            NT, NP, sub * sub, -1)
    return bins(d), bins(w[..., None])[..., 0]


def integrate(bsdf, mid, wo, sub=SUB):
    """Per-bin integrals of the pdf, and the integral of f |cos| (rgb), over the sphere."""
    d, w = grid_dirs(sub)
    f, pdf = bsdf.eval(mid, wo, d.reshape(-1, 3))
    w = w.reshape(-1)
    cos = np.abs(d.reshape(-1, 3)[:, 2])
    pdf_bins = (pdf * w).reshape(NT, NP, -1).sum(axis=2)
    alb = (f * (cos * w)[:, None]).sum(axis=0)
    return pdf_bins, alb


def histogram(wi):
    th = np.arccos(np.clip(wi[:, 2], -1, 1))
    ph = np.arctan2(wi[:, 1], wi[:, 0])
    obs, _, _ = np.histogram2d(th, ph, bins=[NT, NP], range=[[0, np.pi], [-np.pi, np.pi]])
    return obs


def chi2_pvalue(observed, expected, min_expected=5.0):
    """Pearson's test with the low-expectation cells pooled into one (Mitsuba 3's chi2)."""
    obs, exp = observed.ravel().astype(np.float64), expected.ravel()
    keep = exp >= min_expected
    o = np.append(obs[keep], obs[~keep].sum())
    e = np.append(exp[keep], exp[~keep].sum())
    if e[-1] < min_expected:  # too little pooled mass: fold it into the largest cell
        j = np.argmax(e[:-1])
        o[j] += o[-1]
        e[j] += e[-1]
        o, e = o[:-1], e[:-1]
    stat = ((o - e) ** 2 / e).sum()
    return stats.chi2.sf(stat, len(e) - 1), stat, len(e) - 1


N_CHI2 = 200_000


@pytest.mark.parametrize("wo_name", list(WO))
@pytest.mark.parametrize("name", NAMES)
def test_sampling_matches_pdf(glossy, name, wo_name):
    """Sampled directions binned on (theta, phi) against the pdf of bsdf_eval integrated
    per bin; samples that fail or take a delta lobe form one more cell, whose expectation is
    N (1 - integral of the pdf). Also: the pdf integrates to <= 1."""
    mid = NAMES.index(name)
    wo = sph(*WO[wo_name])
    s = glossy.sample(mid, wo, uniforms(N_CHI2, 7 + mid))
    ok = (s["flags"] & SPECULAR == 0) & (s["flags"] != 0)
    obs = histogram(s["wi"][ok])
    # rough glass's transmission pdf steps from a finite value to 0 at the edge of the cone
    # refraction reaches (GGX's D is finite at the horizon): the bins there need more points
    pdf_bins, _ = integrate(glossy, mid, wo, 32 if name.startswith("roughglass") else SUB)
    total = pdf_bins.sum()
    assert total <= 1.0 + 2e-3, total
    if name == "diffuse":
        assert abs(total - 1) < 2e-3, total
    if wo_name == "normal" and name in ("substrate-0.15", "ggx-0.12"):
        assert total > 0.98, total        # little lost below the horizon (GGX's long tail)
    exp = np.append(N_CHI2 * pdf_bins.ravel(), N_CHI2 * max(0.0, 1.0 - total))
    obs = np.append(obs.ravel(), (~ok).sum())
    p, stat, dof = chi2_pvalue(obs, exp)
    assert p > 1e-4, (p, stat, dof)


@pytest.mark.parametrize("name", NAMES)
def test_weight_is_f_cos_over_pdf(glossy, name):
    """The weight of each sample equals f |cos| / pdf from bsdf_eval, and bsdf_sample's pdf is
    bsdf_eval's, for several wo (both sides)."""
    mid = NAMES.index(name)
    rng = np.random.default_rng(3)
    n = 20000
    wo = sph(np.arccos(rng.uniform(-0.98, 0.98, n)), rng.uniform(0, 2 * np.pi, n))
    s = glossy.sample(mid, wo, uniforms(n, 11))
    ok = (s["flags"] & SPECULAR == 0) & (s["flags"] != 0)
    assert ok.mean() > 0.3
    assert np.isfinite(s["w"]).all() and (s["w"] >= 0).all()
    failed = s["flags"] == 0
    assert (s["w"][failed] == 0).all() and (s["pdf"][failed] == 0).all()
    np.testing.assert_allclose(s["pdf"][ok], s["pdf_eval"][ok], rtol=2e-3)
    expect = s["f"][ok] * np.abs(s["wi"][ok, 2:3]) / s["pdf_eval"][ok, None]
    np.testing.assert_allclose(s["w"][ok], expect, rtol=2e-3, atol=1e-6)
    # reflection lobes stay on the side of wo, transmission crosses
    refl = ok & ((s["flags"] & REFLECTION) != 0)
    assert (np.sign(s["wi"][refl, 2]) == np.sign(wo[refl, 2])).all()
    trans = ok & ((s["flags"] & TRANSMISSION) != 0)
    assert (np.sign(s["wi"][trans, 2]) == -np.sign(wo[trans, 2])).all()
    np.testing.assert_allclose(np.linalg.norm(s["wi"][ok], axis=1), 1, atol=1e-5)


@pytest.mark.parametrize("name", ["diffuse", "ggx-0.3", "ggx-aniso", "beckmann-aniso",
                                  "substrate-0.15", "substrate-aniso"])
def test_reciprocity(glossy, name):
    mid = NAMES.index(name)
    rng = np.random.default_rng(5)
    n = 5000
    side = np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
    a = sph(np.arccos(rng.uniform(0.02, 1, n)), rng.uniform(0, 2 * np.pi, n)) * [1, 1, 1]
    b = sph(np.arccos(rng.uniform(0.02, 1, n)), rng.uniform(0, 2 * np.pi, n))
    a[:, 2:] *= side
    b[:, 2:] *= side
    f1, _ = glossy.eval(mid, a, b)
    f2, _ = glossy.eval(mid, b, a)
    assert (f1 >= 0).all() and (f1 > 0).mean() > 0.5   # Beckmann's D underflows far out
    np.testing.assert_allclose(f1, f2, rtol=1e-4, atol=1e-7)
    # opposite sides: a reflection-only BSDF is 0
    f3, p3 = glossy.eval(mid, a, b * [1, 1, -1])
    assert (f3 == 0).all() and (p3 == 0).all()


# ---- numpy references of the microfacet BSDFs (pbrt-v3 formulas, float64) ------------------

def np_lambda(w, ax, ay, beckmann):
    t2 = (ax * w[..., 0]) ** 2 + (ay * w[..., 1]) ** 2
    if beckmann:
        a = np.abs(w[..., 2]) / np.sqrt(t2)
        return np.where(a >= 1.6, 0.0,
                        (1 - 1.259 * a + 0.396 * a * a) / (3.535 * a + 2.181 * a * a))
    return 0.5 * (np.sqrt(1 + t2 / w[..., 2] ** 2) - 1)


def np_d(m, ax, ay, beckmann):
    z2 = m[..., 2] ** 2
    s = (m[..., 0] / ax) ** 2 + (m[..., 1] / ay) ** 2
    if beckmann:
        return np.exp(-s / z2) / (np.pi * ax * ay * z2 * z2)
    return 1 / (np.pi * ax * ay * (s + z2) ** 2)


def np_fresnel_conductor(cos_i, eta, k):
    """Fresnel equations with the complex index n = eta + i k (numpy complex arithmetic)."""
    n = np.asarray(eta, complex) + 1j * np.asarray(k, float)
    c = np.asarray(cos_i, float)[..., None]
    s2 = 1 - c * c
    ct_n = np.sqrt(n * n - s2)                      # n cos theta_t
    rs = (c - ct_n) / (c + ct_n)
    rp = (n * n * c - ct_n) / (n * n * c + ct_n)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


@np.errstate(invalid="ignore", divide="ignore")
def np_fresnel_dielectric(cos_i, eta):
    c = np.asarray(cos_i, float)
    s2t = (1 - c * c) / eta ** 2
    tir = s2t >= 1
    ct = np.sqrt(np.maximum(0, 1 - s2t))
    rs = (c - eta * ct) / (c + eta * ct)
    rp = (eta * c - ct) / (eta * c + ct)
    return np.where(tir, 1.0, 0.5 * (rs * rs + rp * rp)), np.where(tir, 0.0, ct)


def np_conductor_f(wo, wi, ax, ay, beckmann, eta=AL_ETA, k=AL_K):
    h = wo + wi
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    g = 1 / (1 + np_lambda(wo, ax, ay, beckmann) + np_lambda(wi, ax, ay, beckmann))
    fr = np_fresnel_conductor(np.sum(wo * h, -1), eta, k)
    return fr * (np_d(h, ax, ay, beckmann) * g / (4 * wo[..., 2] * wi[..., 2]))[..., None]


def np_substrate_f(wo, wi, ax, ay, kd, ks, beckmann=False):
    kd, ks = np.asarray(kd), np.asarray(ks)
    p5 = lambda x: x ** 5  # noqa: E731
    diff = (28 / (23 * np.pi)) * kd * (1 - ks) * ((1 - p5(1 - 0.5 * wi[..., 2])) *
                                                  (1 - p5(1 - 0.5 * wo[..., 2])))[..., None]
    h = wo + wi
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    c = np.sum(wi * h, -1)
    schlick = ks + p5(1 - c)[..., None] * (1 - ks)
    spec = schlick * (np_d(h, ax, ay, beckmann) /
                      (4 * c * np.maximum(wi[..., 2], wo[..., 2])))[..., None]
    return diff + spec


def np_uber_f(wo, wi, kd, ks, op, a, eta):
    """pbrt-v3 uber's non-delta lobes: op Kd / pi + op Ks F_dielectric(wo.h; 1 -> eta) D G /
    (4 cos cos), GGX, height-correlated G."""
    op = np.asarray(op)
    h = wo + wi
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    fr, _ = np_fresnel_dielectric(np.sum(wo * h, -1), eta)
    g = 1 / (1 + np_lambda(wo, a, a, False) + np_lambda(wi, a, a, False))
    spec = fr * np_d(h, a, a, False) * g / (4 * wo[..., 2] * wi[..., 2])
    return op * np.asarray(kd) / np.pi + op * np.asarray(ks) * spec[..., None]


@pytest.mark.parametrize("name,ref", [
    ("uber-full", lambda o, i: np_uber_f(o, i, (0.5, 0.4, 0.3), (0.3, 0.3, 0.2),
                                          (0.8, 0.7, 0.9), 0.2, 1.5)),
    ("ggx-0.3", lambda o, i: np_conductor_f(o, i, 0.3, 0.3, False)),
    ("ggx-aniso", lambda o, i: np_conductor_f(o, i, 0.1, 0.4, False)),
    ("beckmann-aniso", lambda o, i: np_conductor_f(o, i, 0.4, 0.15, True)),
    ("substrate-0.15", lambda o, i: np_substrate_f(o, i, 0.15, 0.15, (0.5, 0.4, 0.3), 0.04)),
    ("substrate-aniso", lambda o, i: np_substrate_f(o, i, 0.1, 0.35, (0.5, 0.4, 0.3), 0.04)),
    ("substrate-beckmann", lambda o, i: np_substrate_f(o, i, 0.25, 0.25, (0.5, 0.4, 0.3), 0.04,
                                                       True)),
])
def test_eval_matches_numpy_reference(glossy, name, ref):
    rng = np.random.default_rng(9)
    n = 3000
    wo = sph(np.arccos(rng.uniform(0.05, 1, n)), rng.uniform(0, 2 * np.pi, n))
    wi = sph(np.arccos(rng.uniform(0.05, 1, n)), rng.uniform(0, 2 * np.pi, n))
    f, _ = glossy.eval(NAMES.index(name), wo, wi)
    np.testing.assert_allclose(f, ref(wo, wi), rtol=2e-3, atol=1e-6)
    # the back side mirrors the front (pbrt's two-sided shading)
    fb, _ = glossy.eval(NAMES.index(name), wo * [1, 1, -1], wi * [1, 1, -1])
    np.testing.assert_allclose(fb, f, rtol=1e-5, atol=1e-7)


# ---- energy -------------------------------------------------------------------------------

def furnace(bsdf, mid, wo, n=200_000, seed=1, mode=RADIANCE):
    s = bsdf.sample(mid, wo, uniforms(n, seed), mode=mode)
    w = s["w"]
    return w.mean(axis=0), w.std(axis=0) / np.sqrt(n), s


@pytest.fixture(scope="module")
def energy(device):
    mats = [conductor(0.2, **PERFECT), conductor(0.1, 0.5, **PERFECT),
            conductor(0.3, dist="beckmann", **PERFECT), substrate(0.15, kd=(1, 1, 1)),
            substrate(0.3, kd=(1, 1, 1), ks=(0.2, 0.2, 0.2)),
            Material("d", "diffuse", params=dict(reflectance=(0.8, 0.5, 0.2))),
            Material("m", "mirror", params=dict(reflectance=(0.9, 0.7, 0.3))),
            Material("u", "uber", params=dict(Kd=(0.9, 0.5, 0.1), opacity=(0.53, 0.53, 0.53))),
            Material("u2", "uber", params=dict(Kd=(1, 1, 1), opacity=(0.2, 0.5, 0.9))),
            Material("g", "dielectric", params=dict(eta=1.5)),
            conductor(0.0, **PERFECT), conductor(0.0),
            Material("ut", "uber", params=dict(Kd=(0, 0, 0), Ks=(0, 0, 0), Kr=(0.5, 0.5, 0.5),
                                               Kt=(0.9, 0.6, 0.3), opacity=(0.7, 0.7, 0.7),
                                               eta=1.5))]
    return Bsdf(device, mats)


@pytest.mark.parametrize("mid", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("theta", [0.1, 0.8, 1.3])
def test_furnace_glossy(energy, mid, theta):
    """Albedo (mean sample weight) <= 1, and equal to the quadrature of f |cos| from
    bsdf_eval; conductors with F = 1 lose only what masking (and below-horizon samples)
    take, little at low roughness."""
    wo = sph(theta, 0.7)
    mean, se, _ = furnace(energy, mid, wo)
    assert (mean <= 1 + 4 * se + 1e-6).all(), mean
    _, alb = integrate(energy, mid, wo)
    np.testing.assert_allclose(mean, alb, rtol=0.01, atol=5 * se.max())
    if mid in (0, 2) and theta < 1:   # alpha 0.2 / 0.3 (GGX's tail takes more at 0.5)
        assert (mean > 0.85).all(), mean


def test_furnace_delta_and_diffuse(energy):
    wo = sph(0.6, 0.3)
    for mid, expect in [(5, (0.8, 0.5, 0.2)), (6, (0.9, 0.7, 0.3))]:
        _, _, s = furnace(energy, mid, wo, n=1000)
        np.testing.assert_allclose(s["w"], np.broadcast_to(expect, s["w"].shape), rtol=1e-6)
    # uber: opacity Kd + (1 - opacity), in expectation
    for mid, kd, op in [(7, (0.9, 0.5, 0.1), 0.53), (8, (1, 1, 1), np.array([0.2, 0.5, 0.9]))]:
        mean, se, s = furnace(energy, mid, wo)
        np.testing.assert_allclose(mean, op * np.asarray(kd) + (1 - op), atol=5 * se.max() + 1e-6)
        through = s["flags"] == (SPECULAR | TRANSMISSION | STRAIGHT)
        np.testing.assert_allclose(s["wi"][through], np.broadcast_to(-wo, s["wi"][through].shape),
                                   atol=1e-6)
        # lobes are chosen by their mean albedos: the pass-through's 1 - op against op Kd
        w_pass, w_d = np.mean(1 - op), np.mean(op * np.asarray(kd))
        assert abs(through.mean() - w_pass / (w_pass + w_d)) < 0.005
        assert (s["pdf"][through] == 0).all()
    # dielectric: every sample carries weight 1 for importance, 1/eta^2 on refraction into
    # the denser side for radiance (and eta^2 out of it)
    for wo_ in (wo, wo * [1, 1, -1]):
        _, _, s = furnace(energy, 9, wo_, n=20000, mode=IMPORTANCE)
        np.testing.assert_allclose(s["w"], 1.0)
        _, _, s = furnace(energy, 9, wo_, n=20000, mode=RADIANCE)
        t = s["flags"] & TRANSMISSION != 0
        eta = 1.5 if wo_[2] > 0 else 1 / 1.5
        np.testing.assert_allclose(s["w"][t], 1 / eta ** 2, rtol=1e-6)
        np.testing.assert_allclose(s["w"][~t], 1.0)
        fr, _ = np_fresnel_dielectric(abs(wo_[2]), eta)
        assert abs((~t).mean() - fr) < 0.01
    # smooth conductors: weight F (F = 1 for the perfect one)
    _, _, s = furnace(energy, 10, wo, n=100)
    np.testing.assert_allclose(s["w"], 1.0, rtol=1e-5)
    _, _, s = furnace(energy, 11, wo, n=100)
    np.testing.assert_allclose(s["w"], np.broadcast_to(np_fresnel_conductor(wo[2], AL_ETA, AL_K),
                                                       s["w"].shape), rtol=1e-5)
    assert (s["flags"] == SPECULAR | REFLECTION).all() and (s["pdf"] == 0).all()
    np.testing.assert_allclose(s["wi"], np.broadcast_to(wo * [-1, -1, 1], s["wi"].shape),
                               atol=1e-6)


# ---- Fresnel and delta directions ---------------------------------------------------------

def test_fresnel_dielectric_matches_numpy(energy):
    c = np.linspace(0, 1, 201)
    for eta in (1.5, 1 / 1.5, 1.33, 2.4):
        o = energy.fresnel(c, eta)
        fr, ct = np_fresnel_dielectric(c, eta)
        np.testing.assert_allclose(o[:, 0], fr, atol=2e-6)
        np.testing.assert_allclose(o[:, 3], ct, atol=2e-6)


def test_fresnel_conductor_matches_numpy(energy):
    c = np.linspace(0, 1, 201)
    for eta, k in [(AL_ETA, AL_K), ((0.200438, 0.924033, 1.10221), (3.91295, 2.45285, 2.14219)),
                   ((0.0, 0.0, 0.0), (1e4, 1e4, 1e4)), ((1.5, 1.5, 1.5), (0.0, 0.0, 0.0))]:
        o = energy.fresnel(c, eta, k)
        np.testing.assert_allclose(o[:, :3], np_fresnel_conductor(c, eta, k), atol=2e-5)


def test_delta_directions(energy):
    rng = np.random.default_rng(2)
    n = 2000
    th, ph = np.arccos(rng.uniform(0.01, 1, n)), rng.uniform(0, 2 * np.pi, n)
    wo = sph(th, ph)
    # mirror: perfect reflection on either side
    for side in (1, -1):
        w = wo * [1, 1, side]
        s = energy.sample(6, w, uniforms(n, 1))
        np.testing.assert_allclose(s["wi"], w * [-1, -1, 1], atol=1e-6)
        assert (s["flags"] == SPECULAR | REFLECTION).all() and (s["pdf"] == 0).all()
        f, p = energy.eval(6, w, w * [-1, -1, 1])
        assert (f == 0).all() and (p == 0).all()
    # dielectric refraction (u.z near 1: refract unless total internal reflection)
    u = np.full((n, 3), 0.99999, np.float32)
    for side, eta in ((1, 1.5), (-1, 1 / 1.5)):
        w = wo * [1, 1, side]
        s = energy.sample(9, w, u)
        fr, ct = np_fresnel_dielectric(np.abs(w[:, 2]), eta)
        tir = fr >= 0.99999
        t = s["flags"] == SPECULAR | TRANSMISSION
        assert (t == ~tir).all()
        if side < 0:
            assert tir.any() and (~tir).any()   # leaving the glass: past the critical angle
        wi = s["wi"]
        # Snell: sin_t = sin_i / eta, opposite azimuth, the other side
        sin_i = np.linalg.norm(w[:, :2], axis=1)
        np.testing.assert_allclose(np.linalg.norm(wi[t, :2], axis=1), sin_i[t] / eta, atol=2e-6)
        np.testing.assert_allclose(wi[t, :2] * eta, -w[t, :2], atol=2e-6)
        # (near the critical angle cos_t is very sensitive to float32 rounding of wo)
        np.testing.assert_allclose(wi[t, 2], -side * ct[t], atol=3e-5)
        np.testing.assert_allclose(np.linalg.norm(wi, axis=1), 1, atol=2e-6)
        np.testing.assert_allclose(wi[~t], w[~t] * [-1, -1, 1], atol=1e-6)
        assert (s["flags"][~t] == SPECULAR | REFLECTION).all()
    f, p = energy.eval(9, wo, wo * [-1, -1, 1])
    assert (f == 0).all() and (p == 0).all()


def test_uber_refraction(energy):
    """uber's Kt (pbrt-v3 SpecularTransmission(Kt, 1, eta)) and Kr on either side: Snell
    directions with the indices swapped below, weights op Kr F and op Kt (1 - F) (over eta^2
    for radiance) in expectation, total internal reflection black for Kt, and only the
    pass-through flagged straight."""
    op, kr, kt = 0.7, 0.5, np.array([0.9, 0.6, 0.3])
    for theta in (0.3, 0.9, 1.2):
        for side, eta in ((1, 1.5), (-1, 1 / 1.5)):
            wo = sph(theta, 0.4) * [1, 1, side]
            fr, ct = np_fresnel_dielectric(np.cos(theta), eta)
            for mode, scale in ((RADIANCE, 1 / eta ** 2), (IMPORTANCE, 1.0)):
                mean, se, s = furnace(energy, 12, wo, mode=mode)
                expect = op * (kr * fr + kt * (1 - fr) * scale) + (1 - op)
                np.testing.assert_allclose(mean, expect, atol=5 * se.max() + 1e-6)
            fl, wi = s["flags"], s["wi"]
            assert (s["pdf"] == 0).all()
            straight = fl == SPECULAR | TRANSMISSION | STRAIGHT
            refr = fl == SPECULAR | TRANSMISSION
            refl = fl == SPECULAR | REFLECTION
            assert (straight | refr | refl | (fl == 0)).all()
            np.testing.assert_allclose(wi[straight], np.broadcast_to(-wo, wi[straight].shape),
                                       atol=1e-6)
            np.testing.assert_allclose(wi[refl], np.broadcast_to(wo * [-1, -1, 1],
                                                                 wi[refl].shape), atol=1e-6)
            if fr >= 1:                          # past the critical angle, leaving the glass
                assert side < 0 and not refr.any() and (fl == 0).any()
                continue
            assert refr.any()
            w_ = np.broadcast_to([-wo[0] / eta, -wo[1] / eta, -side * ct], wi[refr].shape)
            np.testing.assert_allclose(wi[refr], w_, atol=2e-5)


def test_one_sided_is_black_from_behind(device):
    mats = [Material("d1", "diffuse", params=dict(reflectance=(0.5, 0.5, 0.5)), twosided=False),
            conductor(0.2), Material("g", "dielectric", params=dict(eta=1.5), twosided=False)]
    mats[1].twosided = False
    b = Bsdf(device, mats)
    up, down = sph(0.5, 0.2), sph(np.pi - 0.5, 0.2)
    for mid in (0, 1):
        f, p = b.eval(mid, up, sph(0.3, 2.0))
        assert (f > 0).all() and (p > 0).all()
        f, p = b.eval(mid, down, sph(np.pi - 0.3, 2.0))
        assert (f == 0).all() and (p == 0).all()
        s = b.sample(mid, down, uniforms(100, 1))
        assert (s["w"] == 0).all() and (s["flags"] == 0).all()
    s = b.sample(2, down, uniforms(100, 1))            # a dielectric has two sides anyway
    assert (s["w"] > 0).all()


# ---- layout, loading, defines -------------------------------------------------------------

def test_material_load_and_records(device):
    mats = [Material("d", "diffuse", params=dict(reflectance=(0.1, 0.2, 0.3))),
            Material("g", "dielectric", params=dict(eta=1.33)),
            Material("m", "mirror", params=dict(reflectance=(0.9, 0.9, 0.9))),
            conductor(0.2, 0.3, dist="beckmann"), conductor(0.0),
            substrate(0.15), Material("u", "uber", params=dict(Kd=(1, 1, 1),
                                                                opacity=(0.5, 0.5, 0.5))),
            Material("dc", "diffuse", params=dict(
                reflectance=Texture("constant", value=(0.5, 0.25, 1.0), scale=0.5)))]
    scene = scene_of(mats)
    recs = pack_materials(scene)
    assert recs.shape == (MAT_STRIDE * len(mats), 4) and recs.dtype == np.float32
    b = Bsdf(device, mats, records=recs)
    out = b.load(np.arange(len(mats)))
    kinds = ["diffuse", "dielectric", "mirror", "conductor", "conductor", "substrate", "uber",
             "diffuse"]
    assert list(out[:, 0, 0].astype(int)) == [KIND_IDS[k] for k in kinds]
    np.testing.assert_allclose(out[0, 1, :3], (0.1, 0.2, 0.3), rtol=1e-6)
    assert out[1, 2, 0] == np.float32(1.33)
    assert out[3, 0, 1] == FLAG_TWOSIDED | FLAG_BECKMANN
    np.testing.assert_allclose(out[3, 0, 2:], (0.2, 0.3), rtol=1e-6)
    np.testing.assert_allclose(out[3, 2, :3], AL_ETA, rtol=1e-6)
    np.testing.assert_allclose(out[3, 3, :3], AL_K, rtol=1e-6)
    assert out[4, 0, 1] == FLAG_TWOSIDED | FLAG_SMOOTH
    np.testing.assert_allclose(out[7, 1, :3], (0.25, 0.125, 0.5), rtol=1e-6)  # folded constant
    # predicates: diffuse only is cache-eligible; delta-only kinds
    assert list(out[:, 1, 3].astype(int)) == [1, 0, 0, 0, 0, 0, 0, 1]
    assert list(out[:, 2, 3].astype(int)) == [0, 1, 1, 0, 1, 0, 0, 0]


@pytest.mark.parametrize("mat, what", [
    (Material("neg", "diffuse", params=dict(reflectance=(-0.5, 0.5, 0.5))),
     "reflectance must be finite and >= 0"),
    (Material("big", "diffuse", params=dict(reflectance=(np.inf, 0.5, 0.5))),
     "reflectance must be finite and >= 0"),
    (Material("tex", "diffuse", params=dict(reflectance=Texture("image", filename="x.png",
                                                                scale=-1.0))),
     "reflectance: texture scale must be >= 0"),
    (Material("ks", "substrate", params=dict(Kd=(0.5, 0.5, 0.5), Ks=(0.1, -0.1, 0.1))),
     "Ks must be finite and >= 0"),
    (Material("op", "uber", params=dict(Kd=(0.5, 0.5, 0.5), opacity=(1.5, 1.0, 1.0))),
     "opacity must be <= 1 and >= 0"),
    (Material("cu", "conductor", params=dict(eta=(0.2, -1.0, 1.0))),
     "eta and k must be finite and >= 0"),
])
def test_impossible_material_values_are_errors(mat, what):
    """Negative fractions of light gave negative pixels, an opacity above 1 a negative
    pass-through: each names the material and the parameter."""
    with pytest.raises(ValueError, match=rf"material '{mat.name}' .*{re.escape(what)}"):
        material_record(mat)


def test_defines_compile_only_used_kinds(device):
    mats = [Material("d", "diffuse"), Material("g", "dielectric", params=dict(eta=1.5)),
            conductor(0.1)]
    scene = scene_of(mats)
    scene.face_material = np.array([0, 2, 2], np.int32)  # the dielectric is unused
    d = material_defines(scene)
    assert d == {"MAT_CONDUCTOR": 1, "MAT_DIFFUSE": 1}
    aniso = scene_of([Material("d", "diffuse"), conductor(0.1, 0.4)])
    assert material_defines(aniso)["MAT_ANISOTROPIC"] == 1  # tangent frames along dp/du
    aniso.face_material = np.array([0, 0], np.int32)  # the anisotropic conductor unused
    assert "MAT_ANISOTROPIC" not in material_defines(aniso)
    k = device.kernel("render/bsdf_test.cl", "compiled_code", d)
    buf = device.empty(4)
    device.run(k, 1, buf, local=1)
    bits = np.empty(1, np.int32)
    cl.enqueue_copy(device.queue, bits, buf)
    assert bits[0] == (1 << 0) | (1 << 3)
    # every kind alone compiles (each block guarded by its own define)
    for kind in KIND_IDS:
        device.program("render/bsdf_test.cl", {f"MAT_{kind.upper()}": 1}).sample_bsdf  # noqa: B018
    with pytest.raises(ValueError, match="unsupported material kind"):
        material_defines(scene_of([Material("x", "measured")]))


def test_cos_sin_2pi(device):
    u = np.concatenate([np.linspace(0, 1, 4097), [0.125, 0.375, 0.625, 0.875]]).astype(np.float32)
    out = device.empty(8 * len(u))
    device.run(device.kernel("render/bsdf_test.cl", "cos_sin", ALL), len(u), np.int32(len(u)),
               device.to_device(u), out)
    cs = np.empty((len(u), 2), np.float32)
    cl.enqueue_copy(device.queue, cs, out)
    a = 2 * np.pi * u.astype(np.float64)
    np.testing.assert_allclose(cs[:, 0], np.cos(a), atol=3e-7)
    np.testing.assert_allclose(cs[:, 1], np.sin(a), atol=3e-7)


def test_frames(device):
    rng = np.random.default_rng(8)
    n = 1000
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[:4] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0]]
    tan = np.zeros((n, 4), np.float32)
    tan[n // 2:, :3] = rng.normal(size=(n - n // 2, 3))
    tan[n // 2:, 3] = 1
    tan[-1, :3] = nrm[-1] * 2           # degenerate: falls back to frame_make
    v = rng.normal(size=(n, 3))
    fr, fv = device.empty(48 * n), device.empty(32 * n)
    device.run(device.kernel("render/bsdf_test.cl", "frames", ALL), n, np.int32(n),
               device.to_device(Bsdf._v4(nrm)), device.to_device(tan),
               device.to_device(Bsdf._v4(v)), fr, fv)
    f = np.empty((n, 3, 4), np.float32)
    lv = np.empty((n, 2, 4), np.float32)
    cl.enqueue_copy(device.queue, f, fr)
    cl.enqueue_copy(device.queue, lv, fv)
    m = f[:, :, :3].astype(np.float64)                 # rows s, t, n
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", m, m), np.broadcast_to(np.eye(3),
                               (n, 3, 3)), atol=2e-6)
    np.testing.assert_allclose(np.linalg.det(m), 1, atol=1e-5)   # right-handed
    np.testing.assert_allclose(m[:, 2], nrm, atol=1e-6)
    np.testing.assert_allclose(lv[:, 0, :3], np.einsum("nij,nj->ni", m, v), atol=1e-5)
    np.testing.assert_allclose(lv[:, 1, :3], v, atol=1e-5)
    # s along the tangent's projection onto the plane (alpha_u lies along dp/du)
    t = tan[n // 2:-1, :3].astype(np.float64)
    t -= nrm[n // 2:-1] * np.sum(t * nrm[n // 2:-1], axis=1, keepdims=True)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    np.testing.assert_allclose(m[n // 2:-1, 0], t, atol=1e-5)


def test_anisotropic_highlight_turns_with_dpdu(device):
    """An anisotropic conductor floor under a small light, rendered with its uv axes
    swapped: the highlight's long axis follows dp/du, so the images differ far beyond the
    noise. (Isotropic scenes build their frames without dp/du: this shows the anisotropic
    ones still use it.)"""
    from clcache import Pipeline, RenderSettings
    from clcache.scene.model import Emitter, look_at
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0],              # floor, +z
                  [-0.1, -0.1, 1], [-0.1, 0.1, 1], [0.1, 0.1, 1], [0.1, -0.1, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])                  # light, -z
    uv = np.zeros((8, 2))
    uv[:4] = v[:4, :2]

    def render(uvs, seed):
        sc = Scene("aniso", v, f, np.array([0, 0, 1, 1], np.int32), np.array([-1, -1, 0, 0],
                   np.int32), [conductor(0.05, 0.5), Material("l", "diffuse", (0, 0, 0))],
                   [Emitter((20.0, 20.0, 20.0))],
                   Camera(look_at((0, -1.2, 1.2), (0, 0, 0), (0, 0, 1)), 60.0), uv=uvs)
        r = Pipeline(sc, device)
        assert "MAT_ANISOTROPIC" in r.features
        return r.render(RenderSettings(spp=64, max_depth=1, resolution=(32, 32),
                                       seed=seed)).image()

    a, noise = render(uv, 0), render(uv, 1)
    swapped = render(uv[:, ::-1].copy(), 0)
    d_noise, d_swap = np.abs(a - noise).mean(), np.abs(a - swapped).mean()
    assert a.mean() > 0 and d_swap > 5 * d_noise, (d_swap, d_noise)
