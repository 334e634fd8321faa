"""pbrt's scene-file syntax: the tokenizer (with file:line on every token) and the typed
parameter lists of a directive (``ParamSet``, with pbrt's named spectra as RGB). Used by the
pbrt loader (clcache/scene/pbrt.py), which turns directives into a Scene.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .errors import SceneError

# ---------------------------------------------------------------------------------------------
# Tokens

_TOKEN = re.compile(r'''
    (?P<ws>[ \t\r\f\v]+)
  | (?P<nl>\n)
  | (?P<comment>\#[^\n]*)
  | (?P<str>"(?:[^"\\\n]|\\.)*")
  | (?P<badstr>"[^\n]*)
  | (?P<lbr>\[)
  | (?P<rbr>\])
  | (?P<word>[^\s"\[\]\#]+)
''', re.X)

_ESCAPES = {"n": "\n", "t": "\t", "\\": "\\", '"': '"', "'": "'", "b": "\b", "f": "\f",
            "r": "\r"}


@dataclass
class Token:
    kind: str      # "str", "num", "id", "[", "]"
    value: object  # str for str/id, float for num
    file: str
    line: int

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}"


def _unescape(s: str) -> str:
    if "\\" not in s:
        return s
    return re.sub(r"\\(.)", lambda m: _ESCAPES.get(m.group(1), m.group(1)), s)


def tokenize(text: str, file: str) -> list[Token]:
    """Tokens of a pbrt file, each with its line (1-based). Raises SceneError on an unterminated
    string."""
    out: list[Token] = []
    line = 1
    for m in _TOKEN.finditer(text):
        kind = m.lastgroup
        if kind == "nl":
            line += 1
        elif kind in ("ws", "comment"):
            pass
        elif kind == "str":
            out.append(Token("str", _unescape(m.group()[1:-1]), file, line))
        elif kind == "badstr":
            raise SceneError(f"{file}:{line}: unterminated string (a '\"' without its pair)")
        elif kind == "lbr":
            out.append(Token("[", "[", file, line))
        elif kind == "rbr":
            out.append(Token("]", "]", file, line))
        else:
            w = m.group()
            try:
                v = float(w)
            except ValueError:
                out.append(Token("id", w, file, line))
                continue
            if not math.isfinite(v):  # "nan", "inf", 1e999: never a meaningful parameter (a
                # word that parses as a number is safe to quote)
                raise SceneError(f"{file}:{line}: {w!r} is not a finite number")
            out.append(Token("num", v, file, line))
    return out


# ---------------------------------------------------------------------------------------------
# Parameter lists

@dataclass
class Param:
    type: str
    name: str
    values: list
    where: str
    used: bool = False


TYPE_ALIASES = {"point": "point3", "vector": "vector3", "normal": "normal3", "color": "rgb",
                 "bool": "bool", "integer": "integer", "float": "float", "string": "string",
                 "texture": "texture", "spectrum": "spectrum", "blackbody": "blackbody",
                 "rgb": "rgb", "point2": "point2", "vector2": "vector2", "point3": "point3",
                 "vector3": "vector3", "normal3": "normal3", "xyz": "xyz"}

V4_PARAM_TYPES = {"point3", "normal3", "vector3", "point2", "vector2"}

# RGB approximations of pbrt's named metal spectra (sRGB primaries).
METALS = {
    "Cu": ((0.200438, 0.924033, 1.10221), (3.91295, 2.45285, 2.14219)),
    "Au": ((0.143119, 0.374957, 1.44248), (3.98316, 2.38572, 1.60322)),
    "Ag": ((0.155265, 0.116723, 0.138342), (4.82835, 3.12225, 2.14696)),
    "Al": ((1.65746, 0.880369, 0.521229), (9.22387, 6.26952, 4.837)),
}
NAMED_GLASS = {"glass-BK7": 1.5168, "glass-BAF10": 1.67, "glass-FK51A": 1.4866,
                "glass-LASF9": 1.85, "glass-F5": 1.6034, "glass-F10": 1.6137,
                "glass-F11": 1.621}


class ParamSet:
    """The parameters of one directive; every lookup marks the parameter used, so that what is
    left can be reported as unsupported. ``loader`` (the pbrt loader) resolves texture
    parameters and named spectra and collects warnings."""

    def __init__(self, params: list[Param], loader, owner: str):
        self.params = {p.name: p for p in params}
        self.loader = loader
        self.owner = owner   # e.g. 'Material "matte"', for messages

    def find(self, name: str) -> Param | None:
        p = self.params.get(name)
        if p is not None:
            p.used = True
        return p

    def has(self, name: str) -> bool:
        return name in self.params

    def mark(self, *names: str) -> None:
        for n in names:
            if n in self.params:
                self.params[n].used = True

    def _err(self, p: Param, what: str):
        raise SceneError(f"{p.where}: {self.owner}: parameter \"{p.type} {p.name}\" {what}")

    def _nums(self, p: Param) -> list[float]:
        if not all(isinstance(v, float) for v in p.values):
            self._err(p, "expects numbers")
        return p.values

    def float(self, name: str, default):
        p = self.find(name)
        if p is None:
            return default
        if p.type == "texture":
            return self.loader.float_texture_value(p, self, default)
        if p.type not in ("float", "integer", "spectrum", "rgb"):
            self._err(p, "expects a float")
        v = self._nums(p)
        if not v:
            self._err(p, "has no value")
        if p.type in ("spectrum", "rgb") and len(v) != 1:
            return float(np.mean(v if p.type == "rgb" else v[1::2]))
        return float(v[0])

    def int(self, name: str, default):
        p = self.find(name)
        if p is None:
            return default
        v = self._nums(p)
        if len(v) != 1:
            self._err(p, "expects one integer")
        return int(v[0])

    def floats(self, name: str):
        p = self.find(name)
        if p is None:
            return None
        return np.asarray(self._nums(p), np.float64)

    def ints(self, name: str):
        p = self.find(name)
        if p is None:
            return None
        v = np.asarray(self._nums(p), np.float64)
        if len(v) and not np.all(v == np.round(v)):
            self._err(p, "expects integers")
        return v.astype(np.int64)

    def bool(self, name: str, default: bool) -> bool:
        p = self.find(name)
        if p is None:
            return default
        if len(p.values) != 1:
            self._err(p, "expects one bool")
        v = p.values[0]
        if isinstance(v, str) and v.lower() in ("true", "false"):
            return v.lower() == "true"
        if isinstance(v, float):
            return v != 0
        self._err(p, f"expects true or false, got {v!r}")

    def string(self, name: str, default):
        p = self.find(name)
        if p is None:
            return default
        if len(p.values) != 1 or not isinstance(p.values[0], str):
            self._err(p, "expects one string")
        return p.values[0]

    def rgb(self, name: str, default, allow_texture=True):
        """An RGB tuple or (``texture`` parameters, when allowed) a Texture/RGB value."""
        p = self.find(name)
        if p is None:
            return default
        if p.type == "texture":
            if not allow_texture:
                self._err(p, "cannot be a texture here")
            return self.loader.spectrum_texture_value(p, self)
        if p.type in ("rgb", "xyz"):
            v = self._nums(p)
            if len(v) != 3:
                self._err(p, "expects 3 values")
            if p.type == "xyz":
                v = list(_xyz_to_rgb(v))
            return tuple(float(x) for x in v)
        if p.type in ("float", "integer"):
            v = self._nums(p)
            if len(v) != 1:
                self._err(p, "expects one value")
            return (float(v[0]),) * 3
        if p.type == "spectrum":
            if p.values and isinstance(p.values[0], str):
                return self.loader.named_spectrum(p, self, default)
            v = self._nums(p)
            if len(v) == 1:
                return (float(v[0]),) * 3
            if len(v) % 2:
                self._err(p, "expects (wavelength, value) pairs")
            mean = float(np.mean(v[1::2]))
            self.loader.warn(("spectrum-samples", self.owner, name), p.where,
                             f"{self.owner}: sampled spectrum \"{name}\" approximated by its "
                             f"mean value {mean:g} (grey)")
            return (mean,) * 3
        if p.type == "blackbody":
            self.loader.warn(("blackbody", self.owner, name), p.where,
                             f"{self.owner}: blackbody \"{name}\" is not supported; using "
                             f"{default}")
            return default
        self._err(p, "expects a colour")

    def unused(self) -> list[Param]:
        return [p for p in self.params.values() if not p.used]


def _xyz_to_rgb(xyz):
    m = np.array([[3.240479, -1.537150, -0.498535], [-0.969256, 1.875991, 0.041556],
                  [0.055648, -0.204043, 1.057311]])
    return m @ np.asarray(xyz, np.float64)
