"""`ahc build DIR`: compile a generated directory with gcc (or clang): C99, -pedantic -Wall
-Wextra -Werror, the stricter warnings of codegen.toolchain.STRICT_WARNINGS (-Wconversion,
-Wmissing-prototypes, ...) and the optimisation flags of the spec's build.profile (portable:
-O2; native: -O3 -march=native -ffp-contract=fast; `--profile` overrides), never fast-math. Produces
lib<NAME>.so (for ctypes), lib<NAME>.a and the loop executable in DIR/build (or another build
directory). With gcc it also writes DIR/build/report.json: the code size of each library object
and the worst-case stack of NAME_step (as for a cross build, below): the manifest is written at
generate time and cannot know them. The generated Makefile and CMakeLists.txt do the same for
users; this module needs neither make nor cmake.

`ahc build DIR --target cortex-m7` (or cortex-m4f, for build.real = "float"): the library
sources only (not the host loop) cross-compiled for a Cortex-M7 with its double-precision FPU
(a Cortex-M4F with its single-precision one), warning-free under the same flags; reports the
code size of each object (arm-none-eabi-size) and the worst-case stack of NAME_step (the frame
sizes of -fstack-usage summed along the call graph of -fcallgraph-info) in
DIR/build/cortex-m7/report.json."""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from codegen.errors import SpecError
from codegen.toolchain import BUILD_PROFILES, BUILD_SUBDIR, STRICT_WARNINGS

WARNINGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", *STRICT_WARNINGS)
CFLAGS = (*WARNINGS, *BUILD_PROFILES["portable"])     # the portable profile (and cross builds)
SANITIZE = ("-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=all")


@dataclass
class Built:
    name: str
    directory: Path        # the generated sources
    shared: Path           # lib<NAME>.so
    static: Path           # lib<NAME>.a
    loop: Path             # <NAME>_loop


def read_manifest(directory: str | Path) -> dict:
    path = Path(directory) / "manifest.json"
    if not path.is_file():
        raise SpecError(f"{directory}: no manifest.json; not a directory written by "
                        f"`ahc generate-c`")
    return json.loads(path.read_text())


def shared_library(directory: str | Path, build_dir: str | Path | None = None) -> Path:
    """lib<NAME>.so of a generated directory, built first if it is not there yet."""
    directory = Path(directory)
    shared = Path(build_dir or directory / "build") / f"lib{read_manifest(directory)['name']}.so"
    if not shared.is_file():
        build(directory, build_dir)
    return shared


def roles_library(directory: str | Path, build_dir: str | Path | None = None,
                  cc: str = "gcc") -> Path:
    """lib<NAME>_roles.so: the model functions exported by role (NAME_roles.c), which only
    `ahc verify` needs, so `build` does not compile them; compiled here on first use into the
    build directory (written under a temporary name and renamed: parallel verifies share it)."""
    import os
    src = Path(directory).resolve()
    man = read_manifest(src)
    name = man["name"]
    out = Path(build_dir) if build_dir is not None else src / BUILD_SUBDIR
    lib = out / f"lib{name}_roles.so"
    if not lib.is_file():
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / f".{lib.name}.{os.getpid()}"
        _run([cc, *flags_of(profile_of(man)), "-fPIC", "-shared", "-I", str(src), "-o",
              str(tmp), str(src / f"{name}_roles.c"), "-lm"])
        tmp.replace(lib)
    return lib


def _run(cmd: list[str]) -> None:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0 or res.stderr.strip():
        raise RuntimeError(f"{' '.join(cmd)}\n{res.stderr}{res.stdout}")


def profile_of(manifest: dict) -> str:
    """The build.profile a generated directory was made with (portable before the field)."""
    return manifest.get("build", {}).get("profile", "portable")


def real_of(manifest: dict) -> str:
    """The build.real a generated directory was made with (double before the field)."""
    return manifest.get("build", {}).get("real", "double")


def flags_of(profile: str) -> list[str]:
    """The compiler flags of a build profile (the warnings, then its optimisation flags)."""
    if profile not in BUILD_PROFILES:
        raise SpecError(f"--profile: {profile!r} is not one of {', '.join(BUILD_PROFILES)}")
    return [*WARNINGS, *BUILD_PROFILES[profile]]


def build(directory: str | Path, build_dir: str | Path | None = None, cc: str = "gcc",
          sanitize: bool = False, extra: tuple = (), profile: str | None = None) -> Built:
    """Compile the sources of a generated directory with the flags of its build.profile (or of
    `profile`); a warning is an error (also on stderr)."""
    src = Path(directory).resolve()
    man = read_manifest(src)
    name = man["name"]
    out = Path(build_dir) if build_dir is not None else src / "build"
    out.mkdir(parents=True, exist_ok=True)
    if shutil.which(cc) is None:
        raise SpecError(f"compiler {cc!r} not found")
    flags = flags_of(profile or profile_of(man)) + (list(SANITIZE) if sanitize else []) \
        + list(extra)
    stems = library_stems(name)
    account = not sanitize and _gcc(cc)      # clang has no -fcallgraph-info
    if not account:   # an earlier gcc build's report is not this build's
        (out / "report.json").unlink(missing_ok=True)
        for stale in [*out.glob("*.su"), *out.glob("*.ci")]:
            stale.unlink()
    objs = []
    for stem in stems:
        obj = out / f"{stem}.o"
        _run([cc, *flags, "-fPIC", *(STACK_FLAGS if account else ()), "-I", str(src), "-c",
              str(src / f"{stem}.c"), "-o", str(obj)])
        objs.append(str(obj))
    if account:
        write_report(out, "host", name, cc, [*flags, "-fPIC"], stems, "size")
    shared, static, loop = out / f"lib{name}.so", out / f"lib{name}.a", out / f"{name}_loop"
    _run([cc, *flags, "-shared", "-o", str(shared), *objs, "-lm"])
    static.unlink(missing_ok=True)
    _run(["ar", "rcs", str(static), *objs])
    _run([cc, *flags, "-I", str(src), "-o", str(loop), str(src / f"{name}_loop.c"),
          str(src / f"{name}_hal_host.c"), str(static), "-lm"])
    return Built(name, src, shared, static, loop)


# --- cross-compilation ---------------------------------------------------------------------

# target -> (compiler, machine flags, build.real it needs or None). Cortex-M7 with the
# double-precision FPU (fpv5-d16); Cortex-M4F with the single-precision one (fpv4-sp-d16), for
# build.real = "float", whose C has float literals only (f suffixes: no
# -fsingle-precision-constant needed) and -Wdouble-promotion (an error under -Werror) proves
# that no double arithmetic sneaks in.
TARGETS = {
    "cortex-m7": ("arm-none-eabi-gcc",
                  ("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard"), None),
    "cortex-m4f": ("arm-none-eabi-gcc",
                   ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard",
                    "-Wdouble-promotion"), "float"),
}
STACK_FLAGS = ("-fstack-usage", "-fcallgraph-info=su")     # GCC >= 10; no effect on the code
CROSS_FLAGS = ("-ffunction-sections", "-fdata-sections", *STACK_FLAGS)
_CI_NODE = re.compile(r'^node: \{ title: "([^"]+)" label: "([^"]*)"')
_CI_EDGE = re.compile(r'^edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_CI_BYTES = re.compile(r"\\n(\d+) bytes \(([a-z, ]+)\)")


SIZE_KEYS = ("code", "rodata", "data", "bss")


def _sections(size_tool: str, obj: Path) -> dict:
    """Bytes of an object by kind, from `size -A` (one line a section)."""
    res = subprocess.run([size_tool, "-A", str(obj)], capture_output=True, text=True, check=True)
    out = dict.fromkeys(SIZE_KEYS, 0)
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) != 3 or not parts[1].isdigit():
            continue
        sec = parts[0]
        kind = next((k for k, pre in (("code", ".text"), ("rodata", ".rodata"),
                                      ("data", ".data"), ("bss", ".bss"))
                     if sec == pre or sec.startswith(pre + ".")), None)
        if kind:
            out[kind] += int(parts[1])
    return out


def call_graph(ci_files: list[Path]) -> tuple[dict, dict, dict]:
    """(frame bytes, qualifier, callees) by function, from GCC's -fcallgraph-info=su files
    (VCG text). A function defined in none of them has no frame entry (a library call)."""
    frame, kind, calls = {}, {}, {}
    for path in ci_files:
        for line in path.read_text().splitlines():
            if m := _CI_NODE.match(line):
                if b := _CI_BYTES.search(m.group(2)):
                    frame[m.group(1)], kind[m.group(1)] = int(b.group(1)), b.group(2)
            elif m := _CI_EDGE.match(line):
                calls.setdefault(m.group(1), set()).add(m.group(2))
    return frame, kind, calls


def worst_stack(fn: str, frame: dict, calls: dict) -> tuple[int, list[str], set[str]]:
    """(bytes, deepest path, library functions reached) of the deepest call chain from fn. The
    generated code has no recursion (STYLE), so the graph is a DAG; a cycle raises."""
    memo: dict[str, tuple[int, list[str]]] = {}
    library: set[str] = set()

    def deepest(f: str, seen: tuple) -> tuple[int, list[str]]:
        if f in seen:
            raise RuntimeError(f"recursion in the call graph: {' -> '.join(seen + (f,))}")
        if f not in frame:
            library.add(f)
            return 0, []
        if f not in memo:
            best = max((deepest(g, seen + (f,)) for g in sorted(calls.get(f, ()))),
                       default=(0, []), key=lambda x: x[0])
            memo[f] = (frame[f] + best[0], [f] + best[1])
        return memo[f]

    total, path = deepest(fn, ())
    return total, path, library


def cross_build(directory: str | Path, target: str = "cortex-m7",
                build_dir: str | Path | None = None) -> dict:
    """Cross-compile NAME.c, NAME_casadi.c, NAME_traj.c for `target` (warnings are errors) and
    write build_dir/report.json (default DIR/build/<target>): sizes and NAME_step's stack."""
    if target not in TARGETS:
        raise SpecError(f"--target: {target!r} is not one of host, {', '.join(TARGETS)}")
    cc, machine, real = TARGETS[target]
    size_tool = cc.replace("-gcc", "-size")
    for tool in (cc, size_tool):
        if shutil.which(tool) is None:
            raise SpecError(f"--target {target}: {tool} not found (Debian: apt-get install "
                            f"gcc-arm-none-eabi)")
    src = Path(directory).resolve()
    man = read_manifest(src)
    name = man["name"]
    if real is not None and real_of(man) != real:
        raise SpecError(f"--target {target}: {directory} has build.real = "
                        f"\"{real_of(man)}\"; this FPU computes in {real}: generate it with "
                        f"--set 'build.real=\"{real}\"'")
    out = Path(build_dir) if build_dir is not None else src / BUILD_SUBDIR / target
    out.mkdir(parents=True, exist_ok=True)
    flags = [*CFLAGS, *machine, *CROSS_FLAGS]
    stems = library_stems(name)
    for stem in stems:
        # GCC >= 11 writes <stem>.su and <stem>.ci beside the -o output
        _run([cc, *flags, "-I", str(src), "-c", str(src / f"{stem}.c"), "-o",
              str(out / f"{stem}.o")])
    return write_report(out, target, name, cc, flags, stems, size_tool)


def library_stems(name: str) -> tuple[str, ...]:
    """The sources of the controller library (not the loop, not the role functions)."""
    return name, f"{name}_casadi", f"{name}_traj"


def _gcc(cc: str) -> bool:
    res = subprocess.run([cc, "--version"], capture_output=True, text=True)
    return res.returncode == 0 and "clang" not in res.stdout.lower()


def write_report(out: Path, target: str, name: str, cc: str, flags: list, stems: tuple,
                 size_tool: str) -> dict:
    """out/report.json of objects compiled with STACK_FLAGS: the bytes of each object by kind
    and the worst-case stack of NAME_step. Returned, with its "path"."""
    objects = {f"{s}.o": _sections(size_tool, out / f"{s}.o") for s in stems}
    frame, kind, calls = call_graph([out / f"{s}.ci" for s in stems])
    step = f"{name}_step"
    total, path, library = worst_stack(step, frame, calls)
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    report = {
        "target": target, "name": name, "compiler": version.splitlines()[0],
        "flags": " ".join(flags), "objects": objects,
        "total": {k: sum(o[k] for o in objects.values()) for k in SIZE_KEYS},
        "note": "bytes of the unlinked objects; code: .text, rodata: the constants (trajectory "
                "and table arrays among them), data + bss: writable globals (none expected: "
                "the state is the caller's)",
        "stack": {"function": step, "frame_bytes": frame[step],
                  "worst_case_bytes": total, "deepest_path": path,
                  "qualifiers": sorted({kind[f] for f in path}),
                  "library_calls_not_counted": sorted(library)},
    }
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    report["path"] = str(out / "report.json")
    return report


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", help="a directory written by `ahc generate-c`")
    p.add_argument("--build-dir", default=None,
                   help="where to put the objects (default DIR/build, DIR/build/TARGET)")
    p.add_argument("--cc", default="gcc", help="the C compiler of a host build (gcc or clang)")
    p.add_argument("--profile", default=None, choices=tuple(BUILD_PROFILES),
                   help="host build flags: portable (-O2) or native (-O3 -march=native "
                        "-ffp-contract=fast); default: the spec's build.profile")
    p.add_argument("--target", default="host", choices=("host", *TARGETS),
                   help="host (default): shared and static library and the loop program; "
                        "cortex-m7 (double FPU), cortex-m4f (single FPU, build.real = float): "
                        "cross-compile the library sources, report size and stack")


def command(args) -> int:
    if args.target != "host":
        report = cross_build(args.directory, args.target, args.build_dir)
        path = report.pop("path")
        print(json.dumps(report, indent=1))
        print(f"wrote {path}")
        return 0
    b = build(args.directory, args.build_dir, args.cc, profile=args.profile)
    print(f"built {b.shared}\n      {b.static}\n      {b.loop}")
    report = b.shared.parent / "report.json"
    if report.is_file():         # gcc: code size and NAME_step's stack
        rep = json.loads(report.read_text())
        print(f"      {report}: code {rep['total']['code']} bytes, {b.name}_step stack "
              f"{rep['stack']['worst_case_bytes']} bytes (worst case)")
    return 0


def source_hash(directory: str | Path) -> str:
    """sha256 over the generated files (names and contents), for build caching."""
    import hashlib
    h = hashlib.sha256()
    for p in sorted(Path(directory).iterdir()):
        if p.is_file():
            h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:20]


def cached_build(directory: str | Path, cache_root: str | Path, cc: str = "gcc",
                 sanitize: bool = False, profile: str | None = None) -> Built:
    """build() into cache_root/<name>-<hash>-<flavour>, reusing a finished earlier build of the
    same sources (parallel test workers share it; the finished build is renamed into place)."""
    import os
    import tempfile
    man = read_manifest(directory)
    name = man["name"]
    prof = profile or profile_of(man)
    key = f"{name}-{source_hash(directory)}-{cc}-{prof}{'-san' if sanitize else ''}"
    final = Path(cache_root) / key
    if not (final / f"lib{name}.so").is_file():
        Path(cache_root).mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=cache_root))
        build(directory, tmp, cc, sanitize, profile=prof)
        try:
            os.rename(tmp, final)
        except OSError:         # another worker finished first
            shutil.rmtree(tmp, ignore_errors=True)
    src = Path(directory).resolve()
    return Built(name, src, final / f"lib{name}.so", final / f"lib{name}.a", final / f"{name}_loop")
