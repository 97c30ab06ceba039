"""Hostile archives: zip bombs, too many entries and lying headers are refused before (or while)
anything is unpacked, wherever the suite unpacks an FMU or an SSP, with one line naming the
archive, the entry and the limit, and nothing left behind. The archives are made here with
zipfile (a bomb is megabytes of zeros that deflate to kilobytes) and patched in their bytes."""

import filecmp
import os
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmus.archive import DEFAULT_MAX_BYTES, DEFAULT_MAX_ENTRIES, MAX_BYTES_VARIABLE, ArchiveError, extract, read_entries

BOMB = 4 << 20  # 4 MiB of zeros: about 4 kB deflated
LOWERED = str(2 << 20)  # a 2 MiB limit: our FMUs unpack to 0.7 MB
HUGE = DEFAULT_MAX_BYTES + (1 << 28)  # declared only, never written: 1.25 GiB


def _with_entries(source: Path, target: Path, extra: dict[str, bytes]) -> Path:
    """A copy of the archive at source with extra entries, deflated."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as copy:
        for info in original.infolist():
            copy.writestr(info, original.read(info))
        for name, data in extra.items():
            copy.writestr(name, data)
    return target


def _declare(path: Path, entry: str, size: int) -> Path:
    """Patch the uncompressed size that the local and the central header of entry declare."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        local = archive.getinfo(entry).header_offset
    assert data[local : local + 4] == b"PK\x03\x04"
    struct.pack_into("<I", data, local + 22, size)
    struct.pack_into("<I", data, _central_header(data, entry) + 24, size)
    path.write_bytes(bytes(data))
    with zipfile.ZipFile(path) as archive:
        assert archive.getinfo(entry).file_size == size
    return path


def _central_header(data: bytes, entry: str) -> int:
    """Where the central directory's header of entry starts."""
    at = data.find(b"PK\x01\x02")
    while data[at + 46 : at + 46 + len(entry)] != entry.encode():
        at = data.find(b"PK\x01\x02", at + 1)
        assert at >= 0, entry
    return at


def _bomb(source: Path, target: Path) -> Path:
    return _with_entries(source, target, {"resources/zeros.bin": bytes(BOMB)})


def _declared_huge(source: Path, target: Path) -> Path:
    return _declare(_with_entries(source, target, {"resources/zeros.bin": bytes(1000)}), "resources/zeros.bin", HUGE)


def _many(source: Path, target: Path) -> Path:
    return _with_entries(source, target, {f"resources/many/{k}.txt": b"" for k in range(DEFAULT_MAX_ENTRIES)})


def _lying(source: Path, target: Path) -> Path:
    return _declare(_bomb(source, target), "resources/zeros.bin", 1000)


# name -> (make the archive, environment, words the one line must hold)
HOSTILE = {
    "bomb": (_bomb, {MAX_BYTES_VARIABLE: LOWERED}, ["'resources/zeros.bin'", f"limit of {LOWERED}"]),
    "declared over 1 GiB": (
        _declared_huge,
        {},
        ["'resources/zeros.bin'", f"{HUGE} bytes", f"limit of {DEFAULT_MAX_BYTES}"],
    ),
    "too many entries": (
        _many,
        {},
        ["{entries} entries", "'resources/many/", f"limit of {DEFAULT_MAX_ENTRIES}"],
    ),
    "lying header": (_lying, {}, ["'resources/zeros.bin'", "more than the 1000 bytes", "lying header"]),
}


# --- fmus.archive itself --------------------------------------------------------------------


def test_extract_gives_what_fmpy_extract_gives(fmu_dir, tmp_path):
    from fmpy import extract as fmpy_extract

    ours = extract(fmu_dir / "CSTRPlant.fmu", tmp_path / "ours")
    theirs = Path(fmpy_extract(str(fmu_dir / "CSTRPlant.fmu"), unzipdir=str(tmp_path / "fmpy")))
    files = sorted(p.relative_to(theirs) for p in theirs.rglob("*"))
    assert files and sorted(p.relative_to(ours) for p in ours.rglob("*")) == files
    match, mismatch, errors = filecmp.cmpfiles(
        ours, theirs, [str(f) for f in files if (theirs / f).is_file()], shallow=False
    )
    with zipfile.ZipFile(fmu_dir / "CSTRPlant.fmu") as archive:
        entries = [name for name in archive.namelist() if not name.endswith("/")]
    assert not mismatch and not errors and len(match) == len(entries) > 10


def _expected(words: list[str], archive: Path) -> list[str]:
    """The words with {entries} as the archive's entry count (the FMU's own and the added ones)."""
    with zipfile.ZipFile(archive) as made:
        return [w.replace("{entries}", str(len(made.namelist()))) for w in words]


@pytest.mark.parametrize("name", list(HOSTILE))
def test_a_hostile_archive_is_refused_and_nothing_is_left(fmu_dir, tmp_path, monkeypatch, name):
    make, environment, words = HOSTILE[name]
    for variable, value in environment.items():
        monkeypatch.setenv(variable, value)
    archive = make(fmu_dir / "CSTRPlant.fmu", tmp_path / "CSTRPlant.fmu")
    with pytest.raises(ArchiveError) as error:
        extract(archive, tmp_path / "unpacked")
    message = str(error.value)
    words = _expected(words, archive)
    assert str(archive) in message and all(w in message for w in words), message
    assert "\n" not in message
    assert not (tmp_path / "unpacked").exists()
    with pytest.raises(ArchiveError):
        read_entries(archive)


def test_an_entry_whose_data_fails_its_crc_is_refused_by_name(fmu_dir, tmp_path):
    archive = _bomb(fmu_dir / "CSTRPlant.fmu", tmp_path / "CSTRPlant.fmu")
    data = bytearray(archive.read_bytes())
    with zipfile.ZipFile(archive) as original:
        local = original.getinfo("resources/zeros.bin").header_offset
    data[local + 14] ^= 0xFF  # the CRC-32 the local header declares; zipfile checks the central one
    data[_central_header(data, "resources/zeros.bin") + 16] ^= 0xFF
    archive.write_bytes(bytes(data))
    with pytest.raises(ArchiveError, match="entry 'resources/zeros.bin' cannot be unpacked: Bad CRC-32"):
        extract(archive, tmp_path / "unpacked")
    assert not (tmp_path / "unpacked").exists()


def test_the_limits_are_keyword_arguments_and_the_environment(fmu_dir, tmp_path, monkeypatch):
    archive = _bomb(fmu_dir / "CSTRPlant.fmu", tmp_path / "CSTRPlant.fmu")
    assert len(read_entries(archive)["resources/zeros.bin"]) == BOMB  # within the default 1 GiB
    with pytest.raises(ArchiveError, match=f"limit of {BOMB}"):
        read_entries(archive, max_bytes=BOMB)
    with pytest.raises(ArchiveError, match="limit of 10 "):
        read_entries(archive, max_entries=10)
    monkeypatch.setenv(MAX_BYTES_VARIABLE, "lots")
    with pytest.raises(ArchiveError, match=f"{MAX_BYTES_VARIABLE}='lots' must be a positive whole number"):
        read_entries(archive)


# --- through the command --------------------------------------------------------------------


def _orchestrator(*args, cwd: Path, environment: dict[str, str]) -> subprocess.CompletedProcess:
    """The command with a scratch TMPDIR of its own, so that whatever it leaves there is seen."""
    scratch = cwd / "scratch"
    scratch.mkdir(exist_ok=True)
    env = {**os.environ, **environment, "TMPDIR": str(scratch)}
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, capture_output=True, text=True, env=env
    )


def _assert_refused(run: subprocess.CompletedProcess, cwd: Path, words: list[str]) -> str:
    assert run.returncode == 2, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr, run.stderr
    assert all(w in run.stderr for w in words), run.stderr
    assert not (cwd / "out").exists()
    return run.stderr


@pytest.mark.parametrize("name", list(HOSTILE))
def test_simulate_refuses_a_hostile_fmu(fmu_dir, tmp_path, name):
    make, environment, words = HOSTILE[name]
    hostile = tmp_path / "fmus"
    shutil.copytree(fmu_dir, hostile)
    make(fmu_dir / "CSTRPlant.fmu", hostile / "CSTRPlant.fmu")
    run = _orchestrator(
        "simulate", "--fmu-dir", str(hostile), "--stop", "1", "--out", "out", cwd=tmp_path, environment=environment
    )
    expected = _expected(words, hostile / "CSTRPlant.fmu")
    _assert_refused(run, tmp_path, ["component plant", str(hostile / "CSTRPlant.fmu"), *expected])
    assert not list((tmp_path / "scratch").iterdir())  # no extracted FMU left behind


@pytest.fixture(scope="module")
def ssp(fmu_dir, tmp_path_factory) -> Path:
    from orchestrator.interop.ssp_export import export_ssp
    from orchestrator.systems import builtin_system

    return export_ssp(builtin_system("fl", fmu_dir=fmu_dir), tmp_path_factory.mktemp("ssp") / "loop.ssp")


def _with_fmu(ssp: Path, target: Path, member: str, make) -> Path:
    """A copy of the SSP whose FMU `member` is replaced by make(original FMU, copy)."""
    work = target.parent / "work"
    work.mkdir()
    with zipfile.ZipFile(ssp) as archive:
        entries = {info.filename: archive.read(info) for info in archive.infolist()}
    (work / "original.fmu").write_bytes(entries[member])
    entries[member] = make(work / "original.fmu", work / "hostile.fmu").read_bytes()
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as out:
        for name, data in entries.items():
            out.writestr(name, data)
    return target


def test_an_ssp_bomb_is_refused(ssp, tmp_path):
    archive = _bomb(ssp, tmp_path / "loop.ssp")
    run = _orchestrator(
        "simulate", "--config", "loop.ssp", "--out", "out", cwd=tmp_path, environment={MAX_BYTES_VARIABLE: LOWERED}
    )
    _assert_refused(run, tmp_path, [str(archive.name), "'resources/zeros.bin'", f"limit of {LOWERED}"])
    assert not list((tmp_path / "scratch").iterdir())


def test_an_ssp_with_too_many_entries_is_refused(ssp, tmp_path):
    _many(ssp, tmp_path / "loop.ssp")
    run = _orchestrator("simulate", "--config", "loop.ssp", "--out", "out", cwd=tmp_path, environment={})
    _assert_refused(run, tmp_path, ["loop.ssp", "'resources/many/", f"limit of {DEFAULT_MAX_ENTRIES}"])
    assert not list((tmp_path / "scratch").iterdir())


def test_an_ssp_whose_fmu_declares_over_1_gib_is_refused_before_any_fmu_is_written(ssp, tmp_path):
    _with_fmu(ssp, tmp_path / "loop.ssp", "resources/CSTRPlant.fmu", _declared_huge)
    run = _orchestrator("simulate", "--config", "loop.ssp", "--out", "out", cwd=tmp_path, environment={})
    _assert_refused(
        run, tmp_path, ["loop.ssp: resources/CSTRPlant.fmu:", "'resources/zeros.bin'", f"limit of {DEFAULT_MAX_BYTES}"]
    )
    assert not list((tmp_path / "scratch").iterdir())


def test_an_ssp_whose_fmu_has_a_lying_header_is_refused_while_unpacking_it(ssp, tmp_path):
    _with_fmu(ssp, tmp_path / "loop.ssp", "resources/CSTRPlant.fmu", _lying)
    run = _orchestrator("simulate", "--config", "loop.ssp", "--out", "out", cwd=tmp_path, environment={})
    _assert_refused(run, tmp_path, ["component plant", "CSTRPlant.fmu", "'resources/zeros.bin'", "lying header"])
    # The archive's FMUs stay as files in its cache folder; nothing unpacked from them is left.
    left = [p for p in (tmp_path / "scratch").rglob("*") if p.is_file()]
    assert left and all(p.suffix == ".fmu" and "cstr_cosim_ssp_" in str(p) for p in left), left


def test_the_dask_worker_plugin_refuses_a_hostile_fmu(fmu_dir, tmp_path, monkeypatch):
    """A real LocalCluster worker process loads the FMU set through the plugin: refused there,
    and the error reaches the client as the one-line ConfigError."""
    from distributed import LocalCluster

    from orchestrator.cluster import connect, run_on_dask
    from orchestrator.context import RunContext
    from orchestrator.cosim.errors import ConfigError

    hostile = tmp_path / "fmus"
    shutil.copytree(fmu_dir, hostile)
    _declared_huge(fmu_dir / "CSTRPlant.fmu", hostile / "CSTRPlant.fmu")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))  # the worker process inherits it
    with (
        LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        pytest.raises(ConfigError) as error,
    ):
        address = cluster.scheduler_address
        next(run_on_dask(connect(address, timeout=30.0), address, RunContext.of(hostile), [[{}]], worker_wait=5.0))
    message = str(error.value)
    assert "\n" not in message and "component plant" in message and "'resources/zeros.bin'" in message, message
    assert f"limit of {DEFAULT_MAX_BYTES}" in message
    assert not list(scratch.glob("cstr_cosim_*"))
