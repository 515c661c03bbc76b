"""`ahc build DIR`: compile a generated directory with gcc (or clang): C99, -pedantic -Wall
-Wextra -Werror -O2, never fast-math. Produces lib<NAME>.so (for ctypes), lib<NAME>.a and the
loop executable in DIR/build (or another build directory). The generated Makefile and
CMakeLists.txt do the same for users; this module needs neither make nor cmake."""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from codegen.errors import SpecError

CFLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2")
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


def _run(cmd: list[str]) -> None:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0 or res.stderr.strip():
        raise RuntimeError(f"{' '.join(cmd)}\n{res.stderr}{res.stdout}")


def build(directory: str | Path, build_dir: str | Path | None = None, cc: str = "gcc",
          sanitize: bool = False, extra: tuple = ()) -> Built:
    """Compile the sources of a generated directory; a warning is an error (also on stderr)."""
    src = Path(directory).resolve()
    name = read_manifest(src)["name"]
    out = Path(build_dir) if build_dir is not None else src / "build"
    out.mkdir(parents=True, exist_ok=True)
    if shutil.which(cc) is None:
        raise SpecError(f"compiler {cc!r} not found")
    flags = list(CFLAGS) + (list(SANITIZE) if sanitize else []) + list(extra)
    objs = []
    for stem in (name, f"{name}_casadi", f"{name}_traj"):
        obj = out / f"{stem}.o"
        _run([cc, *flags, "-fPIC", "-I", str(src), "-c", str(src / f"{stem}.c"), "-o", str(obj)])
        objs.append(str(obj))
    shared, static, loop = out / f"lib{name}.so", out / f"lib{name}.a", out / f"{name}_loop"
    _run([cc, *flags, "-shared", "-o", str(shared), *objs, "-lm"])
    static.unlink(missing_ok=True)
    _run(["ar", "rcs", str(static), *objs])
    _run([cc, *flags, "-I", str(src), "-o", str(loop), str(src / f"{name}_loop.c"),
          str(src / f"{name}_hal_host.c"), str(static), "-lm"])
    return Built(name, src, shared, static, loop)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", help="a directory written by `ahc generate-c`")
    p.add_argument("--build-dir", default=None, help="where to put the objects (default DIR/build)")
    p.add_argument("--cc", default="gcc", help="the C compiler (gcc or clang)")


def command(args) -> int:
    b = build(args.directory, args.build_dir, args.cc)
    print(f"built {b.shared}\n      {b.static}\n      {b.loop}")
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
                 sanitize: bool = False) -> Built:
    """build() into cache_root/<name>-<hash>-<flavour>, reusing a finished earlier build of the
    same sources (parallel test workers share it; the finished build is renamed into place)."""
    import os
    import tempfile
    name = read_manifest(directory)["name"]
    key = f"{name}-{source_hash(directory)}-{cc}{'-san' if sanitize else ''}"
    final = Path(cache_root) / key
    if not (final / f"lib{name}.so").is_file():
        Path(cache_root).mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=cache_root))
        build(directory, tmp, cc, sanitize)
        try:
            os.rename(tmp, final)
        except OSError:         # another worker finished first
            shutil.rmtree(tmp, ignore_errors=True)
    src = Path(directory).resolve()
    return Built(name, src, final / f"lib{name}.so", final / f"lib{name}.a", final / f"{name}_loop")
