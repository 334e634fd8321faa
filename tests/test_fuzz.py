"""Bad input, fuzzed (the "Hardening" issue): seeded mutants of the shared scene files, loaded
in-process, and targeted command-line cases. The mutation engine and the rules are those of
scripts/fuzz.py (which runs the full campaign as subprocesses):

- a scene file loads into a Scene (finite vertices and camera) or raises SceneError whose
  message is one line, names a file, shows nothing of a file it read besides the scene
  (no /etc/passwd line, no canary of a fuzzed mesh or texture) and is not a raw library
  message ("index 99 is out of bounds ...", "Singular matrix", a bare KeyError);
- loading prints nothing itself (no numpy RuntimeWarning, no libpng line on stderr);
- a command exits 0 with a finite image or 2 with one ``clcache: error:`` line: never a
  traceback, a hang, a crash or runaway memory.

Deterministic (fixed seeds). Mutants whose load could hang or exhaust memory (/dev/zero,
FIFOs, huge headers) and commands that could (huge buffers, infinite budgets, the FLIP
library's exit()) run in subprocesses with a timeout and an address-space limit.
"""
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import fuzz  # noqa: E402

#: random mutants per operator for each scene file: 336 loads (a few seconds); the listed
#: edits (every include target, mesh and texture variant, transform, ...) add 248 more
PER_OP = {"cornell-box/scene.pbrt": 8, "cornell-box/scene.xml": 7,
          "veach-bidir/scene.xml": 3}
LOAD_CASES = [(src, op) for src in PER_OP for op in fuzz.ops_for(Path(src).suffix[1:])]
MEM = 6 << 30


def _fmt(src):
    return Path(src).suffix[1:]


def _report(failures: dict, total: int) -> str:
    lines = [f"{sum(n for _, _, n in failures.values())} of {total} mutants fail, "
             f"{len(failures)} distinct:"]
    for why, desc, n in failures.values():
        lines.append(f"  [{n}x] {why[:300]}\n        first: {desc[:300]}")
    return "\n".join(lines)


@pytest.mark.parametrize("source,op", LOAD_CASES, ids=[f"{s.split('/')[0]}.{_fmt(s)}-{o}"
                                                       for s, o in LOAD_CASES])
def test_mutant_loads_a_scene_or_fails_in_one_line(source, op, tmp_path):
    n = PER_OP[source]
    failures: dict = {}
    for k in range(n):
        m = fuzz.mutate(source, op, seed=f"test:{k}", safe=True)
        path = fuzz.materialize(m, tmp_path / f"m{k}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # (what loading prints: the test below)
            why = fuzz.check_load(path, m.secrets)
        if why:
            key = fuzz.signature(why)
            w, d, c = failures.get(key, (why, m.describe(), 0))
            failures[key] = (w, d, c + 1)
    assert not failures, _report(failures, n)


@pytest.mark.parametrize("source", list(PER_OP), ids=lambda s: s.replace("/scene", ""))
def test_mutant_loads_print_nothing(source, tmp_path, capfd):
    """Loading a mutant warns only through Scene.warnings / the error: no Python warning,
    no line a library prints to the process's stderr."""
    failures: dict = {}
    total = 0
    for op in fuzz.ops_for(_fmt(source)):
        for k in range(2):
            m = fuzz.mutate(source, op, seed=f"test:{k}", safe=True)
            path = fuzz.materialize(m, tmp_path / f"{op}{k}")
            capfd.readouterr()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                fuzz.check_load(path, m.secrets)
            total += 1
            printed = [f"{w.category.__name__}: {w.message}" for w in caught]
            printed += [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
            for line in printed:
                key = fuzz.signature(line)
                w, d, c = failures.get(key, (line, m.describe(), 0))
                failures[key] = (w, d, c + 1)
    assert not failures, _report(failures, total)


LISTED = [(src, op) for src in ("cornell-box/scene.pbrt", "cornell-box/scene.xml")
          for op in fuzz.listed_edits(_fmt(src))]


@pytest.mark.parametrize("source,op", LISTED, ids=[f"{_fmt(s)}-{o}" for s, o in LISTED])
def test_every_listed_edit_loads_or_fails_in_one_line(source, op, tmp_path, capfd):
    """Each item of the fuzzer's lists, one at a time: a problem with an included file, a
    mesh or a texture names a file and line; nothing is printed besides."""
    items = fuzz.listed_edits(_fmt(source))[op]
    failures = []
    for k, item in enumerate(items):
        m = fuzz.variant(source, op, item)
        path = fuzz.materialize(m, tmp_path / f"e{k}")
        capfd.readouterr()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            why = fuzz.check_load(path, m.secrets,
                                  need_line=op in ("include", "mesh", "texture"))
        printed = [f"{w.category.__name__}: {w.message}" for w in caught]
        printed += [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
        if printed:
            why = (why + "; " if why else "") + "printed: " + " | ".join(printed[:3])
        if why:
            failures.append(f"{m.describe()}\n      -> {why[:400]}")
    assert not failures, f"{len(failures)} of {len(items)} fail:\n  " + "\n  ".join(failures)


# -- loads that must not run in this process ----------------------------------------------------

DANGEROUS_LOADS = [
    ("cornell-box/scene.pbrt", "include", "/dev/zero"),
    ("cornell-box/scene.pbrt", "include", "fifo.pbrt"),
    ("cornell-box/scene.xml", "include", "/dev/urandom"),
    ("cornell-box/scene.xml", "include", "fifo.xml"),
    ("cornell-box/scene.pbrt", "mesh", "ply-dev-zero"),
    ("cornell-box/scene.pbrt", "mesh", "ply-huge-count"),
    ("cornell-box/scene.pbrt", "mesh", "ply-huge-list"),
    ("cornell-box/scene.xml", "mesh", "obj-mtllib-zero"),
    ("cornell-box/scene.xml", "texture", "tex-huge-dims-png"),
    ("cornell-box/scene.pbrt", "texture", "tex-dev-zero"),
    ("cornell-box/scene.xml", "texture", "tex-fifo-png"),
]

_CHILD = r"""
import json, resource, sys
sys.path.insert(0, sys.argv[1])
import fuzz
resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[2]), int(sys.argv[2])))
out = []
for path, secrets in json.loads(sys.stdin.read()):
    try:
        out.append(fuzz.check_load(path, secrets, timeout=4.0))
    except BaseException as e:
        out.append(f"{type(e).__name__}: {e}"[:300])
print("RESULT " + json.dumps(out))
"""


def test_dangerous_mutants_fail_fast_in_one_line(tmp_path):
    """/dev/zero, /dev/urandom and FIFOs as included files, meshes or textures, and headers
    that announce billions of elements: a SceneError at once (each load: 4 s at most, under a
    3 GiB address-space limit), not a hang or an allocation of all the memory there is."""
    import json
    ms, jobs = [], []
    for k, (src, op, name) in enumerate(DANGEROUS_LOADS):
        m = fuzz.variant(src, op, name)
        ms.append(m)
        jobs.append((str(fuzz.materialize(m, tmp_path / f"d{k}")), m.secrets))
    r = subprocess.run([sys.executable, "-c", _CHILD, str(fuzz.REPO / "scripts"), str(3 << 30)],
                       input=json.dumps(jobs), capture_output=True, text=True, timeout=120)
    found = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and found, \
        f"the loading process failed (exit {r.returncode}): {r.stderr[-1500:]}"
    results = json.loads(found[-1][len("RESULT "):])
    bad = [f"{m.describe()}: {why}" for m, why in zip(ms, results) if why]
    printed = [ln for ln in (r.stdout + r.stderr).splitlines()
               if ln.strip() and not ln.startswith("RESULT ")]
    if printed:  # e.g. a library's message printed at exit
        bad.append("the loads printed: " + " | ".join(printed[:4]))
    assert not bad, "\n".join(bad)


# -- the command line ---------------------------------------------------------------------------

TARGETED = {c.title: c for c in fuzz.targeted_cases()}

#: cheap either way: run through clcache.cli.main in this process
IN_PROCESS = ["-o under a regular file", "-o out.foo", "-o out.png", "-o naming a folder",
              "--stats naming a folder", "--stats under a regular file",
              "--export-photons naming a folder", "--aov cache with OUT.cache.exr a folder",
              "--voxel 1e-300", "--voxel 1e300", "--max-depth 2147483648",
              "scene: a folder named x.pbrt", "scene: empty x.xml",
              "scene: binary garbage x.pbrt", "scene: UTF-16 x.xml",
              "scene: a textured triangle with uv 1e300",
              "compare --json under a regular file", "reference --image garbage"]
#: could allocate gigabytes, hang or exit() the interpreter: a subprocess each
SUBPROCESS = ["--hash-buckets 1073741824", "--max-paths 67108864", "--resolution 16000x16000",
              "--photons 134217728", "compare against an all-black reference",
              "compare against a negative reference", "compare: the reference is a FIFO .exr",
              "sweep --time-budget inf", "sweep --time-budget 1e300", "sweep --equal-time 1e300",
              "scene: a FIFO x.pbrt", "scene: a symlink x.pbrt -> /dev/zero"]


def _verdict(case, res) -> str | None:
    classes = fuzz.classify(case, res, MEM)
    if classes[0][0] in fuzz.OK_CLASSES:
        return None
    tail = " | ".join(fuzz._tail(res["stderr"], 3, 200))
    return (f"{case.title}: " + "; ".join(f"{c}: {d}" for c, d in classes)
            + f"\n  stderr: {tail}")


@pytest.mark.parametrize("title", IN_PROCESS)
def test_command_exits_0_or_2_in_one_line(title, tmp_path, capsys):
    from clcache import cli
    case = TARGETED[title]
    assert not case.env and not case.drop_dac
    d = tmp_path
    if case.setup:
        case.setup(d)
    argv = fuzz._fmt(case.argv, d)
    capsys.readouterr()
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 2
    except BaseException as e:  # noqa: BLE001 - a traceback, in the subprocess campaign
        out = capsys.readouterr()
        pytest.fail(f"{title}: {type(e).__name__}: {e}\n  stderr: {out.err[-600:]}")
    out = capsys.readouterr()
    res = {"rc": rc, "stdout": out.out, "stderr": out.err, "stdout_bytes": len(out.out),
           "stderr_bytes": len(out.err), "wall_s": 0.0, "maxrss_mib": 0.0,
           "timed_out": False}
    res["image"] = fuzz._output_check(case, d, res)
    why = _verdict(case, res)
    assert why is None, why


@pytest.mark.parametrize("title", SUBPROCESS)
def test_command_in_a_subprocess_exits_0_or_2_in_one_line(title, tmp_path):
    case = TARGETED[title]
    res = fuzz.run_case(case, tmp_path / "case", timeout=5.0, mem_bytes=MEM)
    why = _verdict(case, res)
    assert why is None, why
