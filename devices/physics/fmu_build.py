"""Build our source FMU (``devices/physics/fmu/``) into a binary FMI 2.0 CS FMU with fmpy.

The repository holds only the C sources and ``modelDescription.xml``; this module zips them,
compiles the platform binary with ``fmpy.build.build_platform_binary`` (CMake + the system C
compiler; ``-lm`` linked for ``exp``/``tanh``), re-zips with the binary and checks the result with
``fmpy.validate_fmu``. Results are cached by a hash of the sources, under
``$CONTINUUM_HIL_CACHE`` or ``~/.cache/continuum-hil``; binaries are never written to the repo.

    python -m devices.physics.fmu_build [--cache-dir DIR]     # prints the .fmu path
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import shutil
import sys
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path

from hil.errors import HilError

SOURCE_DIR = Path(__file__).resolve().parent / "fmu"
MODEL_IDENTIFIER = "SyringeChamber"
CMAKE_OPTIONS = {"CMAKE_C_STANDARD_LIBRARIES:STRING": "-lm"}


class FmuBuildError(HilError):
    """The source FMU could not be compiled or does not validate."""


def default_cache_dir() -> Path:
    """``$CONTINUUM_HIL_CACHE/fmu`` or ``~/.cache/continuum-hil/fmu``."""
    root = os.environ.get("CONTINUUM_HIL_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "continuum-hil"
    return base / "fmu"


def _source_files() -> list[Path]:
    return [SOURCE_DIR / "modelDescription.xml", *sorted((SOURCE_DIR / "sources").glob("*.c"))]


def source_hash() -> str:
    """Short SHA-256 of the FMU's sources (the cache key)."""
    h = hashlib.sha256()
    for f in _source_files():
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _zip_dir(src: Path, dest: Path) -> None:
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(src.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(src).as_posix())


@contextlib.contextmanager
def _fd_to(path: Path) -> Iterator[None]:
    """Send this process's stdout/stderr file descriptors (CMake's output) to ``path``."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(path, "wb") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def validate(fmu_path: str | Path) -> None:
    """Raise FmuBuildError listing fmpy.validate_fmu's problems, if any."""
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(fmu_path))
    if problems:
        raise FmuBuildError(f"{fmu_path}: fmpy.validate_fmu found: " + "; ".join(problems))


def build_fmu(cache_dir: str | Path | None = None, force: bool = False) -> Path:
    """Compile (or reuse) the actuator FMU; return the path of the validated ``.fmu``."""
    from fmpy.build import build_platform_binary

    out_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = out_dir / source_hash() / f"{MODEL_IDENTIFIER}.fmu"
    if target.exists() and not force:
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        unzip = Path(tmp) / "fmu"
        (unzip / "sources").mkdir(parents=True)
        shutil.copy2(SOURCE_DIR / "modelDescription.xml", unzip / "modelDescription.xml")
        for f in _source_files()[1:]:
            shutil.copy2(f, unzip / "sources" / f.name)
        build = Path(tmp) / "build"
        build.mkdir()
        log = Path(tmp) / "build.log"
        try:
            with _fd_to(log):
                build_platform_binary(unzip, build_dir=build, cmake_options=dict(CMAKE_OPTIONS))
        except Exception as exc:  # CMake / compiler failures come as several exception types
            tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
            raise FmuBuildError(f"compiling the {MODEL_IDENTIFIER} FMU failed (needs cmake and "
                                f"a C compiler): {exc}\n{tail}") from exc
        staged = Path(tmp) / f"{MODEL_IDENTIFIER}.fmu"
        _zip_dir(unzip, staged)
        validate(staged)
        os.replace(staged, target)
    return target


def main(argv: list[str]) -> int:
    """CLI: build the FMU and print its path."""
    ap = argparse.ArgumentParser(prog="python -m devices.physics.fmu_build")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    try:
        print(build_fmu(args.cache_dir, args.force), flush=True)
    except FmuBuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
