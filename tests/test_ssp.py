"""The loop as an SSP 1.0 archive: schema-valid, read back as a system, and run by two other
masters, the OSP libcosim master (libcosimpy) and fmpy.simulate_ssp, against ours.

Both other masters couple by Jacobi: every component steps on the outputs of the previous
communication point. Ours in Jacobi mode must therefore match libcosim's trajectory to rounding.
fmpy.simulate_ssp differs in two documented ways, both handled here rather than hidden:
- it applies no ParameterBindings of the .ssd; only its `parameter_set=` argument sets values, so
  the runner passes it the archive's own .ssv files;
- its connectors start at 0.0, so the first step runs on zero inputs instead of the initial
  outputs, it records each row at the start of the step it took, and it adds up its time, so a
  rounding can add one step past the stop time. The rows are matched by time (the extra one
  dropped), and the first-step disturbance is bounded and shown to decay and to shrink with the step.
Each external master runs in a fresh interpreter (this file as a script), as in test_libcosim.py.
"""

import csv
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.loader import load_system
from orchestrator.cosim.master import CoSimulation
from orchestrator.cosim.ssp import schema_errors
from orchestrator.cosim.system import Experiment
from orchestrator.interop.ssp_export import export_ssp
from orchestrator.systems import builtin_system

NS = 1_000_000_000
STOP = 5.0
OUTPUTS = ("plant.y", "controller.u", "observer.xhat1", "observer.xhat2")
# A design other than the FMUs' defaults, so a master that drops the parameter sets is caught.
DESIGN = {
    "observer.epsilon": 0.3,
    "observer.L2": 150.0,
    "controller.k_e": 8.0,
    "plant.Da": 0.075,
    "plant.x2_0": 0.2,
    "signals.yr_amplitude": 0.4,
}


# --- the other masters (each called in its own interpreter) -----------------------------------


def _libcosim_run(ssp, step, stop):
    """The archive in libcosim: outputs at every step from step 1 (t = step) to the end."""
    from libcosimpy.CosimEnums import CosimVariableType as T
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
    n_steps = round(stop / step)
    execution = CosimExecution.from_ssp_file(ssp, step_size=round(step * NS))
    index = {info.name.decode(): info.index for info in execution.slave_infos()}
    series = CosimObserver.create_time_series(buffer_size=n_steps + 1)
    assert execution.add_observer(series)
    references = {}
    for name in OUTPUTS:
        component, variable = name.split(".")
        (ref,) = [v.reference for v in execution.slave_variables(index[component]) if v.name.decode() == variable]
        references[name] = (index[component], ref)
        assert series.start_time_series(index[component], ref, T.REAL)
    assert execution.step(n_steps), "libcosim step failed"
    result = {}
    for name, (slave, ref) in references.items():
        t, steps, values = series.time_series_real_samples(slave, ref, from_step=1, sample_count=n_steps)
        assert steps == list(range(1, n_steps + 1)), f"{name}: missing samples"
        result["time_ns"], result[name] = t, values
    return result


def _fmpy_run(ssp, step, stop):
    """The archive in fmpy.simulate_ssp, its parameters passed from the archive's .ssv files
    (prefixed with the component's name, as simulate_ssp expects); rows relabelled with the time
    they were recorded at, the end of each step."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import ParameterSet, read_ssd, read_ssv

    parameters = ParameterSet(name="archive")
    for component in read_ssd(ssp).system.elements:
        for binding in component.parameterBindings:
            for parameter in read_ssv(ssp, resource=binding.source).parameters:
                if parameter.type in ("Real", "Integer"):  # simulate_ssp cannot set strings
                    parameter.name = f"{component.name}.{parameter.name}"
                    parameters.parameters.append(parameter)
    rows = simulate_ssp(ssp, start_time=0.0, stop_time=stop, step_size=step, parameter_set=parameters)
    rows = rows[rows["time"] + step <= stop + step / 2]  # it adds up its time: one extra step, at times
    result = {name: rows[name].tolist() for name in OUTPUTS}
    result["time_ns"] = [round((t + step) * NS) for t in rows["time"]]
    return result


MASTERS = {"libcosim": _libcosim_run, "fmpy": _fmpy_run}


def _run_isolated(master, ssp, step, stop, out_dir):
    out = Path(out_dir) / f"{master}-{step}.json"
    proc = subprocess.run(
        [sys.executable, __file__, master, str(ssp), repr(step), repr(stop), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"{master} run of {ssp} failed:\n{proc.stderr[-3000:]}"
    return json.loads(out.read_text())


def _ours(system, step, stop, algorithm):
    with CoSimulation(system) as cosim:
        result = cosim.run(experiment=Experiment(stop=stop, step=step, output_interval=step, algorithm=algorithm))
    assert result.ok, result.message
    return result


def _max_difference(theirs, ours, t_from=0.0):
    """Max |difference| per output over their samples at t >= t_from, matched to ours by time."""
    times = np.array(theirs["time_ns"]) / NS
    rows = np.searchsorted(ours["time"], times - 1e-12)
    assert np.allclose(ours["time"][rows], times, atol=1e-12), "samples at other times than ours"
    keep = times >= t_from
    return {name: float(np.max(np.abs(np.array(theirs[name])[keep] - ours[name][rows][keep]))) for name in OUTPUTS}


# --- fixtures ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def archive(fmu_dir, tmp_path_factory):
    return export_ssp(builtin_system("fl", fmu_dir), tmp_path_factory.mktemp("ssp") / "loop.ssp", DESIGN)


@pytest.fixture(scope="module")
def jacobi(fmu_dir):
    """Our master in Jacobi mode on the design, from the TOML system (not the archive)."""
    system = builtin_system("fl", fmu_dir).with_parameters(DESIGN)
    return {step: _ours(system, step, STOP, "jacobi") for step in (0.001, 0.0005)}


# --- the archive ------------------------------------------------------------------------------


def test_archive_is_schema_valid_and_carries_fmus_parameters_and_experiment(archive, fmu_dir):
    from fmpy.ssp.ssd import read_ssd, read_ssv

    files = zipfile.ZipFile(archive)
    names = files.namelist()
    assert "SystemStructure.ssd" in names
    for name in names:
        assert not name.startswith("/") and ".." not in name.split("/")
    ssd = read_ssd(str(archive), validate=True)  # fmpy's own schema check raises when invalid
    assert ssd.version == "1.0"
    assert {c.name: c.source for c in ssd.system.elements} == {
        "signals": "resources/Signals.fmu",
        "controller": "resources/FLController.fmu",
        "plant": "resources/CSTRPlant.fmu",
        "observer": "resources/HighGainObserver.fmu",
    }
    for component in ssd.system.elements:
        assert files.read(component.source) == (fmu_dir / Path(component.source).name).read_bytes()
    connections = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert ("controller", "u", "plant", "u") in connections and len(connections) == 8
    values, set_names = {}, set()
    for component in ssd.system.elements:
        (binding,) = component.parameterBindings
        assert schema_errors(files.read(binding.source), "SystemStructureParameterValues.xsd") == []
        set_names.add(read_ssv(str(archive), resource=binding.source).name)
        for p in read_ssv(str(archive), resource=binding.source).parameters:
            values[f"{component.name}.{p.name}"] = p.value
    assert set_names == {"parameters"}  # one set, by name, for the whole system (ECOS-style importers)
    assert {key: float(values[key]) for key in DESIGN} == DESIGN
    assert values["observer.L1"] == "10.0" and values["observer.scaling"] == "paper"  # FMU start values
    ssd_xml = files.read("SystemStructure.ssd").decode()
    assert 'baseStepSize="0.001"' in ssd_xml and 'stopTime="20.0"' in ssd_xml


def test_schema_check_reports_a_broken_ssd(archive):
    xml = zipfile.ZipFile(archive).read("SystemStructure.ssd").replace(b'kind="output"', b'kind="outlet"', 1)
    errors = schema_errors(xml, "SystemStructureDescription.xsd")
    assert errors and "kind" in errors[0] and "outlet" in errors[0] and errors[0].startswith("line ")


def test_round_trip_gives_the_same_results(archive, fmu_dir):
    imported = load_system(archive)
    original = builtin_system("fl", fmu_dir).with_parameters(DESIGN)
    assert imported.connections == original.connections
    assert imported.experiment == original.experiment
    for step in ("gauss-seidel", "jacobi"):
        a, b = _ours(imported, 0.001, 2.0, step), _ours(original, 0.001, 2.0, step)
        for name in OUTPUTS:
            np.testing.assert_array_equal(a[name], b[name])
        assert np.ptp(a["plant.y"]) > 1.0


# --- other masters ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def libcosim(archive, tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("libcosim")
    return {step: _run_isolated("libcosim", archive, step, STOP, out_dir) for step in (0.001, 0.0005)}


def test_libcosim_runs_the_archive_like_our_jacobi_master(libcosim, jacobi):
    for step, theirs in libcosim.items():
        assert len(theirs["time_ns"]) == round(STOP / step)
        difference = _max_difference(theirs, jacobi[step])
        assert max(difference.values()) < 1e-12, (step, difference)
        assert np.ptp(theirs["plant.y"]) > 1.0 and np.ptp(theirs["controller.u"]) > 10.0


def test_libcosim_and_our_gauss_seidel_differ_by_the_coupling_only(libcosim, fmu_dir):
    """Gauss-Seidel (ours by default) vs Jacobi (libcosim): the difference is the coupling's,
    first order in the step: about 1e-3 on y at step 0.001, and half that at half the step."""
    system = builtin_system("fl", fmu_dir).with_parameters(DESIGN)
    difference = {
        step: _max_difference(theirs, _ours(system, step, STOP, "gauss-seidel"), t_from=1.0)
        for step, theirs in libcosim.items()
    }
    assert 1e-4 < difference[0.001]["plant.y"] < 5e-3, difference
    assert 1.6 < difference[0.001]["plant.y"] / difference[0.0005]["plant.y"] < 2.5, difference


def test_fmpy_simulate_ssp_matches_after_its_zero_input_first_step(archive, jacobi, tmp_path):
    runs = {step: _run_isolated("fmpy", archive, step, STOP, tmp_path) for step in (0.001, 0.0005)}
    early = _max_difference(runs[0.001], jacobi[0.001])
    late = _max_difference(runs[0.001], jacobi[0.001], t_from=3.0)
    half_step = _max_difference(runs[0.0005], jacobi[0.0005], t_from=3.0)
    # The zero-input first step (u = 0 instead of about 32) perturbs the states by O(step):
    # 0.065 on y at step 0.001. The loop is stable, so the perturbation decays (below 1e-6 from
    # 3 s on), and it halves with the step.
    assert 1e-3 < early["plant.y"] < 0.1, early
    assert late["plant.y"] < 1e-6 and late["plant.y"] < early["plant.y"] / 1000, (early, late)  # measured 1.7e-7
    assert 1.6 < late["plant.y"] / half_step["plant.y"] < 2.5, (late, half_step)
    assert np.ptp(runs[0.001]["plant.y"]) > 1.0


# --- reading archives written elsewhere, and refusing bad ones ----------------------------------


def _hand_written_ssd(sources):
    """A minimal SSD as another tool might write it: no annotations, an inline parameter set with
    a prefix on the system, one on a component, typed connectors, no units."""
    elements = "\n".join(
        f'<ssd:Component name="{name}" source="{source}">'
        f'<ssd:Connectors><ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>'
        + (
            '<ssd:ParameterBindings><ssd:ParameterBinding prefix="x."><ssd:ParameterValues>'
            '<ssv:ParameterSet version="1.0" name="p"><ssv:Parameters><ssv:Parameter name="x.Da">'
            '<ssv:Real value="0.08"/></ssv:Parameter></ssv:Parameters></ssv:ParameterSet>'
            "</ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"
            if name == "plant"
            else ""
        )
        + "</ssd:Component>"
        for name, source in sources.items()
    )
    connections = "".join(
        f'<ssd:Connection startElement="{a}" startConnector="{b}" endElement="{c}" endConnector="{d}"/>'
        for a, b, c, d in [
            ("signals", "yr", "controller", "yr"),
            ("signals", "dyr", "controller", "dyr"),
            ("signals", "d", "plant", "d"),
            ("observer", "xhat1", "controller", "xhat1"),
            ("observer", "xhat2", "controller", "xhat2"),
            ("controller", "u", "plant", "u"),
            ("controller", "u", "observer", "u"),
            ("plant", "y", "observer", "y"),
        ]
    )
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="elsewhere">
  <ssd:System name="loop">
    <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
      <ssv:ParameterSet version="1.0" name="gains"><ssv:Parameters>
        <ssv:Parameter name="controller.k_e"><ssv:Real value="9.5"/></ssv:Parameter>
        <ssv:Parameter name="observer.nsub"><ssv:Integer value="4"/></ssv:Parameter>
      </ssv:Parameters></ssv:ParameterSet>
    </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
    <ssd:Elements>{elements}</ssd:Elements>
    <ssd:Connections>{connections}</ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="2"/>
</ssd:SystemStructureDescription>
"""


def _write_ssp(path, entries):
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    return path


def test_a_hand_written_ssp_runs_with_its_parameters(fmu_dir, tmp_path):
    models = {"signals": "Signals", "controller": "FLController", "plant": "CSTRPlant", "observer": "HighGainObserver"}
    sources = {name: f"models/{model}.fmu" for name, model in models.items()}
    entries = {source: (fmu_dir / Path(source).name).read_bytes() for source in sources.values()}
    entries["SystemStructure.ssd"] = _hand_written_ssd(sources)
    system = load_system(_write_ssp(tmp_path / "elsewhere.ssp", entries))
    assert system.parameters == {"plant": {"Da": 0.08}, "controller": {"k_e": 9.5}, "observer": {"nsub": 4}}
    assert (system.experiment.start, system.experiment.stop, system.experiment.step) == (0.0, 2.0, 0.001)
    parameters = {"plant.Da": 0.08, "controller.k_e": 9.5, "observer.nsub": 4}
    expected = _ours(builtin_system("fl", fmu_dir).with_parameters(parameters), 0.001, 2.0, "gauss-seidel")
    np.testing.assert_array_equal(_ours(system, 0.001, 2.0, "gauss-seidel")["plant.y"], expected["plant.y"])


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda e: {**e, "../evil.txt": b"x"}, ["'../evil.txt'", "escapes"]),
        (lambda e: {k: v for k, v in e.items() if k != "SystemStructure.ssd"}, ["no SystemStructure.ssd"]),
        (
            lambda e: {k: v for k, v in e.items() if k != "resources/CSTRPlant.fmu"},
            ["component plant", "'resources/CSTRPlant.fmu' is not in the archive"],
        ),
        (
            lambda e: {
                **e,
                "SystemStructure.ssd": e["SystemStructure.ssd"].replace(b'version="1.0" name="CSTR', b'name="CSTR', 1),
            },
            ["SystemStructure.ssd is not valid SSP 1.0", "version"],
        ),
        (
            lambda e: {
                **e,
                "resources/plant.ssv": e["resources/plant.ssv"].replace(
                    b'<ssv:Real value="0.075"', b'<ssv:Real value="fast"', 1
                ),
            },
            ["resources/plant.ssv is not valid SSP 1.0", "fast"],
        ),
        (
            lambda e: {
                **e,
                "SystemStructure.ssd": e["SystemStructure.ssd"].replace(
                    b'endConnector="yr" />',
                    b'endConnector="yr"><ssc:LinearTransformation factor="2"/></ssd:Connection>',
                    1,
                ),
            },
            ["signals.yr -> controller.yr", "transformations"],
        ),
        (
            lambda e: {
                **e,
                "SystemStructure.ssd": e["SystemStructure.ssd"].replace(
                    b"<ssd:Elements>", b'<ssd:Elements><ssd:System name="inner" />', 1
                ),
            },
            ["element 'inner' is a System", "only a flat system"],
        ),
        (
            lambda e: {
                **e,
                "SystemStructure.ssd": e["SystemStructure.ssd"].replace(
                    b"<ssd:Elements>",
                    b'<ssd:Elements><ssd:SignalDictionaryReference name="bus" dictionary="signals" />',
                    1,
                ),
            },
            ["element 'bus' is a SignalDictionaryReference"],
        ),
        (
            lambda e: {
                **e,
                "SystemStructure.ssd": e["SystemStructure.ssd"].replace(
                    b"</ssd:Connections>",
                    b'</ssd:Connections><ssd:SignalDictionaries><ssd:SignalDictionary name="signals" />'
                    b"</ssd:SignalDictionaries>",
                    1,
                ),
            },
            ["signal dictionaries are not supported"],
        ),
        (
            lambda e: {
                **e,
                "SystemStructure.ssd": e["SystemStructure.ssd"].replace(
                    b'source="resources/signals.ssv" />',
                    b'source="resources/signals.ssv">'
                    b'<ssd:ParameterMapping source="resources/signals.ssm" /></ssd:ParameterBinding>',
                    1,
                ),
            },
            ["component signals", "parameter mappings are not supported"],
        ),
    ],
)
def test_bad_archives_are_refused_naming_the_problem(archive, tmp_path, change, words):
    entries = {info.filename: zipfile.ZipFile(archive).read(info) for info in zipfile.ZipFile(archive).infolist()}
    broken = _write_ssp(tmp_path / "broken.ssp", change(entries))
    with pytest.raises(ConfigError) as error:
        load_system(broken)
    message = str(error.value)
    assert message.startswith(str(broken)) and "\n" not in message
    assert all(word in message for word in words), message


def test_not_a_zip_is_refused(tmp_path):
    (tmp_path / "loop.ssp").write_text("not a zip")
    with pytest.raises(ConfigError, match="not a zip archive"):
        load_system(tmp_path / "loop.ssp")


# --- the command line ---------------------------------------------------------------------------


def test_cli_exports_and_simulates_an_archive(fmu_dir, tmp_path, capsys):
    out = tmp_path / "loop.ssp"
    assert (
        main(["export-ssp", "--fmu-dir", str(fmu_dir), "--set", "controller.k_e=9", "--stop", "2", "--out", str(out)])
        == 0
    )
    assert "4 components, 8 connections" in capsys.readouterr().out
    assert main(["simulate", "--config", str(out), "--out", str(tmp_path / "run")]) == 0
    with open(tmp_path / "run" / "result.csv") as table:
        *_, last = csv.DictReader(table)
    assert float(last["time"]) == pytest.approx(2.0)
    expected = _ours(builtin_system("fl", fmu_dir).with_parameters({"controller.k_e": 9}), 0.001, 2.0, "gauss-seidel")
    assert float(last["controller.u"]) == pytest.approx(expected["controller.u"][-1], rel=1e-9)  # CSV: 10 digits
    assert float(last["controller.u"]) != pytest.approx(
        _ours(builtin_system("fl", fmu_dir), 0.001, 2.0, "gauss-seidel")["controller.u"][-1], rel=1e-6
    )


def test_cli_refuses_bad_export_arguments(fmu_dir, tmp_path, capsys):
    assert main(["export-ssp", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "loop.zip")]) == 2
    assert "must end in .ssp" in capsys.readouterr().err
    assert main(["export-ssp", "--fmu-dir", str(fmu_dir), "--set", "plant.Dz=1", "--out", str(tmp_path / "a.ssp")]) == 2
    err = capsys.readouterr().err
    assert "plant" in err and "'Dz'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "a.ssp").exists() and not (tmp_path / "loop.zip").exists()


if __name__ == "__main__":  # one master run: test_ssp.py MASTER SSP STEP STOP OUT_JSON
    master_name, ssp_file, step_text, stop_text, out_file = sys.argv[1:]
    Path(out_file).write_text(json.dumps(MASTERS[master_name](ssp_file, float(step_text), float(stop_text))))
    from fmus.compat import exit_without_finalization

    exit_without_finalization(0)  # results written: skip the teardown where pythonfmu 0.7.0 may abort
