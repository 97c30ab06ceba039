"""The built-in studies reproduce the paper's loop results bit for bit.

The digests below were recorded on the base commit of the study work (657ff78, before the
study existed) by running this file as a script: `python tests/test_study_builtin.py FMU_DIR`.
Each is the SHA-256 of a command's outputs with what may differ between runs left out (wall
times, FMU GUIDs, folders, the settings record, which the study adds keys to): simulate's
result.csv and metrics, a small tune's tune.json results, convergence.csv and evaluations.csv,
and a small campaign's runs.csv and summary.json. RECORDS are the same for every file a smaller
tune and campaign write, whole (`python tests/test_study_builtin.py FMU_DIR --records`), recorded on
9b3e040 before the tune's and campaign's records were typed. The native and the pythonfmu FMUs give
the same samples to the bit (docs/fmus.md, "Native FMUs"), so the native ones serve here.
The tune.json digests leave the certificate out (issue 26 made it a proof, tests/test_certificate_proof.py
checks it); they were recorded again that way on 9b3e040, where every other digest was as here.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

# The results of tune.json compared (its settings record, timings and folders are left out).
TUNE_KEYS = (
    "best",
    "J",
    "terms",
    "evaluations",
    "iterations",
    "failed_runs",
    "violation",
    "requirements",
    "feasible",
    "space",
    "observer",
    "poles",
    "at_bounds",
)
BASELINE = {
    "simulate fl result.csv": "1dceb1a9cc756e5dea0ee5de115bfd6382398c2f1af0db775ac0b9589d9260f2",
    "simulate fl metrics": "f627533450c21efb6cccfa3799c344982ac5bee67cba14ffe2d0748700d2511d",
    "simulate ehgo result.csv": "d8c5e1448a7120c95da5904ad486661ce5a66b70ccc2d2b37aa3a538900f28bf",
    "simulate ehgo metrics": "591604667fc8d332d9fd6f46d3eae9a7e94dbbec3f9aa7db8e4d921c893bafb9",
    "simulate pid result.csv": "52f008039bc41785d6f1cee736f3ab49236e0f21df59c6a046a480a8c4f6fc61",
    "simulate pid metrics": "c033adeb4c7062a084df746294f8c69ae46198d701300d28a7c6bf2bced2adba",
    "tune fl tune.json": "7bfc7674675c0f37e066c8d723649181e950d4079dd00659bc2fd44417907308",
    "tune fl fine_step": "0bba1aa7158e5d83b756c10d5098934104b03890a0351f65565d93b1855700c6",
    "tune fl convergence.csv": "2fe884002f8e650b12d39d9ae2db12916731cd8c60f146bca4c0471169d5cc01",
    "tune fl evaluations.csv": "59bd412065bcb5076221977a86859110be8bcda136824ce460f7c4246bcaceb7",
    "tune pid tune.json": "52a54d1769170d02d3abcfb4551ed2ab4ce5d69d59242999c897b4ec64bedafd",
    "tune pid fine_step": "636d2060612bddd47490016970f778c1086226b08860f025df564e889715548c",
    "tune pid convergence.csv": "598af88ccd70bd01dbb84c936a5839c912812abd1dc3cdc9ae3a6879c00b73c0",
    "tune pid evaluations.csv": "7af41226cd28a364733e63134911c4143bf53f0714ef3a7e0c7a4d7e7f5701cf",
    "campaign runs.csv": "c12db9ee497c82f25f19d1b4cfefacca5de389d438a511d88025ce890c0b248f",
    "campaign summary": "97cdf82eecc7008059f10d1a478bbb62754495edb110b71713c36671e5948055",
}

# Recorded on 9b3e040 (before the engine was split by role, issue 25): the pythonfmu FMUs' and
# the native FMUs' outputs of every command on a small budget, the Python loop's and Jacobi's,
# and the archives export-ssp and export-fmu write (their descriptions, GUIDs left out: a GUID
# names the FMUs' sources, which may change without changing what they compute).
EXPORTS = {
    "pythonfmu simulate compiled result.csv": "ddd585a9f7d26846433cf3152a92e4b419412c3ebd47b6295a683220a76c0d7d",
    "pythonfmu simulate compiled metrics": "572642e1df5c9cc4fb440ed22d710d309965e7a9b80849c073bde267fe4d8210",
    "pythonfmu simulate python result.csv": "ddd585a9f7d26846433cf3152a92e4b419412c3ebd47b6295a683220a76c0d7d",
    "pythonfmu simulate python metrics": "572642e1df5c9cc4fb440ed22d710d309965e7a9b80849c073bde267fe4d8210",
    "pythonfmu simulate jacobi result.csv": "4f4bb435746ab595e607f48938b4233039b1b49441511a24e786dc7be77b20b4",
    "pythonfmu simulate jacobi metrics": "d5a0a45d82a01c17b8f8c0a21836e97648397ff03b395065bafc9fa2859404e1",
    "pythonfmu tune tune.json": "5c1cc141139d9f74ebc573ea1035dd88d947b1d4f276d1730c476adbe130b6d6",
    "pythonfmu campaign runs.csv": "072f513ff51ac89fb1494c4ee8ca9e093364065a4ed0e6533a3dda58bb49e93d",
    "pythonfmu export-ssp": "d60cf491fd5e9c84cfaaf197663ce5b402936266932ba1e78d439011c0db65aa",
    "pythonfmu export-fmu": "57774d76c4e928bd05de281e051837daeec3bf24b0e931c7db26827e737115df",
    "native simulate compiled result.csv": "ddd585a9f7d26846433cf3152a92e4b419412c3ebd47b6295a683220a76c0d7d",
    "native simulate compiled metrics": "572642e1df5c9cc4fb440ed22d710d309965e7a9b80849c073bde267fe4d8210",
    "native simulate python result.csv": "ddd585a9f7d26846433cf3152a92e4b419412c3ebd47b6295a683220a76c0d7d",
    "native simulate python metrics": "572642e1df5c9cc4fb440ed22d710d309965e7a9b80849c073bde267fe4d8210",
    "native simulate jacobi result.csv": "4f4bb435746ab595e607f48938b4233039b1b49441511a24e786dc7be77b20b4",
    "native simulate jacobi metrics": "d5a0a45d82a01c17b8f8c0a21836e97648397ff03b395065bafc9fa2859404e1",
    "native tune tune.json": "5c1cc141139d9f74ebc573ea1035dd88d947b1d4f276d1730c476adbe130b6d6",
    "native campaign runs.csv": "072f513ff51ac89fb1494c4ee8ca9e093364065a4ed0e6533a3dda58bb49e93d",
    "native export-ssp": "d60cf491fd5e9c84cfaaf197663ce5b402936266932ba1e78d439011c0db65aa",
    "native export-fmu": "57774d76c4e928bd05de281e051837daeec3bf24b0e931c7db26827e737115df",
}


def orchestrator(*args: str) -> None:
    """One command, in this process (the recording runs them all in one interpreter)."""
    from orchestrator.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        code = main(list(args))
    assert code == 0, f"orchestrator {' '.join(args)}: exit {code}"


def _sha(data: object) -> str:
    text = data if isinstance(data, str) else json.dumps(data, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _csv_without(path: Path, dropped: set[str]) -> str:
    rows = list(csv.reader(path.open()))
    keep = [k for k, name in enumerate(rows[0]) if name not in dropped]
    out = io.StringIO()
    csv.writer(out).writerows([[row[k] for k in keep] for row in rows])
    return out.getvalue()


def outputs(fmu_dir: Path, work: Path, figures: bool = True) -> dict[str, str]:
    """The digests of the Quickstart's main commands on a reduced budget, run in `work`; without
    `figures` with --no-figures and --no-report (no digest reads them: CPU saved; the baseline was
    recorded on the base commit with the figures and the report patched out, before these flags)."""
    bare = [] if figures else ["--no-figures"]
    fmus = ["--fmu-dir", str(fmu_dir)]
    digests = {}
    for controller in ("fl", "ehgo", "pid"):
        out = work / f"sim-{controller}"
        orchestrator("simulate", *fmus, "--controller", controller, "--stop", "2", *bare, "--out", str(out))
        digests[f"simulate {controller} result.csv"] = _sha((out / "result.csv").read_text())
        digests[f"simulate {controller} metrics"] = _sha(json.loads((out / "metrics.json").read_text())["metrics"])
    (work / "tune.toml").write_text("[tune]\nstop = 2.0\n")
    tunes = []
    for controller in ("fl", "pid"):
        out = work / f"tune-{controller}"
        orchestrator(
            "tune", *fmus, "--config", str(work / "tune.toml"), "--controller", controller, "--wolves", "4",
            "--iterations", "2", "--workers", "1", *bare, "--out", str(out),
        )  # fmt: skip
        tuned = json.loads((out / "tune.json").read_text())
        digests[f"tune {controller} tune.json"] = _sha({k: tuned[k] for k in TUNE_KEYS})
        fine = {k: tuned["fine_step"][k] for k in ("step", "status", "J", "terms", "metrics")}
        digests[f"tune {controller} fine_step"] = _sha(fine)
        digests[f"tune {controller} convergence.csv"] = _sha((out / "convergence.csv").read_text())
        digests[f"tune {controller} evaluations.csv"] = _sha(_csv_without(out / "evaluations.csv", {"wall_time_s"}))
        tunes += ["--tune", str(out / "tune.json")]
    (work / "campaign.toml").write_text("[campaign]\nstop = 2.0\n")
    out = work / "campaign"
    orchestrator(
        "campaign", *fmus, "--config", str(work / "campaign.toml"), *tunes[:2], "--runs", "2", "--workers", "1",
        *(["--no-report"] if bare else []), "--out", str(out),
    )  # fmt: skip
    digests["campaign runs.csv"] = _sha(
        _csv_without(out / "runs.csv", {"wall_time_s", "stepping_time_s", "real_time_factor", "campaign"})
    )
    summary = json.loads((out / "summary.json").read_text())
    for entry in summary["controllers"].values():
        for cost in ("wall_time_s", "stepping_time_s", "real_time_factor"):
            entry["metrics"].pop(cost, None)
        entry.pop("failed_share_ci", None)  # ADDED
    digests["campaign summary"] = _sha(summary["controllers"])
    return digests


# What differs between two runs of the same command: times, the FMUs' GUIDs (of their sources),
# folders and the campaign's id (a hash of its settings, which hold the tune.json paths).
VARYING = {
    "wall_time_s",
    "stepping_time_s",
    "real_time_factor",
    "evaluations_per_s",
    "wall_time_saved_s_estimate",
    "elapsed_s",
    "fmu_guids",
    "folder",
}
VARYING |= {"campaign", "campaign_id"}
ADDED = {"failed_share_ci", "share_met_ci", "confidence"}  # since the recording (tests/test_validation.py)
# The certificate became a proof after the recording (issue 26): tests/test_certificate_proof.py checks it.
ADDED |= {"certificate"}
RECORDS = {
    "tune-worst tune.json": "b2e99f131d8bdcb236f14c475b94b33d06ccd0f3c4b7d5098f6b6299efc47e92",
    "tune-worst iterations.jsonl": "0448eb5402ac18585522c63ec9d510977da545c66690e48128126ac6a551c5ed",
    "tune-worst checkpoint.json": "18d170973d17fb25325de0822580b2a0c66a8c39e4ee2bac6b6238fc16d2b4a0",
    "tune-worst evaluations.csv": "5c40b937c8eedeac8a3f3601d14d0c47058c402c5d591ea516176e6b3fc6fbfd",
    "tune-worst convergence.csv": "dd4007c8d595694d07f64cc000f25f6db9890fbff67eb3c9c9efdf7a90e3a446",
    "tune-effective tune.json": "854ac2f09c13ec03c1108c9e81edbcee81a208699394614a4c9e8d5ed79f29c2",
    "tune-effective iterations.jsonl": "863ecb46335ba03ced6c862e09261158bc86ee6df5cb513d5a95f7007ea223f9",
    "tune-effective checkpoint.json": "5d0138f9cb3af987d1b618437c7e99cf2b683fc9e3c4e20d554576bcc0f15060",
    "tune-effective evaluations.csv": "b65583ac751f5ef655d3b3c6347049824945ce5e8eede6cb580df1aee9d14afc",
    "tune-effective convergence.csv": "0152174b45a6ca632478c028526ab4e7d3c6af53916d23587b393c5920bdf351",
    "campaign runs.csv": "0d0c418f4a6ffd424711027e4053b33bf0887986eb6b7a0de82b128f53e8c6f7",
    "campaign summary.json": "238ab97a91e596304eab3c3fdac19609b683dc4d9c9b4d59870d63c5da0b12ed",
}


def _steady(data: object) -> object:
    """JSON data without what differs between two runs of the same command (VARYING's keys) and
    what was added since the recording (ADDED's)."""
    if isinstance(data, dict):
        return {k: _steady(v) for k, v in data.items() if k not in VARYING | ADDED}
    return [_steady(v) for v in data] if isinstance(data, list) else data


def records(fmu_dir: Path, work: Path) -> dict[str, str]:
    """The digests of every file a small tune and campaign write, whole but for VARYING, run in
    `work` with relative folders: a worst-case tune with requirements, one in the effective space,
    and a campaign of both tunes' designs (the requirements the tunes carry)."""
    os.chdir(work)
    fmus = ["--fmu-dir", str(fmu_dir)]
    Path("worst.toml").write_text(
        '[tune]\nstop = 2.0\nrobust = "worst"\nscenarios = [{Da = 0.06, b = 7.5, gamma = 18.0}, {Da = 0.08}]\n'
        "[tune.requirements]\npeak_abs_u = 30\nmax_abs_e_after_2s = 0.5\n"
    )
    Path("effective.toml").write_text('[tune]\nstop = 2.0\nspace = "effective"\n')
    budget = ["--wolves", "4", "--iterations", "2", "--workers", "1", "--no-figures"]
    for name in ("worst", "effective"):
        orchestrator("tune", *fmus, "--config", f"{name}.toml", *budget, "--out", f"tune-{name}")
    Path("campaign.toml").write_text('[campaign]\nstop = 2.0\nsampler = "lhs"\n')
    tunes = ["--tune", "tune-worst/tune.json", "--tune", "tune-effective/tune.json"]
    orchestrator("campaign", *fmus, "--config", "campaign.toml", *tunes, "--runs", "2", "--workers", "1",
                 "--no-report", "--out", "campaign")  # fmt: skip
    digests = {}
    for key in RECORDS:
        folder, name = key.split()
        path = work / folder / name
        if name.endswith(".csv"):
            text = _csv_without(path, VARYING)
        elif name.endswith(".jsonl"):
            text = json.dumps([_steady(json.loads(line)) for line in path.read_text().splitlines()])
        else:
            text = json.dumps(_steady(json.loads(path.read_text())))  # in the file's order of keys
        digests[key] = _sha(text.replace(str(work), "WORK"))  # the tunes' paths in the campaign's settings
    return digests


def test_a_small_tune_and_campaign_write_the_files_they_wrote_before(native_dir, tmp_path):
    """tune.json, the history (iterations.jsonl, checkpoint.json, the CSVs), runs.csv and
    summary.json, whole but for times, GUIDs and folders, as recorded on 9b3e040 before the
    application layer's records were typed."""
    _matches_the_recording(RECORDS, str(native_dir), "--records", cwd=tmp_path)


_GUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}|_[0-9a-f]{12}\.py")


def _archive(path: Path, names: tuple[str, ...]) -> str:
    """The digest of an archive's text entries `names` (every .ssv too), GUIDs left out."""
    with zipfile.ZipFile(path) as archive:
        wanted = [n for n in archive.namelist() if n in names or n.endswith(".ssv")]
        return _sha({n: _GUID.sub("GUID", archive.read(n).decode()) for n in sorted(wanted)})


def export_outputs(folders: dict[str, Path], work: Path) -> dict[str, str]:
    """The digests of simulate (both steppers, both couplings), tune, campaign, export-ssp and
    export-fmu on the pythonfmu and the native FMUs, on a budget of half a second."""
    digests = {}
    (work / "tune.toml").write_text("[tune]\nstop = 0.5\n")
    (work / "campaign.toml").write_text("[campaign]\nstop = 0.5\n")
    for label, folder in folders.items():
        fmus = ["--fmu-dir", str(folder)]
        runs = {"compiled": [], "python": ["--stepper", "python"], "jacobi": ["--algorithm", "jacobi"]}
        for run, flags in runs.items():
            out = work / f"{label}-sim-{run}"
            orchestrator("simulate", *fmus, "--stop", "0.5", "--no-figures", *flags, "--out", str(out))
            digests[f"{label} simulate {run} result.csv"] = _sha((out / "result.csv").read_text())
            digests[f"{label} simulate {run} metrics"] = _sha(json.loads((out / "metrics.json").read_text())["metrics"])
        out = work / f"{label}-tune"
        orchestrator(
            "tune", *fmus, "--config", str(work / "tune.toml"), "--wolves", "4", "--iterations", "1",
            "--workers", "1", "--no-figures", "--out", str(out),
        )  # fmt: skip
        tuned = json.loads((out / "tune.json").read_text())
        digests[f"{label} tune tune.json"] = _sha({k: tuned[k] for k in TUNE_KEYS})
        campaign = work / f"{label}-campaign"
        orchestrator(
            "campaign", *fmus, "--config", str(work / "campaign.toml"), "--tune", str(out / "tune.json"),
            "--runs", "2", "--workers", "1", "--no-report", "--out", str(campaign),
        )  # fmt: skip
        digests[f"{label} campaign runs.csv"] = _sha(
            _csv_without(campaign / "runs.csv", {"wall_time_s", "stepping_time_s", "real_time_factor", "campaign"})
        )
        orchestrator("export-ssp", *fmus, "--tune", str(out / "tune.json"), "--out", str(work / f"{label}.ssp"))
        digests[f"{label} export-ssp"] = _archive(work / f"{label}.ssp", ("SystemStructure.ssd",))
        orchestrator("export-fmu", *fmus, "--tune", str(out / "tune.json"), "--out", str(work / f"{label}.fmu"))
        container = ("modelDescription.xml", "resources/container.json")
        digests[f"{label} export-fmu"] = _archive(work / f"{label}.fmu", container)
    return digests


def _matches_the_recording(baseline: dict[str, str], *args: str, cwd: Path) -> None:
    """Run this file as the recording did (one fresh interpreter) and compare every digest."""
    run = subprocess.run([sys.executable, __file__, *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    digests = json.loads(run.stdout)
    assert {k: v for k, v in digests.items() if baseline[k] != v} == {}
    assert set(digests) == set(baseline)


def test_the_builtin_studies_give_the_base_commits_outputs(native_dir, tmp_path):
    """Every digest as recorded on the base commit; the recording runs in one fresh interpreter."""
    _matches_the_recording(BASELINE, str(native_dir), "--no-figures", cwd=tmp_path)


def test_the_exports_and_both_kinds_of_fmus_give_the_base_commits_outputs(fmu_dir, native_dir, tmp_path):
    """Every command's outputs and both exports as recorded before the engine was split."""
    _matches_the_recording(EXPORTS, "--exports", str(fmu_dir), str(native_dir), cwd=tmp_path)


if __name__ == "__main__":  # record: python tests/test_study_builtin.py FMU_DIR [--no-figures | --records]
    import tempfile  # or: python tests/test_study_builtin.py --exports PYTHONFMU_DIR NATIVE_DIR

    with tempfile.TemporaryDirectory() as tmp:
        if sys.argv[1] == "--exports":
            folders = {"pythonfmu": Path(sys.argv[2]).resolve(), "native": Path(sys.argv[3]).resolve()}
            result = export_outputs(folders, Path(tmp))
        elif "--records" in sys.argv:
            result = records(Path(sys.argv[1]).resolve(), Path(tmp).resolve())
        else:
            result = outputs(Path(sys.argv[1]).resolve(), Path(tmp), figures="--no-figures" not in sys.argv)
    print(json.dumps(result, indent=4), flush=True)
    from fmus.compat import exit_without_finalization

    exit_without_finalization(0)  # as the CLI (orchestrator.cli.console)
