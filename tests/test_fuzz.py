"""Malformed input thrown at the command line by a seeded generator (random.Random, so a failure
replays): valid system, tune and campaign configs, tune.json files and stores, each with one
hostile change. Every case must be refused the way the house says: exit 2 (1 for a fault), one
line on stderr, no traceback, and no output folder written or changed.

The changes are chosen to be wrong for the key they hit (a value of another type, a number out
of range, an unknown key, a damaged file), so no case runs a whole command: they stay cheap.
"""

import contextlib
import json
import math
import random
import shutil
import sqlite3
from pathlib import Path

import pytest

from orchestrator.campaign import CampaignSettings, run_campaign
from orchestrator.cli import main
from orchestrator.controllers import ControllerSpec
from orchestrator.cosim.loader import load_system
from orchestrator.tune import TuneSettings

SEED, CASES = 20261217, 40

SYSTEM = {
    "components": {
        "plant": "CSTRPlant",
        "observer": "HighGainObserver",
        "controller": "FLController",
        "signals": "Signals",
    },
    "connections": [
        "plant.y -> observer.y",
        "signals.yr -> controller.yr",
        "signals.dyr -> controller.dyr",
        "observer.xhat1 -> controller.xhat1",
        "observer.xhat2 -> controller.xhat2",
        "controller.u -> plant.u",
        "controller.u -> observer.u",
        "signals.d -> plant.d",
    ],
    "parameters": {"observer": {"epsilon": 0.1}},
    "experiment": {"stop": 0.05, "step": 0.001, "output_interval": 0.01, "algorithm": "gauss-seidel"},
}
TUNE = {
    "tune": {
        "population": 4,
        "iterations": 1,
        "seed": 0,
        "stop": 0.1,
        "optimizer": "igwo",
        "bounds": {"k_e": [1.0, 20.0]},
        "weights": {"itae": 1.0},
        "requirements": {"peak_abs_u": 60.0},
    }
}
CAMPAIGN = {
    "campaign": {
        "runs": 1,
        "seed": 0,
        "sampler": "random",
        "stop": 0.05,
        "ranges": {"plant.Da": [0.06, 0.08]},
        "controllers": [{"name": "mine", "kind": "fl", "gains": {"k_e": 5.0}}],
        "requirements": {"peak_abs_u": 60.0},
    }
}
TUNED = {"best": {"epsilon": 0.1, "L1": 10.0, "L2": 100.0, "k_e": 10.0}, "settings": {"controller": "fl"}}

# Values wrong for a key of each kind (the kind is read off the valid value).
WRONG = {
    int: ["x", [1], {"a": 1}, 1.5, True, -1],
    float: ["x", [1.0], {"a": 1}, True, math.nan, -math.inf],
    str: [5, [], {"a": "b"}, "nonsense"],
    list: [5, "x", {"a": 1}, [5]],
    dict: [5, "x", [1, 2]],
}


def toml(data: dict, prefix: str = "") -> str:
    """A small TOML writer for these configs: scalars, arrays and inline tables."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("-inf" if v == -math.inf else ("inf" if math.isinf(v) else repr(v)))
        if isinstance(v, (int, str)):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + "}"

    scalars = [f"{json.dumps(k)} = {value(v)}" for k, v in data.items() if not isinstance(v, dict) or prefix]
    tables = [toml(v, f"{prefix}{k}.") for k, v in data.items() if isinstance(v, dict) and prefix == ""]
    head = f"[{prefix[:-1]}]\n" if prefix else ""
    return head + "".join(line + "\n" for line in scalars) + "".join(tables)


def paths(data, where=()):
    """Every (path, value) in nested dicts and lists."""
    yield where, data
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for key, item in items:
        yield from paths(item, (*where, key))


# Keys whose wrong values are not wrong: a controller's name is free text.
FREE = {"name"}


def mutated(rng: random.Random, base: dict, unknown: bool = True) -> dict:
    """`base` with one hostile change: a wrong value somewhere below the top, or an unknown key."""
    data = json.loads(json.dumps(base))
    candidates = [(where, v) for where, v in paths(data) if len(where) >= 2 and not FREE & set(where)]
    if unknown and rng.random() < 0.15:
        table = rng.choice([v for _, v in paths(data) if isinstance(v, dict)])
        table["zz_unknown"] = 1
        return data
    where, old = rng.choice(candidates)
    parent = data
    for key in where[:-1]:
        parent = parent[key]
    parent[where[-1]] = rng.choice(WRONG[type(old)])
    return data


def _case(rng: random.Random, folder: Path, fmu_dir: Path, stores: Path) -> tuple[list, Path]:
    """One malformed command line: its arguments and the folder that must stay as it was."""
    kind = rng.choice(["simulate", "tune", "campaign", "tune.json", "store", "journal"])
    out = folder / "out"
    if kind in ("simulate", "tune", "campaign"):
        base = {"simulate": SYSTEM, "tune": TUNE, "campaign": CAMPAIGN}[kind]
        (folder / "c.toml").write_text(toml(mutated(rng, base)))
        return [kind, "--config", folder / "c.toml", "--fmu-dir", fmu_dir, "--out", out], out
    if kind == "tune.json":
        text = json.dumps(mutated(rng, {"tune": TUNED}, unknown=False)["tune"])  # a tune.json may hold more
        if rng.random() < 0.3:  # or not an object, or not JSON at all
            text = rng.choice(["[1, 2]", '"x"', "5", text[: rng.randrange(1, len(text) - 1)]])
        (folder / "t.json").write_text(text)
        command = rng.choice([["campaign", "--runs", "1"], ["export-ssp"], ["export-fmu"]])
        target = {"export-ssp": "o.ssp", "export-fmu": "o.fmu"}.get(command[0], "out")
        return [*command, "--tune", folder / "t.json", "--fmu-dir", fmu_dir, "--out", folder / target], out
    if kind == "store":
        shutil.copytree(stores / "c", out)
        db = out / "campaign.sqlite"
        how = rng.choice(["magic", "garbage", "text"])
        if how == "magic":  # the header names no SQLite file
            data = bytearray(db.read_bytes())
            data[: rng.randrange(4, 16)] = bytes(rng.randrange(256) for _ in range(16))[:16]
            db.write_bytes(bytes(data))
        elif how == "garbage":
            db.write_bytes(bytes(rng.randrange(1, 256) for _ in range(rng.randrange(10, 600))))
        else:
            column = rng.choice(["rmse", "iae", "peak_abs_u", "Da", "wall_time_s"])
            with contextlib.closing(sqlite3.connect(db)) as connection, connection:
                connection.execute(f"UPDATE runs SET {column} = 'oops' WHERE run = 0")
        config = stores / "short.toml"
        args = ["campaign", "--config", config, "--runs", "1", "--workers", "1", "--fmu-dir", fmu_dir, "--out", out]
        return [*args, "--resume"], out
    out.mkdir()  # a tune's journal, damaged
    entry = json.dumps({"record": [], "evaluations": []}) + "\n"
    state = {"settings": {}, "optimizer": {}, "wall_time_s": 0.0, "iterations": 2}
    text, lines = json.dumps(state), [entry, entry]
    damage = rng.choice(["cut checkpoint", "checkpoint type", "line", "cut line", "iterations"])
    if damage == "cut checkpoint":
        text = text[: rng.randrange(1, len(text) - 1)]
    elif damage == "checkpoint type":
        state[rng.choice(["settings", "optimizer"])] = rng.choice([5, "x", [1]])
        text = json.dumps(state) if rng.random() < 0.8 else rng.choice(["[1]", "5", '"x"'])
    elif damage == "line":
        lines[rng.randrange(2)] = rng.choice(["{garbage\n", "[1]\n", "5\n", '{"record": []}\n'])
    elif damage == "cut line":
        lines[1] = entry[: rng.randrange(1, len(entry) - 1)]
    else:
        text = json.dumps({**state, "iterations": rng.choice(["x", 1.5, None, [2]])})
    (out / "checkpoint.json").write_text(text)
    (out / "iterations.jsonl").write_text("".join(lines))
    return ["tune", "--fmu-dir", fmu_dir, "--out", out, "--resume"], out


def snapshot(folder: Path) -> dict:
    return (
        {str(p): p.read_bytes() if p.is_file() else None for p in sorted(folder.rglob("*"))} if folder.exists() else {}
    )


@pytest.fixture(scope="module")
def stores(fmu_dir, tmp_path_factory):
    """A finished one-draw campaign of 0.05 s to damage (written without its report, for speed)."""
    folder = tmp_path_factory.mktemp("fuzz_store")
    (folder / "short.toml").write_text("[campaign]\nstop = 0.05\n")
    run_campaign(CampaignSettings(runs=1, stop=0.05), folder / "c", fmu_dir=fmu_dir, workers=1)
    return folder


def test_the_unchanged_inputs_are_valid(fmu_dir, tmp_path):
    """So that each case's refusal is its change's."""
    for name, base in (("system", SYSTEM), ("tune", TUNE), ("campaign", CAMPAIGN)):
        (tmp_path / f"{name}.toml").write_text(toml(base))
    load_system(tmp_path / "system.toml", fmu_dir=fmu_dir)
    TuneSettings.from_toml(tmp_path / "tune.toml")
    CampaignSettings.from_toml(tmp_path / "campaign.toml")
    (tmp_path / "t.json").write_text(json.dumps(TUNED))
    ControllerSpec.from_dict({"tune": str(tmp_path / "t.json")}, tmp_path, 0)


def test_malformed_input_is_refused_in_one_line_and_writes_nothing(fmu_dir, stores, tmp_path, capsys):
    rng = random.Random(SEED)
    failures = []
    for k in range(CASES):
        folder = tmp_path / f"case{k}"
        folder.mkdir()
        args, out = _case(rng, folder, fmu_dir, stores)
        before = snapshot(out)
        args = [str(a) for a in args]
        try:
            code = main(args)
        except SystemExit as refused:  # argparse's refusals
            code = refused.code
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        problems = [
            f"exit {code}" if code not in (1, 2) else "",
            f"{len(lines)} lines on stderr" if len(lines) != 1 else "",
            "a traceback" if "Traceback" in err else "",
            "its output changed" if snapshot(out) != before else "",
            "an export was written" if any(folder.glob("o.*")) else "",
        ]
        if any(problems):
            failures.append(f"case {k} {args}: {', '.join(p for p in problems if p)}: {err.strip()[-300:]}")
    assert not failures, "\n".join(failures)
