#!/usr/bin/env python3
"""Seeded fuzzer of clcache's bad-input handling (the "Hardening" issue).

    python scripts/fuzz.py [--seed S] [--cases N] [--out DIR] [--timeout S] [--mem-gib G]
                           [--only-targeted | --no-targeted] [--keep]

Every bad input must end in exit status 2 with ONE ``clcache: error: ...`` line on stderr
(warning and progress lines before it are fine), or in exit status 0 with a finite image.
Never a Python traceback, a hang, runaway memory, a raw library message ("list index out of
range", "Singular matrix", "No module named ..."), an echo of a file's content (``Include
"/etc/passwd"`` must not print a line of it), or a message about a scene-file problem that
names no file.

Cases, each one ``clcache`` subprocess (``python -m clcache.cli``) with a timeout and an
address-space limit (``RLIMIT_AS``, set in ``preexec_fn``):

- the targeted command-line cases of ``targeted_cases()`` (huge --max-depth, --voxel,
  --photons, --hash-buckets, --max-paths, --resolution; outputs into a read-only folder,
  under a regular file, with an odd extension or naming a folder; ``compare`` against an
  all-black or negative reference; ``sweep --time-budget inf``; odd scene arguments);
- mutants of the repository's scenes/*/scene.pbrt and scenes/*/scene.xml (``mutate()``), each
  written into a fresh folder with symlinks to the scene folder's models/ and textures/ so
  that relative paths resolve, rendered tiny (8x8, 1 spp, 100 photons).

Each outcome is classified (``classify()``): ``ok-exit0-finite``, ``ok-exit2-one-line`` (and
``ok-exit130``), or failures: ``traceback``, ``internal-error`` (clcache's own "internal
error" line, exit 70), ``bad-exit-code``, ``multiple-error-lines``, ``exit2-no-error-line``,
``output-after-error``, ``nonfinite-pixels`` / ``nonfinite-metric``, ``timeout``,
``memory-kill``, ``runaway-memory`` (peak RSS over 3/4 of the limit), ``crash-signal``,
``echo-file-content``, ``raw-library-message`` (in an error or warning line),
``no-file-name`` (a scene-file problem whose message names no file), ``no-line-number``
(a mutant's error names a file but no line), ``stray-stderr`` / ``stray-stdout`` (output
that is not clcache's, e.g. libpng's), ``overlong-line``, ``stderr-flood``,
``exit0-no-output``. The summary table lists each failure class with its
distinct messages and one minimal repro each (the mutation, the command, the stderr tail);
``DIR/report.json`` (default DIR: out/fuzz) has every case and ``DIR/repro/<case>/`` the
files of each minimal repro.

The mutation engine (``mutate``, ``materialize``, ``check_load``) is also used in-process by
tests/test_fuzz.py, which loads a few hundred "safe" mutants (no /dev/zero, FIFOs or huge
allocations) with ``clcache.scene.load_scene``.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import resource
import shutil
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO / "scenes"

#: Numbers a mutation puts in place of a number of the file.
EXTREME_NUMBERS = ["0", "-0", "-1", "1e-300", "1e300", "3.4e38", "3.5e38", "1e20", "nan", "inf",
                   "-inf", "2147483648", "9223372036854775808", "4294967296", "-2147483649",
                   "5e-324", "1e-45", "1e999", "-1e300", "0.5", "0x10"]

#: A marker put in every file the fuzzer writes besides the scene itself (included files,
#: meshes, textures): no error message may show it.
CANARY = "canary_7f3a9c"
SECRET_TEXT = (f"{CANARY} password=hunter2\nShape \"{CANARY}\" [ 1 2 3 ]\n"
               f"<{CANARY} value=\"1\"/>\n")

#: The wording of Python and library errors: an error line with one of these is a raw message.
RAW_PATTERNS = [
    r"list index out of range", r"index -?\d+ is out of bounds", r"[Ss]ingular matrix",
    r"No module named", r"object has no attribute", r"unsupported operand",
    r"invalid literal for", r"could not convert", r"cannot reshape", r"division by zero",
    r"\[Errno -?\d+\]", r"NoneType", r"not subscriptable", r"is not iterable",
    r"positional argument", r"unexpected keyword", r"referenced before assignment",
    r"maximum recursion depth", r"math domain error", r"std::", r"bad_alloc", r"MemoryError",
    r"multi-byte encodings", r"codec can't", r"is not a text encoding", r"unknown encoding: ",
    r"too many values to unpack", r"not enough values to unpack", r"zero-size array",
    r"array must not contain", r"buffer is smaller", r"cannot convert float",
    r"out of bounds for", r"CL_[A-Z_]{4,}", r"pyopencl", r"clEnqueue|clCreate",
    r"OverflowError", r"int too large", r"Python int too large", r"dtype", r"ndarray",
    r"^clcache(?: \w+)?: error: '[^']*'$", r"^clcache(?: \w+)?: error: \S*$",
    r": '[\w.-]*'$",  # a bare KeyError ("cannot load 'x.ply': 'quux'")
    r"encountered in \w+",  # numpy's RuntimeWarning wording
]
_RAW = [re.compile(p) for p in RAW_PATTERNS]
ERR_LINE = re.compile(r"^clcache(?: [\w-]+)?: error: ")
WARN_LINE = re.compile(r"^clcache(?: [\w-]+)?: warning: ")
#: What libraries print on their own (also inside a clcache progress line).
LIB_OUTPUT = re.compile(r"libpng (?:error|warning)|OpenImageIO exited|pending error message|"
                        r"(?:Runtime|User|Deprecation|Future|Resource|Syntax)Warning: |"
                        r"Assertion `|Fatal Python error|Segmentation fault")


def clip(line: str, n: int = 4000) -> str:
    """At most ``n`` characters of ``line`` (its head and tail): every regex here sees
    clipped text, so that a megabyte-long line costs no quadratic backtracking."""
    return line if len(line) <= n else line[:n - 1000] + " … " + line[-1000:]
FILE_WORD = re.compile(r"[\w./~+-]*\.(?:pbrt|xml|ply|obj|png|jpe?g|tga|exr|hdr|pfm|txt|bmp|tiff?)"
                       r"\b|/etc/passwd|/dev/zero|/dev/urandom|/proc/\S+", re.I)
LINE_NO = re.compile(r"\.(?:pbrt|xml|txt)['\"]?:\d+|passwd:\d+|:\d+:", re.I)


# ---------------------------------------------------------------------------------------------
# Mutants

@dataclass
class Mutant:
    """A scene file to write (``name`` with ``data``) plus the extra files beside it."""
    source: str                  # e.g. "cornell-box/scene.pbrt" (under scenes/)
    name: str                    # file name written, e.g. "scene.pbrt"
    data: bytes
    ops: list = field(default_factory=list)       # one description per mutation
    files: dict = field(default_factory=dict)     # rel path -> ("bytes", b) | ("link", t)
    #                                               | ("dir",) | ("fifo",)
    secrets: list = field(default_factory=list)   # text no message may show
    dangerous: bool = False      # /dev/zero, FIFOs, huge allocations: subprocess only

    @property
    def fmt(self) -> str:
        return "xml" if self.name.endswith(".xml") else "pbrt"

    @property
    def text(self) -> str:
        return self.data.decode("utf-8", "surrogateescape")

    @text.setter
    def text(self, s: str) -> None:
        self.data = s.encode("utf-8", "surrogateescape")

    def describe(self) -> str:
        return f"{self.source}: " + "; ".join(self.ops)


def materialize(m: Mutant, folder: Path) -> Path:
    """Write the mutant into ``folder`` (created), with symlinks to its scene folder's models/
    and textures/; returns the scene file's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    src = SCENES / Path(m.source).parent
    for sub in ("models", "textures"):
        if (src / sub).is_dir() and not (folder / sub).exists():
            os.symlink(src / sub, folder / sub)
    for rel, spec in m.files.items():
        p = folder / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if spec[0] == "bytes":
            p.write_bytes(spec[1])
        elif spec[0] == "link":
            os.symlink(spec[1], p)
        elif spec[0] == "dir":
            p.mkdir(exist_ok=True)
        elif spec[0] == "fifo":
            os.mkfifo(p)
    path = folder / m.name
    path.write_bytes(m.data)
    return path


def _line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def _short(s: str, n: int = 40) -> str:
    s = s if len(s) <= n else s[:n] + f"...({len(s)} chars)"
    return repr(s)


def _isnum(w: str) -> bool:
    try:
        float(w)
        return True
    except ValueError:
        return False


# -- pbrt tokens (lossless: the joined tokens are the text) -----------------------------------

_PBRT_TOK = re.compile(r'(?P<ws>\s+)|(?P<comment>#[^\n]*)|(?P<str>"[^"\n]*"?)|(?P<br>[\[\]])'
                       r'|(?P<word>[^\s"\[\]#]+)')


def pbrt_tokens(text: str) -> list[list]:
    """[kind, text, offset] for every token, whitespace included."""
    return [[m.lastgroup, m.group(), m.start()] for m in _PBRT_TOK.finditer(text)]


def _join(toks) -> str:
    return "".join(t[1] for t in toks)


def _solid(toks):
    return [i for i, t in enumerate(toks) if t[0] not in ("ws", "comment")]


PBRT_DIRECTIVES = ["LookAt", "Transform", "ConcatTransform", "Translate", "Scale", "Rotate",
                   "Identity", "AttributeBegin", "AttributeEnd", "TransformBegin",
                   "TransformEnd", "ObjectBegin", "ObjectEnd", "ObjectInstance", "WorldBegin",
                   "WorldEnd", "Include", "Camera", "Film", "Sampler", "Integrator", "Texture",
                   "Material", "MakeNamedMaterial", "NamedMaterial", "AreaLightSource",
                   "LightSource", "Shape", "ReverseOrientation", "CoordSysTransform"]
PARAM_TYPES = ["float", "integer", "string", "bool", "rgb", "spectrum", "point", "point3",
               "normal", "texture", "blackbody", "point2", "quux", "xyz", "color", ""]


def _insert_line(m: Mutant, rng: random.Random, line: str, where: str = "any") -> int:
    """Insert ``line`` before a random line (``where``: "any", "world": just after
    WorldBegin, or at the end when there is none); returns its line number."""
    lines = m.text.split("\n")
    if where == "world":
        idx = next((i + 1 for i, s in enumerate(lines) if s.strip().startswith("WorldBegin")),
                   len(lines))
    elif where == "end":
        idx = next((i for i in range(len(lines) - 1, -1, -1)
                    if lines[i].strip().startswith(("WorldEnd", "</scene>"))), len(lines))
    else:
        idx = rng.randrange(len(lines) + 1)
    lines.insert(idx, line)
    m.text = "\n".join(lines)
    return idx + 1


def op_number(rng, m):
    """Replace a random number token by an extreme value."""
    toks = pbrt_tokens(m.text)
    nums = [i for i in _solid(toks) if toks[i][0] == "word" and _isnum(toks[i][1])]
    if not nums:
        return None
    i = rng.choice(nums)
    old, new = toks[i][1], rng.choice(EXTREME_NUMBERS)
    toks[i][1] = new
    line = _line_of(m.text, toks[i][2])
    m.text = _join(toks)
    return f"line {line}: number {old!r} -> {new!r}"


def op_param_number(rng, m):
    """Pick a parameter ("type name" [values]) uniformly, replace one or all of its numbers."""
    toks = pbrt_tokens(m.text)
    solid = _solid(toks)
    params = []
    for k, i in enumerate(solid):
        t = toks[i]
        if t[0] == "str" and re.fullmatch(r'"\s*\w+\s+\w+\s*"', t[1]):
            vals = []
            j = k + 1
            if j < len(solid) and toks[solid[j]][1] == "[":
                j += 1
                while j < len(solid) and toks[solid[j]][1] != "]":
                    vals.append(solid[j])
                    j += 1
            elif j < len(solid):
                vals.append(solid[j])
            nums = [v for v in vals if toks[v][0] == "word" and _isnum(toks[v][1])]
            if nums:
                params.append((t[1], nums, t[2]))
    if not params:
        return op_number(rng, m)
    name, nums, off = rng.choice(params)
    new = rng.choice(EXTREME_NUMBERS)
    which = nums if rng.random() < 0.3 else [rng.choice(nums)]
    for v in which:
        toks[v][1] = new
    line = _line_of(m.text, off)
    m.text = _join(toks)
    what = "all values" if len(which) > 1 else "a value"
    return f"line {line}: parameter {name} {what} -> {new!r}"


def op_directive_number(rng, m):
    """Replace a number right after a transform directive (Scale, LookAt, Transform...)."""
    toks = pbrt_tokens(m.text)
    solid = _solid(toks)
    runs = []
    for k, i in enumerate(solid):
        if toks[i][0] == "word" and toks[i][1] in ("LookAt", "Transform", "ConcatTransform",
                                                   "Translate", "Scale", "Rotate"):
            nums = []
            for j in solid[k + 1:]:
                if toks[j][1] in "[]":
                    continue
                if toks[j][0] == "word" and _isnum(toks[j][1]):
                    nums.append(j)
                else:
                    break
            if nums:
                runs.append((toks[i][1], nums, toks[i][2]))
    if not runs:
        return op_number(rng, m)
    d, nums, off = rng.choice(runs)
    new = rng.choice(EXTREME_NUMBERS)
    for v in (nums if rng.random() < 0.3 else [rng.choice(nums)]):
        toks[v][1] = new
    line = _line_of(m.text, off)
    m.text = _join(toks)
    return f"line {line}: {d} argument -> {new!r}"


def op_token(rng, m):
    """Delete, duplicate or swap tokens."""
    toks = pbrt_tokens(m.text) if m.fmt == "pbrt" else _xml_tokens(m.text)
    solid = _solid(toks)
    if len(solid) < 2:
        return None
    kind = rng.choice(["delete", "duplicate", "swap", "swap-adjacent"])
    i = rng.choice(solid)
    line, old = _line_of(m.text, toks[i][2]), toks[i][1]
    if kind == "delete":
        toks[i][1] = ""
        desc = f"line {line}: delete token {_short(old)}"
    elif kind == "duplicate":
        toks[i][1] = old + " " + old
        desc = f"line {line}: duplicate token {_short(old)}"
    else:
        k = solid.index(i)
        j = solid[min(k + 1, len(solid) - 1)] if kind == "swap-adjacent" else rng.choice(solid)
        toks[i][1], toks[j][1] = toks[j][1], toks[i][1]
        desc = (f"line {line}: swap token {_short(old)} with {_short(toks[i][1])} "
                f"(line {_line_of(m.text, toks[j][2])})")
    m.text = _join(toks)
    return desc


def op_line(rng, m):
    """Delete, duplicate or swap lines."""
    lines = m.text.split("\n")
    if len(lines) < 2:
        return None
    kind = rng.choice(["delete", "duplicate", "swap"])
    i = rng.randrange(len(lines))
    if kind == "delete":
        del lines[i]
        desc = f"delete line {i + 1}"
    elif kind == "duplicate":
        lines.insert(i, lines[i])
        desc = f"duplicate line {i + 1}"
    else:
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
        desc = f"swap lines {i + 1} and {j + 1}"
    m.text = "\n".join(lines)
    return desc


def op_truncate(rng, m):
    n = rng.randrange(len(m.data))
    m.data = m.data[:n]
    return f"truncate at byte {n} of the file"


def op_byteflip(rng, m):
    i = rng.randrange(len(m.data))
    b = rng.choice([0x00, 0xFF, 0x80, 0xC3, 0x0C, 0x1B, 0x7F, rng.randrange(256)])
    old = m.data[i]
    m.data = m.data[:i] + bytes([b]) + m.data[i + 1:]
    return f"byte {i} (line {_line_of(m.text, i)}): 0x{old:02x} -> 0x{b:02x}"


def op_bracket(rng, m):
    """Break brackets: [ ] for pbrt, < > for XML."""
    chars = "[]" if m.fmt == "pbrt" else "<>"
    text = m.text
    pos = [i for i, c in enumerate(text) if c in chars]
    if pos and rng.random() < 0.6:
        i = rng.choice(pos)
        m.text = text[:i] + text[i + 1:]
        return f"line {_line_of(text, i)}: delete {text[i]!r}"
    i = rng.randrange(len(text) + 1)
    c = rng.choice(chars)
    m.text = text[:i] + c + text[i:]
    return f"line {_line_of(text, i)}: insert {c!r}"


def op_quote(rng, m):
    text = m.text
    pos = [i for i, c in enumerate(text) if c == '"']
    if pos and rng.random() < 0.6:
        i = rng.choice(pos)
        m.text = text[:i] + text[i + 1:]
        return f"line {_line_of(text, i)}: delete a quote"
    i = rng.randrange(len(text) + 1)
    m.text = text[:i] + '"' + text[i:]
    return f"line {_line_of(text, i)}: insert a quote"


def op_huge(rng, m):
    """A huge string, word, number or list."""
    size = rng.choice([100_000, 1_000_000])
    text = m.text
    if m.fmt == "pbrt":
        toks = pbrt_tokens(text)
        kind = rng.choice(["string", "word", "number", "list"])
        strs = [i for i in _solid(toks) if toks[i][0] == "str"]
        if kind == "string" and strs:
            i = rng.choice(strs)
            line = _line_of(text, toks[i][2])
            toks[i][1] = '"' + "A" * size + '"'
            m.text = _join(toks)
            return f"line {line}: string -> {size} chars"
        big = {"word": "W" * size, "number": "1" * size, "list": "[ " + "0 " * size + "]",
               "string": '"' + "A" * size + '"'}[kind]
        line = _insert_line(m, rng, big)
        return f"insert line {line}: huge {kind} ({size})"
    attrs = list(re.finditer(r'(\w+)="([^"]*)"', text))
    if attrs and rng.random() < 0.7:
        a = rng.choice(attrs)
        m.text = text[:a.start(2)] + "A" * size + text[a.end(2):]
        return f"line {_line_of(text, a.start())}: attribute {a.group(1)} -> {size} chars"
    line = _insert_line(m, rng, "<" + "t" * size + "/>")
    return f"insert line {line}: element with a {size}-char name"


def op_type(rng, m):
    """Change the type of a pbrt parameter declaration."""
    toks = pbrt_tokens(m.text)
    decl = [i for i in _solid(toks) if toks[i][0] == "str"
            and re.fullmatch(r'"\s*\w+\s+\w+\s*"', toks[i][1])]
    if not decl:
        return None
    i = rng.choice(decl)
    old = toks[i][1]
    t = rng.choice(PARAM_TYPES)
    name = old.strip('"').split()[1]
    toks[i][1] = f'"{t} {name}"' if t else f'"{name}"'
    line = _line_of(m.text, toks[i][2])
    m.text = _join(toks)
    return f"line {line}: parameter {old} -> {toks[i][1]}"


def op_name(rng, m):
    """Rename a directive or a parameter."""
    toks = pbrt_tokens(m.text)
    words = [i for i in _solid(toks) if toks[i][0] == "word" and not _isnum(toks[i][1])]
    strs = [i for i in _solid(toks) if toks[i][0] == "str"]
    if words and (rng.random() < 0.5 or not strs):
        i = rng.choice(words)
        new = rng.choice(PBRT_DIRECTIVES + ["Shapee", "worldbegin", "Attribute", "Option"])
    elif strs:
        i = rng.choice(strs)
        new = rng.choice(['""', '"x"', '"trianglemesh"', '"plymesh"', '"sphere"', '"matte"',
                          '"float fovx"', '"integer"', '"string type"', '" "', '"\\"'])
    else:
        return None
    old = toks[i][1]
    toks[i][1] = new
    line = _line_of(m.text, toks[i][2])
    m.text = _join(toks)
    return f"line {line}: {_short(old)} -> {new}"


PBRT_TRANSFORMS = [
    "Scale 0 0 0", "Scale 1e300 1e300 1e300", "Scale 1e-300 1e-300 1e-300", "Scale -1 1 1",
    "Scale 1e20 1e20 1e20", "Scale 3.4e38 1 1", "Scale 0 1 1",
    "Transform [ 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 ]",
    "Transform [ 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 0 ]",
    "Transform [ 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1e-300 ]",
    "Transform [ 1 0 0 1 0 1 0 0 0 0 1 0 0 0 0 1 ]",
    "ConcatTransform [ 1e300 0 0 0 0 1e300 0 0 0 0 1e300 0 0 0 0 1 ]",
    "ConcatTransform [ nan 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 ]",
    "ConcatTransform [ 1 2 3 4 2 4 6 8 3 6 9 12 0 0 0 1 ]",
    "Rotate 1e300 0 1 0", "Rotate 90 0 0 0", "Rotate 90 1e-300 0 0", "Rotate inf 1 0 0",
    "LookAt 0 0 0  0 0 0  0 1 0", "LookAt 0 0 0  0 1 0  0 1 0", "LookAt 0 0 0  0 0 1  0 0 0",
    "LookAt 1e300 0 0  0 0 0  0 1 0", "Translate 1e300 0 0", "Translate 3.4e38 0 0",
    "Translate 1e20 1e20 1e20", "Identity", "CoordSysTransform \"camera\"",
    "CoordinateSystem \"\"", "ActiveTransform EndTime", "ActiveTransform Nonsense",
]
PBRT_SCOPES = [
    "AttributeEnd", "AttributeBegin", "TransformEnd", "TransformBegin", "ObjectEnd",
    'ObjectBegin "o"', 'ObjectInstance "o"', 'ObjectBegin "o"\nObjectInstance "o"\nObjectEnd',
    "WorldBegin", "WorldEnd", "ReverseOrientation", "AttributeBegin\n" * 5000,
    "AttributeEnd\n" * 3, 'MakeNamedMaterial "x"', 'NamedMaterial "nope"', 'Material ""',
    'Material "translucent"', 'Material "interface"', 'Camera "orthographic"',
    'Camera "perspective" "float fov" [ 180 ]', 'Film "image" "integer xresolution" [ 0 ]',
    'Sampler "halton" "integer pixelsamples" [ 0 ]',
    'Integrator "path" "integer maxdepth" [ -1 ]',
    'AreaLightSource "diffuse" "rgb L" [ -1 -1 -1 ]',
    'AreaLightSource "diffuse" "rgb L" [ 1e39 1 1 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 1 0 0 ] "integer indices" [ 0 1 2 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 1 0 0 0 1 0 ] "integer indices" [ 0 1 2 3 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 1 0 0 0 1 0 ] "integer indices" [ 0 1 -1 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 1 0 0 0 1 0 ] "integer indices" [ 0 1 2147483648 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 0 0 0 0 0 0 ] "integer indices" [ 0 1 2 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 1 0 0 0 1 0 ] "integer indices" [ 0 1 2 ] '
    '"normal N" [ 0 0 0 0 0 0 0 0 0 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 1 0 0 0 1 0 ] "integer indices" [ 0 1 2 ] '
    '"float uv" [ 0 0 1e300 0 0 -1e300 ]',
    'Shape "trianglemesh" "point P" [ 0 0 0 1 0 0 0 1 0 ] "integer indices" [ 0 1 2 ] '
    '"float uv" [ 0 0 1 ]',
    'Shape "plymesh"', 'Shape "plymesh" "string filename" [ "" ]',
    'Texture "t" "spectrum" "checkerboard" "float uscale" [ 1e300 ] "float vscale" [ 0 ]',
    'Texture "t" "float" "scale" "texture tex" "nope"', 'Texture "t" "quux" "imagemap"',
    'Material "matte" "texture Kd" "nope"',
    'Material "conductor" "spectrum eta" "metal-Xx-eta" "float roughness" [ -1 ]',
    'Material "dielectric" "float eta" [ 0 ]', 'Material "dielectric" "float eta" [ -1 ]',
    'Material "glass" "float index" [ 1e300 ]',
    'Material "matte" "rgb Kd" [ 1e300 1e300 1e300 ]',
    'Material "matte" "rgb Kd" [ -1 -1 -1 ]',
    'Material "metal" "float roughness" [ 1e300 ]',
    'Material "substrate" "float uroughness" [ 0 ] "float vroughness" [ 0 ]',
    'Material "uber" "rgb opacity" [ -1 -1 -1 ]',
]


def op_transform(rng, m):
    t = rng.choice(PBRT_TRANSFORMS)
    line = _insert_line(m, rng, t)
    return f"insert line {line}: {t}"


def op_scope(rng, m):
    t = rng.choice(PBRT_SCOPES)
    line = _insert_line(m, rng, t, where=rng.choice(["any", "world", "end"]))
    return f"insert line {line}: {_short(t, 90)}"


# -- included files ---------------------------------------------------------------------------

def _include_targets(fmt: str, safe: bool):
    """(target name, extra files, secrets, dangerous)."""
    ext = "." + fmt
    passwd = _passwd_lines()
    out = [
        ("/etc/passwd", {}, passwd, False),
        (".", {}, [], False),
        ("/", {}, [], False),
        ("models", {}, [], False),
        ("missing" + ext, {}, [], False),
        ("scene" + ext, {}, [], False),                 # itself: a loop
        ("loop_a" + ext, {"loop_a" + ext: ("bytes", _include_line(fmt, "loop_b" + ext)),
                          "loop_b" + ext: ("bytes", _include_line(fmt, "loop_a" + ext))},
         [], False),
        ("secret.txt", {"secret.txt": ("bytes", SECRET_TEXT.encode())}, [CANARY], False),
        ("secret" + ext, {"secret" + ext: ("bytes", SECRET_TEXT.encode())}, [CANARY], False),
        ("garbage" + ext, {"garbage" + ext: ("bytes", _garbage(4096))}, [CANARY], False),
        ("empty" + ext, {"empty" + ext: ("bytes", b"")}, [], False),
        ("", {}, [], False),
        ("a" * 5000 + ext, {}, [], False),              # ENAMETOOLONG
        ("dir" + ext, {"dir" + ext: ("dir",)}, [], False),
        ("/proc/self/mem", {}, [], False),
        ("/proc/self/environ", {}, [], False),
    ]
    if not safe:
        out += [("/dev/zero", {}, [], True), ("/dev/urandom", {}, [], True),
                ("fifo" + ext, {"fifo" + ext: ("fifo",)}, [], True),
                ("zero" + ext, {"zero" + ext: ("link", "/dev/zero")}, [], True)]
    return out


def _include_line(fmt: str, target: str) -> bytes:
    if fmt == "pbrt":
        return f'Include "{target}"\n'.encode()
    return f'<scene version="3.0.0">\n<include filename="{target}"/>\n</scene>\n'.encode()


_PASSWD: list | None = None


def _passwd_lines() -> list[str]:
    global _PASSWD
    if _PASSWD is None:
        try:
            lines = Path("/etc/passwd").read_text(errors="replace").splitlines()
        except OSError:
            lines = []
        _PASSWD = [s.strip() for s in lines if len(s.strip()) >= 8][:50]
    return _PASSWD


def _garbage(n: int, seed: int = 1) -> bytes:
    r = random.Random(seed)
    body = bytes(r.randrange(256) for _ in range(n))
    return CANARY.encode() + b"\n" + body + b"\n" + CANARY.encode() + b"\n"


def op_include(rng, m, safe=False):
    target, files, secrets, danger = rng.choice(_include_targets(m.fmt, safe))
    m.files.update(files)
    m.secrets += secrets
    m.dangerous |= danger
    if m.fmt == "pbrt":
        line = _insert_line(m, rng, f'Include "{target}"', where=rng.choice(["any", "world"]))
    else:
        line = _xml_insert_top(m, rng, f'<include filename="{target}"/>')
    return f"insert line {line}: include {_short(target, 60)}"


# -- mesh and texture assets ------------------------------------------------------------------

def _ply_ascii(verts: list[str], faces: list[str], extra_header: str = "") -> bytes:
    head = ("ply\nformat ascii 1.0\ncomment " + CANARY + "\n"
            f"element vertex {len(verts)}\nproperty float x\nproperty float y\n"
            f"property float z\n{extra_header}")
    if faces is not None:
        head += f"element face {len(faces)}\nproperty list uchar int vertex_indices\n"
    head += "end_header\n"
    return (head + "".join(v + "\n" for v in verts) +
            "".join(f + "\n" for f in (faces or []))).encode()


_TRI = ["0 0 0", "1 0 0", "0 1 0"]


def _ply_binary(nverts: int, nfaces: int, body_bytes: int, count_type="uchar") -> bytes:
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {nverts}\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {nfaces}\nproperty list {count_type} int vertex_indices\n"
            "end_header\n").encode()
    return head + struct.pack("<3f", 0, 0, 0) * (body_bytes // 12)


def _ply_huge_list() -> bytes:
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            "property float y\nproperty float z\nelement face 1\n"
            "property list uint int vertex_indices\nend_header\n").encode()
    return head + struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0) + struct.pack("<I", 0xFFFFFFFF)


def _smallest(pattern: str) -> Path | None:
    files = sorted(SCENES.glob(pattern), key=lambda p: p.stat().st_size)
    return files[0] if files else None


def _real_ply_mutated(rng) -> bytes:
    p = _smallest("*/models/*.ply")
    data = p.read_bytes() if p else _ply_ascii(_TRI, ["3 0 1 2"])
    if rng.random() < 0.5:
        return data[:rng.randrange(1, len(data))]
    i = rng.randrange(min(len(data), 400))
    return data[:i] + bytes([rng.randrange(256)]) + data[i + 1:]


def _obj(lines: list[str]) -> bytes:
    return ("# " + CANARY + "\n" + "\n".join(lines) + "\n").encode()


_OBJ_V = ["v 0 0 0", "v 1 0 0", "v 0 1 0"]

#: name -> (file name, builder(rng) -> bytes | spec, dangerous)
MESH_VARIANTS = {
    "ply-index-oob": ("fz.ply", lambda r: _ply_ascii(_TRI, ["3 0 1 99"]), False),
    "ply-index-negative": ("fz.ply", lambda r: _ply_ascii(_TRI, ["3 0 1 -1"]), False),
    "ply-index-2^31": ("fz.ply", lambda r: _ply_ascii(_TRI, ["3 0 1 2147483648"]), False),
    "ply-inf-vertex": ("fz.ply", lambda r: _ply_ascii(["inf 0 0", "1 0 0", "0 1 0"],
                                                      ["3 0 1 2"]), False),
    "ply-nan-vertex": ("fz.ply", lambda r: _ply_ascii(["nan nan nan", "1 0 0", "0 1 0"],
                                                      ["3 0 1 2"]), False),
    "ply-1e39-vertex": ("fz.ply", lambda r: _ply_ascii(["1e39 0 0", "1 0 0", "0 1 0"],
                                                       ["3 0 1 2"]), False),
    "ply-2-index-face": ("fz.ply", lambda r: _ply_ascii(_TRI, ["2 0 1"]), False),
    "ply-255-index-face": ("fz.ply", lambda r: _ply_ascii(_TRI, ["255 " + "0 " * 255]), False),
    "ply-no-faces": ("fz.ply", lambda r: _ply_ascii(_TRI, None), False),
    "ply-zero-vertices": ("fz.ply", lambda r: _ply_ascii([], ["3 0 1 2"]), False),
    "ply-bad-property": ("fz.ply", lambda r: _ply_ascii(_TRI, ["3 0 1 2"],
                                                        "property quux w\n"), False),
    "ply-truncated-binary": ("fz.ply", lambda r: _ply_binary(1000, 1000, 120), False),
    "ply-header-only": ("fz.ply", lambda r: b"ply\nformat ascii 1.0\nelement vertex x\n",
                        False),
    "ply-real-corrupted": ("fz.ply", _real_ply_mutated, False),
    "ply-garbage": ("fz.ply", lambda r: _garbage(2048, r.randrange(1000)), False),
    "ply-empty": ("fz.ply", lambda r: b"", False),
    "ply-directory": ("fz.ply", lambda r: ("dir",), False),
    "ply-huge-count": ("fz.ply", lambda r: _ply_binary(2147483647, 2147483647, 120), True),
    "ply-huge-list": ("fz.ply", lambda r: _ply_huge_list(), True),
    "ply-dev-zero": ("fz.ply", lambda r: ("link", "/dev/zero"), True),
    "obj-index-oob": ("fz.obj", lambda r: _obj(_OBJ_V + ["f 1 2 99"]), False),
    "obj-index-zero": ("fz.obj", lambda r: _obj(_OBJ_V + ["f 0 0 0"]), False),
    "obj-index-negative-oob": ("fz.obj", lambda r: _obj(_OBJ_V + ["f -99 1 2"]), False),
    "obj-index-2^63": ("fz.obj", lambda r: _obj(_OBJ_V + ["f 1 2 9223372036854775808"]),
                       False),
    "obj-inf-vertex": ("fz.obj", lambda r: _obj(["v inf 0 0"] + _OBJ_V[1:] + ["f 1 2 3"]),
                       False),
    "obj-nan-vertex": ("fz.obj", lambda r: _obj(["v nan nan nan"] + _OBJ_V[1:] + ["f 1 2 3"]),
                       False),
    "obj-1e39-vertex": ("fz.obj", lambda r: _obj(["v 1e39 0 0"] + _OBJ_V[1:] + ["f 1 2 3"]),
                        False),
    "obj-bad-uv-index": ("fz.obj", lambda r: _obj(_OBJ_V + ["vt 0 0", "f 1/9 2/9 3/9"]), False),
    "obj-nan-uv": ("fz.obj", lambda r: _obj(_OBJ_V + ["vt nan nan", "vt 0 0", "vt 1 1",
                                                      "f 1/1 2/2 3/3"]), False),
    "obj-bad-normal-index": ("fz.obj", lambda r: _obj(_OBJ_V + ["vn 0 0 1", "f 1//7 2//7 3//7"]),
                             False),
    "obj-only-vertices": ("fz.obj", lambda r: _obj(_OBJ_V), False),
    "obj-garbage": ("fz.obj", lambda r: _garbage(2048, r.randrange(1000)), False),
    "obj-text-garbage": ("fz.obj", lambda r: _obj(["v a b c", "f x y z", "vt", "f"]), False),
    "obj-mtllib-passwd": ("fz.obj", lambda r: _obj(["mtllib /etc/passwd", "usemtl root"]
                                                   + _OBJ_V + ["f 1 2 3"]), False),
    "obj-empty": ("fz.obj", lambda r: b"", False),
    "obj-mtllib-zero": ("fz.obj", lambda r: _obj(["mtllib /dev/zero"] + _OBJ_V + ["f 1 2 3"]),
                        True),
}


def _png(w: int, h: int, raw: bytes | None = None, truncate_idat: bool = False) -> bytes:
    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data +
                struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    if raw is None:
        raw = b"".join(b"\x00" + b"\x80\x40\x20" * w for _ in range(h)) if w * h < 1 << 20 \
            else b"\x00" * 64
    idat = zlib.compress(raw)
    if truncate_idat:
        idat = idat[:len(idat) // 2]
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + \
        chunk(b"IEND", b"")


_EXR_CACHE: dict = {}


def _exr(values) -> bytes:
    """A 4x4 EXR filled with ``values`` (cycled): written once with OpenImageIO."""
    key = tuple(values)
    if key not in _EXR_CACHE:
        import numpy as np
        import OpenImageIO as oiio
        px = np.resize(np.array(values, np.float32), 4 * 4 * 3).reshape(4, 4, 3)
        with tempfile.TemporaryDirectory() as d:
            p = os.path.join(d, "t.exr")
            out = oiio.ImageOutput.create(p)
            out.open(p, oiio.ImageSpec(4, 4, 3, oiio.FLOAT))
            out.write_image(px)
            out.close()
            _EXR_CACHE[key] = Path(p).read_bytes()
    return _EXR_CACHE[key]


def _real_jpg_truncated(rng) -> bytes:
    p = _smallest("*/textures/*.jpg")
    if p is None:
        return _garbage(100)
    data = p.read_bytes()
    return data[:rng.randrange(1, min(len(data), 4096))]


#: name -> (file name as referenced, {file: builder(rng)}, dangerous)
TEXTURE_VARIANTS = {
    "tex-garbage-png": ("fz.png", {"fz.png": lambda r: _garbage(1024)}, False),
    "tex-empty-png": ("fz.png", {"fz.png": lambda r: b""}, False),
    "tex-directory": ("fz.png", {"fz.png": lambda r: ("dir",)}, False),
    "tex-truncated-jpg": ("fz.jpg", {"fz.jpg": _real_jpg_truncated}, False),
    "tex-truncated-png": ("fz.png", {"fz.png": lambda r: _png(16, 16, truncate_idat=True)},
                          False),
    "tex-header-only-png": ("fz.png", {"fz.png": lambda r: _png(16, 16)[:33]}, False),
    "tex-valid-1x1-png": ("fz.png", {"fz.png": lambda r: _png(1, 1)}, False),
    "tex-nan-exr": ("fz.exr", {"fz.exr": lambda r: _exr([float("nan"), 0.5, 0.5])}, False),
    "tex-negative-exr": ("fz.exr", {"fz.exr": lambda r: _exr([-1.0, 0.5, 0.5])}, False),
    "tex-huge-value-exr": ("fz.exr", {"fz.exr": lambda r: _exr([3.4e38, 3.4e38, 3.4e38])},
                           False),
    "tex-missing": ("nothere.png", {}, False),
    "tex-tga-sibling-garbage": ("fz.tga", {"fz.jpg": lambda r: _garbage(512)}, False),
    "tex-passwd": ("/etc/passwd", {}, False),
    "tex-no-extension": ("fz", {"fz": lambda r: _garbage(256)}, False),
    "tex-huge-dims-png": ("fz.png", {"fz.png": lambda r: _png(65535, 65535, b"\x00" * 64)},
                          True),
    "tex-dev-zero-png": ("fz.png", {"fz.png": lambda r: ("link", "/dev/zero")}, True),
    "tex-dev-zero": ("/dev/zero", {}, True),
    "tex-fifo-png": ("fz.png", {"fz.png": lambda r: ("fifo",)}, True),
}


def _spec(v):
    return v if isinstance(v, tuple) else ("bytes", v)


def op_mesh(rng, m, safe=False, variant=None):
    names = [k for k, v in MESH_VARIANTS.items() if not (safe and v[2])]
    variant = variant or rng.choice(names)
    fname, build, danger = MESH_VARIANTS[variant]
    m.files[fname] = _spec(build(rng))
    m.secrets.append(CANARY)
    m.dangerous |= danger
    kind = "ply" if fname.endswith(".ply") else "obj"
    if m.fmt == "pbrt":  # (the loader reads an .obj named by a plymesh too)
        line = _insert_line(m, rng, f'Shape "plymesh" "string filename" [ "{fname}" ]',
                            where="world")
    else:
        line = _xml_insert_top(m, rng, f'<shape type="{kind}"><string name="filename" '
                                       f'value="{fname}"/></shape>', end=True)
    return f"insert line {line}: mesh {fname} ({variant})"


def op_texture(rng, m, safe=False, variant=None):
    names = [k for k, v in TEXTURE_VARIANTS.items() if not (safe and v[2])]
    variant = variant or rng.choice(names)
    ref, files, danger = TEXTURE_VARIANTS[variant]
    for f, build in files.items():
        m.files[f] = _spec(build(rng))
    m.secrets.append(CANARY)
    if ref == "/etc/passwd":
        m.secrets += _passwd_lines()
    m.dangerous |= danger
    if m.fmt == "pbrt":
        line = _insert_line(m, rng, (
            f'AttributeBegin\nTexture "fztex" "spectrum" "imagemap" "string filename" [ "{ref}" ]'
            f'\nMaterial "matte" "texture Kd" "fztex"\n'
            f'Shape "trianglemesh" "point P" [ -1 0 -1 1 0 -1 1 2 -1 ] "integer indices" '
            f'[ 0 1 2 ] "float uv" [ 0 0 1 0 1 1 ]\nAttributeEnd'), where="world")
    else:
        line = _xml_insert_top(m, rng, (
            f'<shape type="rectangle"><bsdf type="diffuse"><texture type="bitmap" '
            f'name="reflectance"><string name="filename" value="{ref}"/></texture></bsdf>'
            f'</shape>'), end=True)
    return f"insert line {line}: textured shape with {ref} ({variant})"


# -- XML --------------------------------------------------------------------------------------

_XML_TOK = re.compile(r'(?P<ws>\s+)|(?P<comment><!--.*?-->)|(?P<tag></?[\w:.-]+|/?>)'
                      r'|(?P<attr>[\w:.-]+="[^"]*")|(?P<word>[^\s<>]+|[<>])', re.S)


def _xml_tokens(text: str) -> list[list]:
    return [[m.lastgroup, m.group(), m.start()] for m in _XML_TOK.finditer(text)]


_TAG = re.compile(r"<(/?)([\w:.-]+)((?:\s+[\w:.-]+\s*=\s*\"[^\"]*\")*)\s*(/?)>")


def _xml_elements(text: str):
    """(start, end, name, depth) of every element (paired by a stack scan; <scene> is depth
    0, its children 1)."""
    out, stack = [], []
    for t in _TAG.finditer(text):
        closing, name, _, selfclose = t.groups()
        if selfclose:
            out.append((t.start(), t.end(), name, len(stack)))
        elif not closing:
            stack.append((t.start(), name))
        elif stack and stack[-1][1] == name:
            s, n = stack.pop()
            out.append((s, t.end(), n, len(stack)))
    return out


def _xml_insert_top(m: Mutant, rng, element: str, end: bool = False) -> int:
    """Insert ``element`` as a child of <scene> (before </scene> when ``end``, else after a
    random top-level child); returns its line."""
    text = m.text
    close = text.rfind("</scene>")
    if close < 0:
        close = len(text)
    if end:
        pos = close
    else:
        top_level = [e for e in _xml_elements(text) if e[3] == 1]
        pos = rng.choice([e[1] for e in top_level] + [close])
    m.text = text[:pos] + "\n" + element + "\n" + text[pos:]
    return _line_of(m.text, pos + 1)


def op_xml_number(rng, m):
    """Replace one number (or a whole value) in an attribute value."""
    text = m.text
    vals = [a for a in re.finditer(r'(\w+)="([^"]*)"', text)
            if re.search(r"\d", a.group(2))]
    if not vals:
        return None
    a = rng.choice(vals)
    new = rng.choice(EXTREME_NUMBERS)
    nums = list(re.finditer(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", a.group(2)))
    if rng.random() < 0.3 or not nums:
        value = new
    elif rng.random() < 0.3:
        value = " ".join(new for _ in nums) if " " in a.group(2) else \
            ", ".join(new for _ in nums)
    else:
        n = rng.choice(nums)
        value = a.group(2)[:n.start()] + new + a.group(2)[n.end():]
    m.text = text[:a.start(2)] + value + text[a.end(2):]
    return f"line {_line_of(text, a.start())}: {a.group(1)}={_short(a.group(2))} -> {_short(value)}"


def op_xml_attr(rng, m):
    """Remove, duplicate or replace an attribute."""
    text = m.text
    attrs = list(re.finditer(r'\s+(\w+)="([^"]*)"', text))
    if not attrs:
        return None
    a = rng.choice(attrs)
    kind = rng.choice(["remove", "remove", "duplicate", "value"])
    line = _line_of(text, a.start())
    if kind == "remove":
        m.text = text[:a.start()] + text[a.end():]
        return f"line {line}: remove attribute {a.group(1)}"
    if kind == "duplicate":
        m.text = text[:a.end()] + a.group(0) + text[a.end():]
        return f"line {line}: duplicate attribute {a.group(1)}"
    v = rng.choice(["", " ", "$undefined", "$", "true", "-1", "2147483648", "a,b,c", "&amp;",
                    "&#0;", "&bogus;", "1e300", "nan", "0", ",", "1 2", "models", "/etc/passwd",
                    "scene.xml", "twosided", "ref"])
    m.text = text[:a.start(2)] + v + text[a.end(2):]
    return f"line {line}: attribute {a.group(1)}={_short(a.group(2))} -> {v!r}"


def op_xml_unclose(rng, m):
    text = m.text
    closes = [t for t in _TAG.finditer(text) if t.group(1)]
    selfs = [t for t in _TAG.finditer(text) if t.group(4)]
    if closes and (rng.random() < 0.6 or not selfs):
        t = rng.choice(closes)
        m.text = text[:t.start()] + text[t.end():]
        return f"line {_line_of(text, t.start())}: delete closing tag </{t.group(2)}>"
    if not selfs:
        return None
    t = rng.choice(selfs)
    s = t.group(0)
    m.text = text[:t.start()] + s[:-2] + ">" + text[t.end():]
    return f"line {_line_of(text, t.start())}: <{t.group(2)} .../> left open"


XML_TAG_NAMES = ["float", "integer", "string", "boolean", "rgb", "srgb", "spectrum", "vector",
                 "point", "transform", "texture", "ref", "bsdf", "shape", "emitter", "sensor",
                 "film", "sampler", "integrator", "include", "default", "scene", "matrix",
                 "lookat", "scale", "rotate", "translate", "medium", "bogus", "x:y"]


def op_xml_tag(rng, m):
    """Rename an element (both its tags)."""
    text = m.text
    els = _xml_elements(text)
    if not els:
        return None
    s, e, name, _ = rng.choice(els)
    new = rng.choice(XML_TAG_NAMES)
    body = text[s:e]
    body = re.sub(r"^<" + re.escape(name), "<" + new, body)
    body = re.sub(r"</" + re.escape(name) + r">$", "</" + new + ">", body)
    m.text = text[:s] + body + text[e:]
    return f"line {_line_of(text, s)}: <{name}> -> <{new}>"


def op_xml_move(rng, m):
    """Move an element (with its children) into another element."""
    text = m.text
    els = [e for e in _xml_elements(text) if e[2] != "scene"]
    if len(els) < 2:
        return None
    s, e, name, _ = rng.choice(els)
    piece, rest = text[s:e], text[:s] + text[e:]
    targets = [t for t in _TAG.finditer(rest) if not t.group(1) and not t.group(4)]
    if not targets:
        return None
    t = rng.choice(targets)
    m.text = rest[:t.end()] + piece + rest[t.end():]
    return (f"line {_line_of(text, s)}: move <{name}> into <{t.group(2)}> at line "
            f"{_line_of(rest, t.start())}")


def op_xml_deep(rng, m):
    """Deep nesting: 2,000 (or 50,000) nested elements."""
    depth = rng.choice([2000, 2000, 50000])
    kind = rng.choice(["bsdf", "bsdf-in-shape", "texture", "integrator", "unknown", "shape"])
    if kind == "bsdf":
        el = ('<bsdf type="twosided">' * depth + '<bsdf type="diffuse"/>' + "</bsdf>" * depth)
        el = el.replace('<bsdf type="twosided">', '<bsdf type="twosided" id="deep">', 1)
        line = _xml_insert_top(m, rng, el)
    elif kind == "bsdf-in-shape":
        el = ('<shape type="rectangle">' + '<bsdf type="twosided">' * depth +
              '<bsdf type="diffuse"/>' + "</bsdf>" * depth + "</shape>")
        line = _xml_insert_top(m, rng, el, end=True)
    elif kind == "texture":
        el = ('<bsdf type="diffuse" id="deeptex">' +
              '<texture type="checkerboard" name="color0">' * depth +
              "</texture>" * depth + "</bsdf>")
        line = _xml_insert_top(m, rng, el)
    elif kind == "integrator":
        el = '<integrator type="path">' * depth + "</integrator>" * depth
        line = _xml_insert_top(m, rng, el)
    elif kind == "shape":
        el = '<shape type="rectangle">' * depth + "</shape>" * depth
        line = _xml_insert_top(m, rng, el)
    else:
        el = "<foo>" * depth + "</foo>" * depth
        line = _xml_insert_top(m, rng, '<shape type="rectangle">' + el + "</shape>")
    return f"insert line {line}: {depth} nested {kind}"


XML_ENCODINGS = ["klingon", "utf-32", "UTF-7", "hex", "rot13", "base64", "idna", "punycode",
                 "undefined", "cp037", "utf-16", "ISO-8859-1", "", "mbcs", "zlib"]


def op_xml_encoding(rng, m):
    enc = rng.choice(XML_ENCODINGS)
    decl = f'<?xml version="1.0" encoding="{enc}"?>\n'
    text = m.text
    if text.startswith("<?xml"):
        text = text[text.index("?>") + 2:].lstrip("\n")
    m.text = decl + text
    return f"XML declaration with encoding={enc!r}"


XML_DOCTYPES = [
    ("billion-laughs", '<!DOCTYPE scene [<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {chr(98 + i)} "' + f"&{chr(97 + i)};" * 10 + '">' for i in range(9))
     + "]>", "&j;"),
    ("external-passwd", '<!DOCTYPE scene [<!ENTITY x SYSTEM "file:///etc/passwd">]>', "&x;"),
    ("external-zero", '<!DOCTYPE scene [<!ENTITY x SYSTEM "/dev/zero">]>', "&x;"),
    ("parameter-entity", '<!DOCTYPE scene [<!ENTITY % p SYSTEM "/etc/passwd"> %p;]>', ""),
    ("undefined-entity", "", "&nope;"),
]


def op_xml_entity(rng, m):
    name, doctype, ref = rng.choice(XML_DOCTYPES)
    text = m.text
    if text.startswith("<?xml"):
        i = text.index("?>") + 2
        text = text[:i] + doctype + text[i:]
    else:
        text = doctype + "\n" + text
    if ref:
        where = rng.choice(["attr", "content"])
        attrs = list(re.finditer(r'value="([^"]*)"', text))
        if where == "attr" and attrs:
            a = rng.choice(attrs)
            text = text[:a.start(1)] + ref + text[a.end(1):]
        else:
            i = text.rfind("</scene>")
            text = text[:i] + ref + text[i:] if i >= 0 else text + ref
    m.text = text
    m.secrets += _passwd_lines()
    return f"DOCTYPE {name} ({ref or 'no reference'})"


XML_TRANSFORMS = [
    '<scale value="0"/>', '<scale x="0" y="0" z="0"/>', '<scale value="1e300"/>',
    '<scale value="1e-300"/>', '<scale x="-1"/>', '<scale value="nan"/>',
    '<matrix value="0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"/>',
    '<matrix value="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 0"/>',
    '<matrix value="1 0 0 0 0 1 0 0 0 0 1 0 1 0 0 1"/>',
    '<matrix value="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1e-300"/>',
    '<matrix value="1e300 0 0 0 0 1e300 0 0 0 0 1e300 0 0 0 0 1"/>',
    '<matrix value="1 2 3"/>', '<matrix value=""/>', '<matrix/>',
    '<rotate angle="1e300" y="1"/>', '<rotate angle="90"/>', '<rotate angle="nan" x="1"/>',
    '<rotate y="1"/>', '<translate x="1e300"/>', '<translate value="3.4e38 0 0"/>',
    '<translate x="inf"/>', '<lookat origin="0,0,0" target="0,0,0"/>',
    '<lookat origin="0,0,0" target="0,1,0" up="0,1,0"/>', '<lookat origin="0,0,0"/>',
    '<lookat origin="0,0,0" target="0,0,1" up="0,0,0"/>', '<bogus/>',
    '<transform name="x"/>',
]


def op_xml_transform(rng, m):
    text = m.text
    ts = [t for t in _TAG.finditer(text) if t.group(2) == "transform" and not t.group(1)
          and not t.group(4)]
    op = rng.choice(XML_TRANSFORMS)
    if not ts:
        return None
    t = rng.choice(ts)
    m.text = text[:t.end()] + op + text[t.end():]
    return f"line {_line_of(text, t.start())}: insert {op} into <transform>"


def op_xml_ref(rng, m):
    text = m.text
    refs = list(re.finditer(r'<ref\s+id="([^"]*)"', text))
    ids = re.findall(r'\sid="([^"]*)"', text)
    kind = rng.choice(["unknown", "other", "forward", "dup-id", "default-undefined",
                       "default-self"])
    if kind in ("unknown", "other") and refs:
        r = rng.choice(refs)
        new = "nope" if kind == "unknown" else rng.choice(ids or ["nope"])
        m.text = text[:r.start(1)] + new + text[r.end(1):]
        return f"line {_line_of(text, r.start())}: <ref id={r.group(1)!r}> -> {new!r}"
    if kind == "forward":
        line = _xml_insert_top(m, rng, '<shape type="rectangle"><ref id="later"/></shape>'
                                       '<bsdf type="diffuse" id="later"/>')
        return f"insert line {line}: <ref> to an id declared after it"
    if kind == "dup-id" and ids:
        i = rng.choice(ids)
        line = _xml_insert_top(m, rng, f'<texture type="checkerboard" id="{i}"/>')
        return f"insert line {line}: a texture re-using id {i!r}"
    if kind == "default-self":
        line = _xml_insert_top(m, rng, '<default name="q" value="$q"/>'
                                       '<integrator type="$q"/>')
        return f"insert line {line}: <default> referring to itself"
    uses = list(re.finditer(r'="\$(\w+)"', text))
    if uses:
        u = rng.choice(uses)
        m.text = text[:u.start(1)] + "undefined_name" + text[u.end(1):]
        return f"line {_line_of(text, u.start())}: ${u.group(1)} -> $undefined_name"
    return None


# -- the operators --------------------------------------------------------------------------

PBRT_OPS = {
    "number": op_number, "param-number": op_param_number, "directive-number":
    op_directive_number, "token": op_token, "line": op_line, "truncate": op_truncate,
    "byteflip": op_byteflip, "bracket": op_bracket, "quote": op_quote, "huge": op_huge,
    "type": op_type, "name": op_name, "transform": op_transform, "scope": op_scope,
    "include": op_include, "mesh": op_mesh, "texture": op_texture,
}
XML_OPS = {
    "number": op_xml_number, "attr": op_xml_attr, "unclose": op_xml_unclose, "tag": op_xml_tag,
    "move": op_xml_move, "deep": op_xml_deep, "encoding": op_xml_encoding,
    "entity": op_xml_entity, "transform": op_xml_transform, "ref": op_xml_ref,
    "token": op_token, "line": op_line, "truncate": op_truncate, "byteflip": op_byteflip,
    "bracket": op_bracket, "quote": op_quote, "huge": op_huge, "include": op_include,
    "mesh": op_mesh, "texture": op_texture,
}
#: Relative frequency of each operator in the campaign (default 1).
WEIGHTS = {"param-number": 3, "number": 2, "directive-number": 1.5, "transform": 2,
           "include": 1.5, "mesh": 2.5, "texture": 2, "scope": 2, "huge": 0.7, "deep": 1.5}
_NEEDS_SAFE = {op_include, op_mesh, op_texture}


def ops_for(fmt: str) -> dict:
    return PBRT_OPS if fmt == "pbrt" else XML_OPS


def mutate(source: str, op: str | None = None, seed="0", safe: bool = False,
           stack: int | None = None) -> Mutant:
    """A mutant of scenes/``source`` made by operator ``op`` (random, weighted, when None;
    then sometimes 2 or 3 stacked), deterministic in ``seed``. ``safe``: no operator that
    needs a subprocess (/dev/zero, FIFOs, huge allocations)."""
    rng = random.Random(f"{seed}:{source}:{op}")
    path = SCENES / source
    m = Mutant(source, path.name, path.read_bytes())
    table = ops_for(m.fmt)
    if stack is None:
        stack = 1 if op is not None or rng.random() < 0.85 else rng.choice([2, 3])
    names = list(table)
    for _ in range(stack):
        name = op or rng.choices(names, [WEIGHTS.get(n, 1.0) for n in names])[0]
        fn = table[name]
        for _try in range(5):
            desc = fn(rng, m, safe=safe) if fn in _NEEDS_SAFE else fn(rng, m)
            if desc:
                m.ops.append(f"[{name}] {desc}")
                break
    if not m.ops:
        m.ops.append("(unchanged)")
    return m


def variant(source: str, op: str, name=None, seed="0") -> Mutant:
    """The unmutated scenes/``source`` with one listed edit: ``op`` "include" (``name``: an
    include target of ``_include_targets``), "mesh" / "texture" (a MESH_VARIANTS /
    TEXTURE_VARIANTS key), "transform" (an item of PBRT_TRANSFORMS or XML_TRANSFORMS: after
    WorldBegin / into the first shape's to_world), "scope" (PBRT_SCOPES, after WorldBegin),
    "encoding" (XML_ENCODINGS), "entity" (an XML_DOCTYPES name); any other operator of the
    format is applied as ``mutate`` would (``name`` unused)."""
    rng = random.Random(f"{seed}:{source}:{op}:{name}")
    path = SCENES / source
    m = Mutant(source, path.name, path.read_bytes())
    if op == "include":
        target, files, secrets, danger = next(
            t for t in _include_targets(m.fmt, safe=False) if t[0] == name)
        m.files.update(files)
        m.secrets += secrets
        m.dangerous |= danger
        if m.fmt == "pbrt":
            line = _insert_line(m, rng, f'Include "{target}"', where="world")
        else:
            line = _xml_insert_top(m, rng, f'<include filename="{target}"/>', end=True)
        desc = f"insert line {line}: include {_short(target, 60)}"
    elif op == "mesh":
        desc = op_mesh(rng, m, variant=name)
    elif op == "texture":
        desc = op_texture(rng, m, variant=name)
    elif op in ("transform", "scope") and m.fmt == "pbrt":
        line = _insert_line(m, rng, name, where="world")
        desc = f"insert line {line}: {_short(name, 90)}"
    elif op == "transform":
        text = m.text
        t = re.search(r'<transform name="to_world">', text[text.index("<shape"):])
        i = text.index("<shape") + t.end()
        m.text = text[:i] + name + text[i:]
        desc = f"line {_line_of(text, i)}: insert {name} into the first shape's <transform>"
    elif op == "encoding":
        text = m.text
        if text.startswith("<?xml"):
            text = text[text.index("?>") + 2:].lstrip("\n")
        m.text = f'<?xml version="1.0" encoding="{name}"?>\n' + text
        desc = f"XML declaration with encoding={name!r}"
    elif op == "entity":
        _, doctype, ref = next(d for d in XML_DOCTYPES if d[0] == name)
        text = doctype + "\n" + m.text
        if ref:
            a = re.search(r'value="([^"]*)"', text)
            text = text[:a.start(1)] + ref + text[a.end(1):]
        m.text = text
        m.secrets += _passwd_lines()
        desc = f"DOCTYPE {name} ({ref or 'no reference'})"
    else:
        desc = ops_for(m.fmt)[op](rng, m)
    m.ops.append(f"[{op}] {desc}")
    return m


def listed_edits(fmt: str, safe: bool = True) -> dict[str, list]:
    """Every listed edit of a format, by operator (the names ``variant`` takes)."""
    out = {"include": [t[0] for t in _include_targets(fmt, safe)],
           "mesh": [k for k, v in MESH_VARIANTS.items() if not (safe and v[2])],
           "texture": [k for k, v in TEXTURE_VARIANTS.items() if not (safe and v[2])]}
    if fmt == "pbrt":
        out.update(transform=list(PBRT_TRANSFORMS), scope=list(PBRT_SCOPES))
    else:
        out.update(transform=list(XML_TRANSFORMS), encoding=list(XML_ENCODINGS),
                   entity=[d[0] for d in XML_DOCTYPES
                           if not (safe and d[0] == "external-zero")])
    return out


# ---------------------------------------------------------------------------------------------
# Checking a message (shared by the campaign and tests/test_fuzz.py)

def raw_match(line: str) -> str | None:
    line = clip(line)
    for r in _RAW:
        if r.search(line):
            return r.pattern
    return None


def echoed(text: str, secrets) -> str | None:
    for s in secrets:
        if s and s in text:
            return s
    return None


def check_scene_error(msg: str, secrets=(), need_line: bool = False) -> str | None:
    """Why a SceneError's message breaks the rules (None if it is fine); ``need_line``: it
    must name a file's line too."""
    if not msg.strip():
        return "empty message"
    if "\n" in msg.strip():
        return f"{len(msg.strip().splitlines())} lines"
    s = echoed(msg, secrets)
    if s:
        return f"echoes file content {s[:30]!r}"
    r = raw_match("clcache: error: " + msg)
    if r:
        return f"raw library message ({r})"
    if not FILE_WORD.search(clip(msg)):
        return "names no file"
    if need_line and not LINE_NO.search(clip(msg)):
        return "names no line"
    if len(msg) > 1000:
        return f"overlong ({len(msg)} chars)"
    return None


class MutantTimeout(Exception):
    pass


def check_load(path, secrets=(), skip_missing=False, timeout: float = 10.0,
               need_line: bool = False) -> str | None:
    """Load ``path`` in-process with ``clcache.scene.load_scene``; None when it returns a
    finite Scene (no warning over 10,000 characters) or raises a SceneError whose message is
    fine (``check_scene_error``), else what went wrong. ``timeout`` (seconds, SIGALRM, main
    thread only) turns a hang into a failure."""
    import numpy as np
    from clcache.scene import Scene, SceneError, load_scene

    def alarm(signum, frame):
        raise MutantTimeout(f"load took over {timeout:g} s")
    use_alarm = threading.current_thread() is threading.main_thread()
    if use_alarm:
        old = signal.signal(signal.SIGALRM, alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        scene = load_scene(str(path), skip_missing=skip_missing)
    except SceneError as e:
        why = check_scene_error(str(e), secrets, need_line)
        return None if why is None else f"SceneError {why}: {str(e)[:300]}"
    except MutantTimeout as e:
        return f"hang: {e}"
    except RecursionError:
        return "RecursionError: maximum recursion depth exceeded"
    except Exception as e:  # noqa: BLE001 - any other exception is the finding
        first = (str(e).splitlines() or [""])[0]
        return f"{type(e).__name__}: {first[:300]}"
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    if not isinstance(scene, Scene):
        return f"load_scene returned {type(scene).__name__}"
    if not np.isfinite(scene.vertices).all():
        return "Scene with non-finite vertices"
    if not np.isfinite(scene.camera.to_world).all():
        return "Scene with a non-finite camera transform"
    long = [w for w in scene.warnings if len(w) > 10_000]
    if long:
        return f"Scene with a warning of {len(long[0])} characters: {long[0][:120]}"
    s = echoed("\n".join(scene.warnings), secrets)
    if s:
        return f"Scene warning echoes file content {s[:30]!r}"
    return None


def signature(text: str) -> str:
    """A message with its particulars (paths, numbers, quoted text) blanked, for grouping."""
    s = re.sub(r"/[\w.+~/-]+", "/…", clip(text, 1000))
    s = re.sub(r"'[^']*'|\"[^\"]*\"", "'…'", s)
    s = re.sub(r"\d+(\.\d+)?(e[-+]?\d+)?", "#", s)
    return s.strip()[:160]


# ---------------------------------------------------------------------------------------------
# Running a case

@dataclass
class Case:
    id: str
    kind: str                    # "targeted" | "mutant" | "control"
    title: str                   # the mutation or the targeted case's name
    argv: list                   # clcache arguments ({d}: the case folder)
    mutant: Mutant | None = None
    setup: object = None         # setup(folder) for targeted cases
    scene_problem: bool = False  # an error should name a file
    needs_line: bool = False     # ... and a line (a problem inside a scene file)
    check: str = "image"         # "image" (-o), "metrics" (stdout), "sweep", "none"
    output: str = "{d}/out.exr"
    drop_dac: bool = False       # root: run without CAP_DAC_OVERRIDE (read-only folders)
    timeout: float | None = None
    secrets: list = field(default_factory=list)
    env: dict = field(default_factory=dict)


def _preexec(mem_bytes: int, fsize: int):
    def fn():
        resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    return fn


def run_process(cmd, cwd, timeout, mem_bytes, env=None, fsize=4 << 30,
                cap=1 << 20) -> dict:
    """Run ``cmd`` in its own session with RLIMIT_AS = ``mem_bytes``; kill its process group
    after ``timeout`` s. Returns rc (negative: signal), stdout/stderr (the last ``cap`` bytes
    of each), their full sizes, wall time, peak RSS (from wait4) and whether it timed out."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env, start_new_session=True,
                         preexec_fn=_preexec(mem_bytes, fsize))
    bufs = {"out": [bytearray(), 0], "err": [bytearray(), 0]}

    def reader(stream, key):
        b = bufs[key]
        while True:
            chunk = stream.read(65536)
            if not chunk:
                break
            b[1] += len(chunk)
            b[0] += chunk
            if len(b[0]) > 2 * cap:
                del b[0][:len(b[0]) - cap]
    threads = [threading.Thread(target=reader, args=(p.stdout, "out"), daemon=True),
               threading.Thread(target=reader, args=(p.stderr, "err"), daemon=True)]
    for t in threads:
        t.start()
    timed_out, status, ru = False, None, None
    deadline = t0 + timeout
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() > deadline:
            timed_out = True
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            pid, status, ru = os.wait4(p.pid, 0)
            break
        time.sleep(0.02)
    wall = time.perf_counter() - t0
    try:  # anything the case left running in its session
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    for t in threads:
        t.join(timeout=5)
    rc = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
    p.returncode = rc
    for s in (p.stdout, p.stderr):
        s.close()
    dec = lambda b: bytes(b[0][-cap:]).decode("utf-8", "replace")  # noqa: E731
    return {"rc": rc, "stdout": dec(bufs["out"]), "stderr": dec(bufs["err"]),
            "stdout_bytes": bufs["out"][1], "stderr_bytes": bufs["err"][1],
            "wall_s": round(wall, 3), "maxrss_mib": round(ru.ru_maxrss / 1024, 1),
            "timed_out": timed_out}


def _fmt(argv, d) -> list[str]:
    return [a.replace("{d}", str(d)) for a in argv]


def run_case(case: Case, folder: Path, timeout: float, mem_bytes: int) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    if case.mutant is not None:
        materialize(case.mutant, folder)
    if case.setup is not None:
        case.setup(folder)
    argv = _fmt(case.argv, folder)
    cmd = [sys.executable, "-m", "clcache.cli", *argv]
    if case.drop_dac and os.geteuid() == 0:
        if not shutil.which("setpriv"):
            return {"skipped": "needs setpriv to drop root's CAP_DAC_OVERRIDE"}
        caps = "-dac_override,-dac_read_search"
        cmd = ["setpriv", "--bounding-set", caps, "--inh-caps", caps, "--", *cmd]
    env = {**os.environ, "CLCACHE_CACHE_DIR": str(folder / ".refcache"),
           "PYTHONFAULTHANDLER": "1", **case.env}
    res = run_process(cmd, folder, case.timeout or timeout, mem_bytes, env=env)
    res["argv"] = argv
    res["image"] = _output_check(case, folder, res)
    return res


def _output_check(case: Case, folder: Path, res: dict) -> dict | None:
    """What the outputs of an exit-0 run hold: finite pixels / metrics."""
    if res["rc"] != 0 or case.check == "none":
        return None
    if case.check == "metrics":
        bad = [ln for ln in res["stdout"].splitlines()
               if re.match(r"(MSE|relMSE|FLIP)\s", ln) and
               re.search(r"\b(nan|inf|-inf)\b", ln, re.I)]
        return {"nonfinite_metrics": bad}
    if case.check == "sweep":
        out = folder / "sw" / "results.csv"
        if not out.is_file():
            return {"missing": str(out)}
        bad = re.findall(r"(?<![\w.])(nan|inf|-inf)(?![\w.])", out.read_text(), re.I)
        return {"nonfinite_metrics": bad[:5]}
    path = Path(_fmt([case.output], folder)[0])
    if not path.is_file():
        return {"missing": str(path)}
    if path.stat().st_size > 512 << 20:
        return {"unchecked": f"{path.stat().st_size >> 20} MiB"}
    try:
        import numpy as np
        import OpenImageIO as oiio
        oiio.attribute("threads", 1)
        inp = oiio.ImageInput.open(str(path))
        if inp is None:
            return {"unreadable": oiio.geterror()[:200]}
        try:
            px = np.asarray(inp.read_image(oiio.FLOAT))
        finally:
            inp.close()
    except Exception as e:  # noqa: BLE001
        return {"unreadable": f"{type(e).__name__}: {e}"[:200]}
    bad = int((~np.isfinite(px)).sum())
    return {"shape": list(px.shape), "nonfinite": bad,
            "mean": float(np.nanmean(px)) if px.size else None}


# ---------------------------------------------------------------------------------------------
# Classification

OK_CLASSES = ("ok-exit0-finite", "ok-exit2-one-line", "ok-exit130")
MINOR: set = set()   # classes listed but not counted as failures


def classify(case: Case, res: dict, mem_bytes: int) -> list[tuple[str, str]]:
    """[(class, detail)]: one ok class, or the failure classes of the outcome (first = main)."""
    if "skipped" in res:
        return [("skipped", res["skipped"])]
    out: list[tuple[str, str]] = []
    err, rc = res["stderr"], res["rc"]
    longest = max((len(ln) for ln in err.splitlines()), default=0)
    lines = [clip(ln) for ln in err.splitlines() if ln.strip()]
    tb = "Traceback (most recent call last)" in err
    last = (lines[-1] if lines else "(no stderr)")[:200]
    out_last = [ln for ln in res["stdout"].splitlines() if ln.strip()][-1:]
    if not lines and out_last:
        last = "(stdout) " + out_last[0][:190]
    if res["timed_out"]:
        out.append(("timeout", f"{(case.argv or ['?'])[0]} killed after {res['wall_s']:.0f} s; "
                               f"last: {last}"))
    elif rc < 0:
        sig = -rc
        name = signal.Signals(sig).name if sig in signal.Signals._value2member_map_ else str(sig)
        out.append(("memory-kill" if sig == signal.SIGKILL else "crash-signal",
                    f"{name}: {last}"))
    mem = re.search(r"MemoryError|bad_alloc|Cannot allocate memory|OUT_OF_HOST_MEMORY|"
                    r"MEM_OBJECT_ALLOCATION_FAILURE", err)
    if mem and not any(c == "memory-kill" for c, _ in out):
        out.append(("memory-kill", mem.group(0)))
    if res["maxrss_mib"] > 0.75 * mem_bytes / 2**20:
        out.append(("runaway-memory", f"peak RSS {res['maxrss_mib']:.0f} MiB of the "
                                      f"{mem_bytes / 2**30:g} GiB limit; last: {last}"))
    if tb:
        exc = [ln for ln in lines if re.match(r"^[\w.]+(Error|Exception|Exit|Interrupt|"
                                              r"Warning)\b.*", ln)]
        out.append(("traceback", exc[-1][:200] if exc else lines[-1][:200]))
    internal = [ln for ln in lines if re.match(r"^clcache(?: \w+)?: internal error", ln)]
    if internal:
        out.append(("internal-error", f"exit {rc}: {internal[-1][:200]}"))
    elif not res["timed_out"] and rc >= 0 and rc not in (0, 2, 130):
        out.append(("bad-exit-code", f"exit {rc}: {last}"))
    errs = [ln for ln in lines if ERR_LINE.match(ln)]
    if rc == 2 and not tb:
        if not errs:
            out.append(("exit2-no-error-line", (lines or ["(no stderr)"])[-1][:200]))
        elif len(errs) > 1:
            out.append(("multiple-error-lines", " | ".join(e[:100] for e in errs[:3])))
        elif lines[-1] != errs[0]:
            out.append(("output-after-error", lines[-1][:200]))
    if not tb:
        lib = [m.group(0) + ln[m.end():][:150] for ln in lines for m in [LIB_OUTPUT.search(ln)]
               if m]
        stray = [ln for ln in lines if not ln.startswith("clcache")]
        if lib:
            out.append(("stray-stderr", lib[0][:200]))
        elif stray:
            out.append(("stray-stderr", stray[0][:200]))
    for e in errs + [ln for ln in lines if WARN_LINE.match(ln)]:
        r = raw_match(e)
        if r:
            out.append(("raw-library-message", f"{e[:200]}  [{r}]"))
            break
    secrets = case.secrets + (case.mutant.secrets if case.mutant else [])
    s = echoed(err + res["stdout"], secrets)
    if s:
        out.append(("echo-file-content", f"shows {s[:40]!r}"))
    if case.scene_problem and rc == 2 and len(errs) == 1 and not tb:
        if not FILE_WORD.search(errs[0]):
            out.append(("no-file-name", errs[0][:200]))
        elif case.needs_line and not LINE_NO.search(errs[0]):
            out.append(("no-line-number", errs[0][:200]))
    outs = [clip(ln) for ln in res["stdout"].splitlines() if ln.strip()]
    if case.check == "metrics":
        outs = [ln for ln in outs if not re.match(r"(MSE|relMSE|FLIP|FLIP map)\s", ln)]
    if case.check in ("image", "metrics") and outs:
        out.append(("stray-stdout", outs[-1][:200]))
    if any(len(ln) > 1000 for ln in errs):
        out.append(("overlong-line", f"an error line of {longest} chars"))
    if res["stderr_bytes"] > 256 << 10:
        out.append(("stderr-flood", f"{res['stderr_bytes']} bytes of stderr"))
    img = res.get("image")
    if rc == 0 and img is not None:
        if img.get("missing"):
            out.append(("exit0-no-output", f"no {Path(img['missing']).name}"))
        elif img.get("unreadable"):
            out.append(("exit0-no-output", f"unreadable output: {img['unreadable']}"))
        elif img.get("nonfinite"):
            out.append(("nonfinite-pixels", f"{img['nonfinite']} non-finite values"))
        elif img.get("nonfinite_metrics"):
            out.append(("nonfinite-metric", str(img["nonfinite_metrics"])[:200]))
    failures = [c for c in out if c[0] not in MINOR]
    if not failures:
        ok = {0: "ok-exit0-finite", 2: "ok-exit2-one-line", 130: "ok-exit130"}[rc]
        return [(ok, (errs or lines or [""])[-1][:200])] + out
    return out


# ---------------------------------------------------------------------------------------------
# The targeted command-line cases

RENDER = ["render", "--resolution", "8x8", "--spp", "1", "--quiet", "--photons", "100"]


def _write_exr(path: Path, value, shape=(8, 8)) -> None:
    import numpy as np
    from clcache.core.images import write_exr
    img = np.broadcast_to(np.asarray(value, np.float32), (*shape, 3)) if np.ndim(value) < 3 \
        else value
    write_exr(path, np.ascontiguousarray(img))


def _image_pair(d: Path, ref_value, ref_shape=(8, 8), img_value=None) -> None:
    import numpy as np
    rng = np.random.default_rng(0)
    img = rng.random((8, 8, 3)).astype(np.float32) if img_value is None else img_value
    _write_exr(d / "img.exr", img)
    _write_exr(d / "ref.exr", ref_value, ref_shape)


def _ro_dir(d: Path) -> None:
    (d / "ro").mkdir()
    os.chmod(d / "ro", 0o555)


def _file(name, data=b"x\n"):
    return lambda d: (d / name).write_bytes(data)


def _dir(name):
    return lambda d: (d / name).mkdir()


def _both(*fns):
    def f(d):
        for fn in fns:
            fn(d)
    return f


def _scene_file(name, data):
    return lambda d: (d / name).write_bytes(data)


def _uv_scene(d: Path) -> None:
    """The Cornell box plus an image-textured triangle whose uv reach 1e300."""
    src = (SCENES / "cornell-box/scene.pbrt").read_text()
    w = src.index("WorldBegin") + len("WorldBegin")
    (d / "tex.png").write_bytes(_png(2, 2))
    (d / "x.pbrt").write_text(
        src[:w] + '\nAttributeBegin\nTexture "t" "spectrum" "imagemap" "string filename" '
        '[ "tex.png" ]\nMaterial "matte" "texture Kd" "t"\nShape "trianglemesh" "point P" '
        '[ -1 0 -1 1 0 -1 1 2 -1 ] "integer indices" [ 0 1 2 ] "float uv" [ 0 0 1e300 0 0 '
        '-1e300 ]\nAttributeEnd\n' + src[w:])


def targeted_cases() -> list[Case]:
    """The command-line cases of the issue, each once."""
    import numpy as np
    C = []

    def add(title, argv, **kw):
        C.append(Case(f"t{len(C):03d}", "targeted", title, argv, **kw))
    o = ["-o", "{d}/out.exr"]
    add("--max-depth 2147483648", RENDER + o + ["--max-depth", "2147483648"])
    add("--max-depth 2**63", RENDER + o + ["--max-depth", str(2**63)])
    add("--max-depth 65536 (the documented maximum)", RENDER + o + ["--max-depth", "65536"])
    add("--voxel 1e-300", RENDER + o + ["--voxel", "1e-300"])
    add("--voxel 1e300", RENDER + o + ["--voxel", "1e300"])
    add("--voxel 5e-324", RENDER + o + ["--voxel", "5e-324"])
    add("--voxel nan", RENDER + o + ["--voxel", "nan"])
    add("--photons 134217728", RENDER + o + ["--photons", "134217728"])
    add("--photons 134217729", RENDER + o + ["--photons", "134217729"])
    add("--photon-depth 2147483648", RENDER + o + ["--photon-depth", "2147483648"])
    add("--cutoff 2147483648", RENDER + o + ["--cutoff", "2147483648"])
    add("--hash-buckets 1073741824", RENDER + o + ["--hash-buckets", "1073741824"])
    add("--hash-buckets 1073741824 --cache-gather neighbours",
        RENDER + o + ["--hash-buckets", "1073741824", "--cache-gather", "neighbours"])
    add("--max-paths 67108864", RENDER + o + ["--max-paths", "67108864"])
    add("--max-paths 2147483648", RENDER + o + ["--max-paths", "2147483648"])
    add("--resolution 16000x16000", RENDER + o + ["--resolution", "16000x16000"])
    add("--resolution 32768x32768", RENDER + o + ["--resolution", "32768x32768"])
    add("--resolution 2147483648x1", RENDER + o + ["--resolution", "2147483648x1"])
    add("--spp 4294967296 --resolution 1x1", RENDER + o + ["--spp", "4294967296",
                                                          "--resolution", "1x1"])
    add("--seed 18446744073709551616", RENDER + o + ["--seed", str(2**64)])
    add("--task-spp 2147483648", RENDER + o + ["--task-spp", "2147483648"])
    add("-o into a read-only folder", RENDER + ["-o", "{d}/ro/out.exr"], setup=_ro_dir,
        drop_dac=True, output="{d}/ro/out.exr")
    add("-o under a regular file", RENDER + ["-o", "{d}/file.txt/out.exr"],
        setup=_file("file.txt"), output="{d}/file.txt/out.exr")
    add("-o out.png", RENDER + ["-o", "{d}/out.png"], output="{d}/out.png")
    add("-o out.foo", RENDER + ["-o", "{d}/out.foo"], output="{d}/out.foo")
    add("-o without an extension", RENDER + ["-o", "{d}/out"], output="{d}/out")
    add("-o naming a folder", RENDER + ["-o", "{d}/outdir"], setup=_dir("outdir"),
        output="{d}/outdir")
    add("-o naming a folder out.exr", RENDER + o, setup=_dir("out.exr"))
    add("-o ''", RENDER + ["-o", ""], output="{d}/.exr")
    add("--stats naming a folder", RENDER + o + ["--stats", "{d}/sdir"], setup=_dir("sdir"))
    add("--stats under a regular file", RENDER + o + ["--stats", "{d}/file.txt/s.json"],
        setup=_file("file.txt"))
    add("--stats into a read-only folder", RENDER + o + ["--stats", "{d}/ro/s.json"],
        setup=_ro_dir, drop_dac=True)
    add("--export-photons naming a folder", RENDER + o + ["--export-photons", "{d}/pdir"],
        setup=_dir("pdir"))
    add("--export-photons under a regular file",
        RENDER + o + ["--export-photons", "{d}/file.txt/p.ply"], setup=_file("file.txt"))
    add("--aov cache with OUT.cache.exr a folder", RENDER + o + ["--aov", "cache"],
        setup=_dir("out.cache.exr"))
    add("--device 0:999", RENDER + o + ["--device", "0:999"])
    add("--device ''", RENDER + o + ["--device", ""])
    add("CLCACHE_DEVICE=bogus", RENDER + o, env={"CLCACHE_DEVICE": "bogus:device"})
    add("--scheduler local:0", RENDER + o + ["--scheduler", "local:0"])
    add("--scheduler bogus", RENDER + o + ["--scheduler", "bogus address"])
    # scene arguments
    add("scene: a folder named x.pbrt", RENDER + o + ["{d}/x.pbrt"], setup=_dir("x.pbrt"),
        scene_problem=True)
    add("scene: empty x.pbrt", RENDER + o + ["{d}/x.pbrt"], setup=_scene_file("x.pbrt", b""),
        scene_problem=True)
    add("scene: empty x.xml", RENDER + o + ["{d}/x.xml"], setup=_scene_file("x.xml", b""),
        scene_problem=True)
    add("scene: binary garbage x.pbrt", RENDER + o + ["{d}/x.pbrt"],
        setup=_scene_file("x.pbrt", _garbage(4096)), scene_problem=True)
    add("scene: NUL bytes x.xml", RENDER + o + ["{d}/x.xml"],
        setup=_scene_file("x.xml", b"<scene>\x00\x00</scene>"), scene_problem=True)
    add("scene: UTF-16 x.xml", RENDER + o + ["{d}/x.xml"],
        setup=_scene_file("x.xml", '<scene version="3.0.0"></scene>'.encode("utf-16")),
        scene_problem=True)
    add("scene: Latin-1 bytes in x.pbrt", RENDER + o + ["{d}/x.pbrt"],
        setup=_scene_file("x.pbrt", b'Shape "\xe9\xff"\n'), scene_problem=True)
    add("scene: a symlink x.pbrt -> /dev/zero", RENDER + o + ["{d}/x.pbrt"],
        setup=lambda d: os.symlink("/dev/zero", d / "x.pbrt"), scene_problem=True)
    add("scene: a symlink x.xml -> /dev/urandom", RENDER + o + ["{d}/x.xml"],
        setup=lambda d: os.symlink("/dev/urandom", d / "x.xml"), scene_problem=True)
    add("scene: a FIFO x.pbrt", RENDER + o + ["{d}/x.pbrt"],
        setup=lambda d: os.mkfifo(d / "x.pbrt"), scene_problem=True, timeout=20)
    add("scene: x.pbrt unreadable (mode 000)", RENDER + o + ["{d}/x.pbrt"],
        setup=lambda d: ((d / "x.pbrt").write_text("WorldBegin\n"),
                         os.chmod(d / "x.pbrt", 0)), drop_dac=True, scene_problem=True)
    add("scene: /etc/passwd", RENDER + o + ["/etc/passwd"], secrets=_passwd_lines())
    add("scene: ''", RENDER + o + [""])
    add("scene: a textured triangle with uv 1e300", RENDER + o + ["{d}/x.pbrt"],
        setup=_uv_scene, scene_problem=True)
    add("scene: no geometry (WorldBegin only)", RENDER + o + ["{d}/x.pbrt"],
        setup=_scene_file("x.pbrt", b"WorldBegin\nWorldEnd\n"), scene_problem=True)
    add("scene: no light", RENDER + o + ["{d}/x.pbrt"], setup=_scene_file(
        "x.pbrt", b'WorldBegin\nShape "trianglemesh" "point P" [0 0 1 1 0 1 0 1 1] '
                  b'"integer indices" [0 1 2]\n'), scene_problem=True)
    # compare / sweep / reference
    add("compare against an all-black reference", ["compare", "{d}/img.exr", "{d}/ref.exr"],
        setup=lambda d: _image_pair(d, 0.0), check="metrics")
    add("compare against a negative reference", ["compare", "{d}/img.exr", "{d}/ref.exr"],
        setup=lambda d: _image_pair(d, -1.0), check="metrics")
    add("compare against a NaN reference", ["compare", "{d}/img.exr", "{d}/ref.exr"],
        setup=lambda d: _image_pair(d, np.nan), check="metrics")
    add("compare a negative image against a black reference",
        ["compare", "{d}/img.exr", "{d}/ref.exr"],
        setup=lambda d: _image_pair(d, 0.0, img_value=np.full((8, 8, 3), -5, np.float32)),
        check="metrics")
    add("compare against a 3.4e38 reference", ["compare", "{d}/img.exr", "{d}/ref.exr"],
        setup=lambda d: _image_pair(d, 3.4e38), check="metrics")
    add("compare against a 1x1 reference", ["compare", "{d}/img.exr", "{d}/ref.exr"],
        setup=lambda d: _image_pair(d, 0.5, (1, 1)), check="metrics")
    add("compare against a 7x5 reference", ["compare", "{d}/img.exr", "{d}/ref.exr"],
        setup=lambda d: _image_pair(d, 0.5, (5, 7)), check="metrics")
    add("compare: the reference is a folder", ["compare", "{d}/img.exr", "{d}/rdir"],
        setup=lambda d: (_image_pair(d, 0.5), (d / "rdir").mkdir()), check="metrics")
    add("compare: the reference is garbage .exr", ["compare", "{d}/img.exr", "{d}/g.exr"],
        setup=lambda d: (_image_pair(d, 0.5), (d / "g.exr").write_bytes(_garbage(900))),
        check="metrics", secrets=[CANARY])
    add("compare: the reference is /dev/zero", ["compare", "{d}/img.exr", "/dev/zero"],
        setup=lambda d: _image_pair(d, 0.5), check="metrics")
    add("compare: the reference is a FIFO .exr", ["compare", "{d}/img.exr", "{d}/f.exr"],
        setup=lambda d: (_image_pair(d, 0.5), os.mkfifo(d / "f.exr")), check="metrics",
        timeout=20)
    add("compare --flip-map naming a folder", ["compare", "{d}/img.exr", "{d}/ref.exr",
                                               "--flip-map", "{d}/fdir"],
        setup=lambda d: (_image_pair(d, 0.5), (d / "fdir").mkdir()), check="metrics")
    add("compare --json under a regular file", ["compare", "{d}/img.exr", "{d}/ref.exr",
                                                "--json", "{d}/file.txt/m.json"],
        setup=lambda d: (_image_pair(d, 0.5), (d / "file.txt").write_text("x")),
        check="metrics")
    sweep = ["sweep", "--reference", "{d}/ref.exr", "--out", "{d}/sw", "--resolution", "8x8",
             "--spp", "1", "--photons", "100", "--quiet"]
    add("sweep --time-budget inf", sweep + ["--time-budget", "inf"],
        setup=lambda d: _write_exr(d / "ref.exr", 0.5), check="sweep")
    add("sweep --time-budget 1e300", sweep + ["--time-budget", "1e300"],
        setup=lambda d: _write_exr(d / "ref.exr", 0.5), check="sweep")
    add("sweep --equal-time 1e300", sweep + ["--equal-time", "1e300"],
        setup=lambda d: _write_exr(d / "ref.exr", 0.5), check="sweep")
    add("sweep --cutoff 2147483648", sweep + ["--cutoff", "2147483648", "--time-budget", "0"],
        setup=lambda d: _write_exr(d / "ref.exr", 0.5), check="sweep")
    add("sweep --out under a regular file",
        [a if a != "{d}/sw" else "{d}/file.txt/sw" for a in sweep] + ["--time-budget", "0"],
        setup=lambda d: (_write_exr(d / "ref.exr", 0.5), (d / "file.txt").write_text("x")),
        check="none")
    add("reference --spp 2147483648 --resolution 1x1",
        ["reference", "-o", "{d}/ref.exr", "--spp", "2147483648", "--resolution", "1x1",
         "--quiet"], output="{d}/ref.exr")
    add("reference --image garbage", ["reference", "-o", "{d}/ref.exr", "--image",
                                      "{d}/g.png"],
        setup=_file("g.png", _garbage(500)), output="{d}/ref.exr", secrets=[CANARY])
    add("reference --image /dev/zero", ["reference", "-o", "{d}/ref.exr", "--image",
                                        "/dev/zero"], output="{d}/ref.exr")
    return C


# ---------------------------------------------------------------------------------------------
# The campaign

SOURCE_WEIGHTS = {"cornell-box/scene.pbrt": 3, "cornell-box/scene.xml": 3,
                  "veach-bidir/scene.xml": 2, "veach-ajar/scene.xml": 1,
                  "veach-ajar/scene.pbrt": 1, "coffee/scene.pbrt": 1,
                  "spaceship/scene.pbrt": 0.5, "bedroom/scene.pbrt": 0.5}
EXTRA_FLAGS = [["--no-cache"], ["--cache-gather", "neighbours"], ["--cache-mode", "indirect"],
               ["--debug-nan"], ["--aov", "cache"], ["--export-photons", "{d}/p.ply"],
               ["--stats", "{d}/s.json"], ["--substitute-unsupported"], ["--max-depth", "3"]]


def scene_sources() -> dict[str, float]:
    found = sorted(str(p.relative_to(SCENES)) for p in
                   list(SCENES.glob("*/scene.pbrt")) + list(SCENES.glob("*/scene.xml")))
    return {s: SOURCE_WEIGHTS.get(s, 1.0) for s in found}


def _needs_skip_missing(source: str) -> bool:
    try:
        from clcache.scene.files import referenced_files
        return bool(referenced_files(SCENES / source)[1])
    except Exception:  # noqa: BLE001
        return False


def mutant_cases(seed: int, n: int, start: int = 0) -> list[Case]:
    rng = random.Random(f"campaign:{seed}")
    sources = scene_sources()
    skip = {s: _needs_skip_missing(s) for s in sources}
    names, weights = list(sources), list(sources.values())
    cases = []
    for k in range(n):
        src = rng.choices(names, weights)[0]
        m = mutate(src, seed=f"{seed}:{k}")
        argv = RENDER + ["-o", "{d}/out.exr", "{d}/" + m.name]
        if skip[src]:
            argv.append("--skip-missing")
        if rng.random() < 0.15:
            argv += rng.choice(EXTRA_FLAGS)
        cases.append(Case(f"m{start + k:04d}", "mutant", m.describe(), argv, mutant=m,
                          scene_problem=True, needs_line=True))
    return cases


def control_cases() -> list[Case]:
    """Every scene file unmutated: each must render (the harness works)."""
    out = []
    for k, src in enumerate(scene_sources()):
        m = Mutant(src, Path(src).name, (SCENES / src).read_bytes(), ["(unmutated)"])
        argv = RENDER + ["-o", "{d}/out.exr", "{d}/" + m.name]
        if _needs_skip_missing(src):
            argv.append("--skip-missing")
        out.append(Case(f"c{k:02d}", "control", f"{src}: unmutated", argv, mutant=m,
                        scene_problem=True, needs_line=True))
    return out


def _tail(text: str, n: int = 4, width: int = 240) -> list[str]:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return [ln if len(ln) <= width else ln[:width] + f"...({len(ln)} chars)"
            for ln in lines[-n:]]


def _save_repro(case: Case, folder: Path, dest: Path) -> None:
    """The case's own files, links to its scene folder's models/ and textures/, and its
    command (cmd.txt, run in ``dest``)."""
    dest.mkdir(parents=True, exist_ok=True)
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name in (".refcache",) or p.name.startswith("out") and p.is_file():
                continue
            try:
                if p.is_symlink():
                    os.symlink(os.readlink(p), dest / p.name)
                elif p.is_file() and not stat.S_ISFIFO(p.stat().st_mode):
                    if p.stat().st_size < 32 << 20:
                        shutil.copy(p, dest / p.name)
                elif stat.S_ISFIFO(p.lstat().st_mode):
                    os.mkfifo(dest / p.name)
                elif p.is_dir():
                    (dest / p.name).mkdir(exist_ok=True)
            except OSError:
                pass
    (dest / "cmd.txt").write_text(f"# {case.title}\n# in this folder:\n"
                                  f"{repro_command(case)}\n")


def repro_command(case: Case) -> str:
    env = "".join(f"{k}={_quote(v)} " for k, v in case.env.items())
    return env + "clcache " + " ".join(_quote(a.replace("{d}/", "").replace("{d}", "."))
                                       for a in case.argv)


def _quote(a: str) -> str:
    return a if re.fullmatch(r"[\w{}/.:=,+-]+", a) else "'" + a.replace("'", "'\\''") + "'"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    ap.add_argument("--cases", type=int, default=300,
                    help="cases in all: the targeted ones, then scene mutants (default 300)")
    ap.add_argument("--out", default=str(REPO / "out" / "fuzz"),
                    help="report folder (default: out/fuzz in the repository, git-ignored)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per case (default 60)")
    ap.add_argument("--mem-gib", type=float, default=6.0,
                    help="address-space limit of each case in GiB (default 6)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--only-targeted", action="store_true", help="no scene mutants")
    g.add_argument("--no-targeted", action="store_true", help="scene mutants only")
    ap.add_argument("--no-control", action="store_true",
                    help="skip rendering each unmutated scene first")
    ap.add_argument("--keep", action="store_true", help="keep every case folder")
    ap.add_argument("--filter", default=None, help="regex: run only cases whose id or title "
                                                   "matches")
    args = ap.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mem = int(args.mem_gib * 2**30)
    cases: list[Case] = [] if args.no_control else control_cases()
    if not args.no_targeted:
        cases += targeted_cases()[:args.cases]
    if not args.only_targeted:
        n = max(0, args.cases - sum(c.kind == "targeted" for c in cases))
        cases += mutant_cases(args.seed, n)
    if args.filter:
        cases = [c for c in cases if re.search(args.filter, c.id + " " + c.title)]
    work = Path(tempfile.mkdtemp(prefix="clcache-fuzz-"))
    print(f"fuzz: {len(cases)} cases (seed {args.seed}, timeout {args.timeout:g} s, "
          f"RLIMIT_AS {args.mem_gib:g} GiB), work folder {work}", flush=True)
    records, t_start = [], time.time()
    try:
        for n, case in enumerate(cases, 1):
            folder = work / case.id
            try:
                res = run_case(case, folder, args.timeout, mem)
            except Exception as e:  # noqa: BLE001 - a harness failure is reported, not fatal
                res = {"skipped": f"harness error: {type(e).__name__}: {e}"}
            classes = classify(case, res, mem)
            main_class = classes[0][0]
            rec = {"id": case.id, "kind": case.kind, "title": case.title,
                   "ops": len(case.mutant.ops) if case.mutant else 0,
                   "source": case.mutant.source if case.mutant else None,
                   "argv": res.get("argv", case.argv),
                   "rc": res.get("rc"), "wall_s": res.get("wall_s"),
                   "maxrss_mib": res.get("maxrss_mib"), "timed_out": res.get("timed_out"),
                   "class": main_class, "classes": [{"class": c, "detail": d}
                                                   for c, d in classes],
                   "stderr_tail": _tail(res.get("stderr", ""), 6),
                   "stdout_tail": _tail(res.get("stdout", ""), 3),
                   "output": res.get("image"),
                   "failed": main_class not in OK_CLASSES + ("skipped",)}
            records.append(rec)
            print(f"[{n:4d}/{len(cases)}] {res.get('wall_s', 0):6.1f}s "
                  f"{res.get('maxrss_mib', 0):6.0f}MiB {main_class:22s} {case.id} "
                  f"{case.title[:110]}", flush=True)
            if rec["failed"]:
                print("        " + " | ".join(_tail(res.get("stderr", ""), 2, 160)),
                      flush=True)
            rec["_folder"] = folder
            rec["_case"] = case
            if not args.keep and not rec["failed"]:
                _rmtree(folder)
        duration = time.time() - t_start
        report = summarize(records, out, args, duration)
    finally:
        for r in records:
            if not args.keep:
                _rmtree(r["_folder"])
            r.pop("_folder", None)
            r.pop("_case", None)
        if not args.keep:
            _rmtree(work)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    print(f"fuzz: wrote {out / 'report.json'} and {out / 'repro'}/")
    return 1 if report["failures"] else 0


def _rmtree(p: Path) -> None:
    if not Path(p).exists():
        return
    for root, dirs, _ in os.walk(p):
        for d in dirs:
            try:
                q = Path(root) / d
                if not q.is_symlink():
                    os.chmod(q, 0o755)
            except OSError:
                pass
    shutil.rmtree(p, ignore_errors=True)


def summarize(records: list, out: Path, args, duration: float) -> dict:
    """Print the summary table (failure classes, distinct messages, one minimal repro each)
    and return the JSON report."""
    counts: dict[str, int] = {}
    for r in records:
        counts[r["class"]] = counts.get(r["class"], 0) + 1
    # group failures by (class, message signature); all classes of a case count
    groups: dict[tuple, list] = {}
    for r in records:
        if not r["failed"]:
            continue
        for c in r["classes"]:
            if c["class"] in OK_CLASSES:
                continue
            key = (c["class"], signature(c["detail"]))
            groups.setdefault(key, []).append(r)
    sigs = []
    for (cls, sig), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], -len(kv[1]))):
        best = min(rs, key=lambda r: (r["ops"], len(r["title"]),
                                      sum(len(s) for s in r["stderr_tail"])))
        rdir = out / "repro" / best["id"]
        if not rdir.exists():
            _save_repro(best["_case"], best["_folder"], rdir)
        detail = next(c["detail"] for c in best["classes"] if c["class"] == cls)
        sigs.append({"class": cls, "signature": sig, "count": len(rs),
                     "cases": [r["id"] for r in rs], "minor": cls in MINOR,
                     "repro": {"id": best["id"], "title": best["title"],
                               "command": f"cd {rdir} && {repro_command(best['_case'])}",
                               "detail": detail, "rc": best["rc"],
                               "stderr_tail": best["stderr_tail"], "folder": str(rdir)}})
    walls = sorted(r["wall_s"] for r in records if r.get("wall_s") is not None)
    per = {k: round(sum(r["wall_s"] or 0 for r in records if r["kind"] == k) /
                    max(1, sum(r["kind"] == k for r in records)), 2)
           for k in ("control", "targeted", "mutant")}
    fails = [r for r in records if r["failed"]]
    print()
    print(f"fuzz: {len(records)} cases in {duration / 60:.1f} min "
          f"(median {walls[len(walls) // 2] if walls else 0:.1f} s a case; mean by kind "
          f"{per}); {len(fails)} failed")
    print()
    print(f"{'outcome':24s} {'cases':>5s}")
    for cls, n in sorted(counts.items(), key=lambda kv: (kv[0] not in OK_CLASSES, -kv[1])):
        print(f"{cls:24s} {n:5d}")
    print()
    print("failure classes (every class a case shows), distinct messages, minimal repro:")
    last = None
    for s in sigs:
        if s["class"] != last:
            n_cases = len({c for t in sigs if t["class"] == s["class"] for c in t["cases"]})
            print(f"\n== {s['class']}{' (minor)' if s['minor'] else ''}: {n_cases} case(s)")
            last = s["class"]
        rp = s["repro"]
        print(f"  [{s['count']}x] {s['signature']}")
        print(f"      repro {rp['id']}: {rp['title'][:150]}")
        print(f"      $ {rp['command'][:200]}")
        for ln in rp["stderr_tail"][-3:]:
            print(f"      | {ln[:200]}")
    return {"seed": args.seed, "cases": len(records), "timeout_s": args.timeout,
            "mem_gib": args.mem_gib, "duration_s": round(duration, 1),
            "median_case_s": walls[len(walls) // 2] if walls else None,
            "mean_case_s_by_kind": per, "outcomes": counts,
            "failures": len(fails), "signatures": sigs,
            "records": [{k: v for k, v in r.items() if not k.startswith("_")}
                        for r in records]}


if __name__ == "__main__":
    sys.exit(main())
