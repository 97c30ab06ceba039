"""Loading only what runs: the master unpacks an FMU's modelDescription.xml, resources/ and this
platform's binaries, not the other platforms' binaries nor sources/ (half of a fresh load), and
the archive limits still hold for the entries it leaves packed."""

import zipfile
from pathlib import Path

import pytest
from fmpy import platform

from fmus.archive import ArchiveError, extract
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import Component


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def test_a_component_unpacks_only_what_runs_here(native_dir, fmu_dir, tmp_path):
    native = Component("plant", native_dir / "CSTRPlant.fmu", tmp_path / "native")
    python = Component("plant", fmu_dir / "CSTRPlant.fmu", tmp_path / "python")
    try:
        assert {"sources/fmi2_cosim.c", "binaries/win64/CSTRPlant.dll"} <= set(
            zipfile.ZipFile(native_dir / "CSTRPlant.fmu").namelist()
        )
        assert _files(native.unzip_dir) == {"modelDescription.xml", f"binaries/{platform}/CSTRPlant.so"}
        unpacked = _files(python.unzip_dir)  # the whole linux64 folder (the shim loads its neighbour) and resources/
        assert f"binaries/{platform}/pythonfmu-export.so" in unpacked and "resources/slavemodule.txt" in unpacked
        assert not [f for f in unpacked if f.startswith("binaries/") and not f.startswith(f"binaries/{platform}/")]
        for c in (native, python):  # they run from what was unpacked
            c.fmu.setupExperiment(startTime=0.0)
            c.fmu.enterInitializationMode()
            c.fmu.exitInitializationMode()
            assert c.c_do_step(c.handle, 0.0, 0.001, 1) == 0
    finally:
        native.free()
        python.free()


def test_the_limits_hold_for_the_entries_left_packed(native_dir, tmp_path, monkeypatch):
    fmu = tmp_path / "CSTRPlant.fmu"
    with zipfile.ZipFile(native_dir / "CSTRPlant.fmu") as source, zipfile.ZipFile(fmu, "w") as target:
        for info in source.infolist():
            target.writestr(info, source.read(info))
        target.writestr("sources/../../escape.c", b"int x;\n")
    with pytest.raises(ArchiveError, match="'sources/../../escape.c', which escapes"):
        extract(fmu, tmp_path / "out", keep=lambda entry: entry == "modelDescription.xml")
    assert not (tmp_path / "out").exists()
    entries = len(zipfile.ZipFile(native_dir / "CSTRPlant.fmu").namelist())
    monkeypatch.setenv("CSTR_COSIM_ARCHIVE_MAX_ENTRIES", str(entries - 1))  # the sources count, unpacked or not
    with pytest.raises(ConfigError, match=f"{entries} entries, more than the limit of {entries - 1}"):
        Component("plant", native_dir / "CSTRPlant.fmu", tmp_path / "limited")
