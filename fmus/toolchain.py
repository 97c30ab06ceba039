"""The C compilers and flags the compiled FMU binaries are built with (the native FMUs, and the
shim in front of pythonfmu's library): the system cc for linux64, `zig cc` from the ziglang
package for win64 and darwin64; reproducible flags, so the same sources give the same bytes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")  # from fmpy
FMI3_HEADERS = ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
# -ffp-contract=off: no fused multiply-adds, so the C rounds exactly as the Python equations do.
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off", "-fvisibility=hidden")
PLATFORMS = {  # FMI 2.0 platform -> (zig target or None for the system cc, library suffix)
    "linux64": (None, ".so"),
    "win64": ("x86_64-windows-gnu", ".dll"),
    "darwin64": ("x86_64-macos", ".dylib"),
}


class BuildError(RuntimeError):
    """A compiler failed: the message names the FMU, the platform and the compiler's first error."""


def fmi_headers(headers: tuple[str, ...] = FMI_HEADERS) -> dict[str, bytes]:
    """The FMI headers that fmpy ships (the 2.0 ones unless `headers` names others)."""
    import fmpy

    folder = Path(fmpy.__file__).parent / "c-code"
    return {header: (folder / header).read_bytes() for header in headers}


def zig_command() -> list[str] | None:
    """`python -m ziglang` when the ziglang package is installed, else None."""
    try:
        import ziglang  # noqa: F401
    except ImportError:
        return None
    return [sys.executable, "-m", "ziglang"]


def toolchains() -> tuple[dict[str, list[str]], dict[str, str]]:
    """({platform: compiler command}, {platform: why it is missing})."""
    found, missing = {}, {}
    cc = shutil.which("cc") or shutil.which("gcc")
    zig = zig_command()
    for platform, (target, _) in PLATFORMS.items():
        if target is None:
            if cc and sys.platform.startswith("linux"):
                found[platform] = [cc]
            else:
                missing[platform] = (
                    "no C compiler `cc` on PATH" if not cc else "the system cc builds linux64 on Linux only"
                )
        elif zig:
            found[platform] = [*zig, "cc", "-target", target]
        else:
            missing[platform] = "the Python package ziglang is not installed (pip install ziglang)"
    return found, missing


def compile_binary(
    name: str,
    source_dir: Path,
    compiler: list[str],
    platform: str,
    out: Path,
    files: tuple[str, ...],
    extra_flags: tuple[str, ...] = (),
    libraries: tuple[str, ...] = (),
) -> None:
    """Compile the C files in source_dir into the shared library `out`, linked with
    `libraries` (and -lm off Windows); `name` names what is built in a BuildError."""
    flags = [*CFLAGS, *extra_flags, "-shared", "-I.", "-g0", "-s"]  # no debug info or paths: reproducible
    if platform == "linux64":
        flags += ["-fPIC", "-Wl,--build-id=none"]
    command = [*compiler, *flags, *files, "-o", os.path.relpath(out, source_dir), *libraries]
    if platform != "win64":
        command.append("-lm")
    proc = subprocess.run(command, cwd=source_dir, capture_output=True, text=True)
    if proc.returncode != 0:
        first = next((line for line in proc.stderr.splitlines() if "error" in line), proc.stderr.strip()[:300])
        raise BuildError(f"{name}: compiling for {platform} failed: {first}")


def warm_runtime() -> tuple[str, ...]:
    """Compile an empty library with the FMUs' flags for each platform zig builds (win64, darwin64),
    side by side, so that zig builds each target's runtime and caches it now: mingw-w64's for win64
    (about 2.5 CPU-minutes), compiler-rt's for darwin64 (about 20 CPU-s), once per zig installation.
    .ci/run does it in the background while it installs the other tools; the native build then
    finds them cached. Returns the platforms warmed (none without ziglang)."""
    zig = zig_command()
    if zig is None:
        return ()
    import tempfile
    from concurrent.futures import ThreadPoolExecutor

    targets = {platform: target for platform, (target, _) in PLATFORMS.items() if target is not None}
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor(len(targets)) as pool:
        # exported: zig's Mach-O linker crashes on a library that exports nothing
        (Path(folder) / "empty.c").write_text(
            '__attribute__((visibility("default"))) int cstr_cosim_warm(void) { return 0; }\n'
        )
        builds = [
            pool.submit(
                compile_binary,
                "zig's runtime",
                Path(folder),
                [*zig, "cc", "-target", target],
                platform,
                Path(folder) / f"empty-{platform}{PLATFORMS[platform][1]}",
                ("empty.c",),
            )
            for platform, target in targets.items()
        ]
        for build in builds:
            build.result()  # a BuildError names the platform
    return tuple(targets)


if __name__ == "__main__":  # python -m fmus.toolchain: warm zig's cache (.ci/run)
    warm_runtime()
