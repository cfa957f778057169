"""Every bad input gets one clear line, its class's exit code and no traceback (issue 16 item 6).

Table-driven: each input class below is run, as a subprocess of the real ``ess`` command line,
against every subcommand that reads that kind of input.  A row asserts

* the exit code of its class (``ess.errors``: 2 usage/config/DBC, 3 bus, 4 input data,
  5 a check failed; 141 a closed pipe),
* exactly one line on stderr, ``ess COMMAND: ...``, naming the file (and what the row names),
* no ``Traceback`` anywhere.

A new command that reads one of these inputs belongs in its class's list of commands here, and
so inherits the whole table.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from ess import errors
from ess.messages import load_codec
from tools.trace import io as trace_io
from tools.trace.synth import synth_messages

REPO = Path(__file__).resolve().parents[2]
ESS = [sys.executable, "-m", "ess.cli"]
DBC = REPO / "dbc" / "ess.dbc"
CONFIG = REPO / "config"


# --------------------------------------------------------------------------- the bad files


@pytest.fixture(scope="module")
def f(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Every bad (and one good) input file, by name."""
    d = tmp_path_factory.mktemp("bad")
    out: dict[str, Path] = {"dir": d / "adir.dbc", "missing": d / "missing.dbc"}
    out["dir"].mkdir()
    dbc = DBC.read_text(encoding="cp1252")
    # DBC files
    (d / "empty.dbc").write_text("")
    (d / "garbage.dbc").write_text("this is not a DBC\n")
    (d / "binary.dbc").write_bytes(bytes(range(256)) * 4)
    (d / "truncated.dbc").write_text(dbc[:1500])  # cut inside PLANT_OPERATOR's signals
    blocks = dbc.split("\n\n")
    (d / "no_crank.dbc").write_text("\n\n".join(b for b in blocks if "PLANT_CRANK:" not in b and "2298417152" not in b))
    (d / "big_endian.dbc").write_text(dbc.replace("SG_ EngCoolantTemp : 0|8@1+", "SG_ EngCoolantTemp : 7|8@0+"))
    for k in ("empty", "garbage", "binary", "truncated", "no_crank", "big_endian"):
        out[f"dbc_{k}"] = d / f"{k}.dbc"
    # configuration directories, each with one broken file
    def cfg(name: str, file: str, content: bytes | None, *, as_dir: bool = False) -> None:
        c = d / f"cfg_{name}"
        shutil.copytree(CONFIG, c)
        p = c / file
        if as_dir:
            p.unlink()
            p.mkdir()
        elif content is None:
            p.unlink()
        else:
            p.write_bytes(content)
        out[f"cfg_{name}"] = c

    ess_toml = (CONFIG / "ess.toml").read_text()
    process_toml = (CONFIG / "process.toml").read_text()
    cfg("missing_file", "ess.toml", None)
    cfg("file_is_dir", "ess.toml", None, as_dir=True)
    cfg("not_utf8", "ess.toml", b"[stop]\nneutral_delay_s = 5.0 # \xff\xfe\n")
    cfg("binary", "ess.toml", bytes(range(256)))
    cfg("bad_toml", "ess.toml", b"[stop\nneutral_delay_s = \n")
    cfg("unknown_key", "ess.toml", (ess_toml.replace("[stop]\n", "[stop]\nbogus_key_s = 1.0\n", 1)).encode())
    cfg("out_of_range", "ess.toml", ess_toml.replace("neutral_delay_s = 5.0", "neutral_delay_s = -5.0", 1).encode())
    cfg("wrong_type", "ess.toml", ess_toml.replace("neutral_delay_s = 5.0", 'neutral_delay_s = "five"', 1).encode())
    cfg("nan", "ess.toml", ess_toml.replace("neutral_delay_s = 5.0", "neutral_delay_s = nan", 1).encode())
    cfg("mode_bogus", "process.toml", process_toml.replace('mode = "lockstep"', 'mode = "bogus"', 1).encode())
    cfg("mode_int", "process.toml", process_toml.replace('mode = "lockstep"', "mode = 5", 1).encode())
    cfg("process_key", "process.toml", process_toml.replace("command_timeout_s = 0.25", "command_timeout_s = 0.25\nbogus = 1", 1).encode())
    out["cfg_missing_dir"] = d / "no_such_config_dir"
    out["toml_binary"] = d / "binary.toml"
    out["toml_binary"].write_bytes(bytes(range(256)))
    out["toml_dir"] = d / "adir.toml"
    out["toml_dir"].mkdir()
    # traces
    good = d / "good.log"
    trace_io.write_candump(good, (trace_io.message_to_frame(m) for m in synth_messages(load_codec(), 0.5)))
    out["good"] = good
    lines = good.read_text().splitlines()
    (d / "empty.log").write_text("")
    (d / "foreign.log").write_text("(1700000000.000000) vcan0 123#0102\n(1700000000.010000) vcan0 124#0102\n")
    (d / "garbage.log").write_text(lines[0] + "\nthis is not candump\n")
    (d / "nan.log").write_text("\n".join([lines[0], lines[1].replace(lines[1].split()[0], "(nan)"), *lines[2:5]]) + "\n")
    ts0 = float(lines[0].split()[0][1:-1])
    back = lines[2].replace(lines[2].split()[0], f"({ts0 - 10.0:.6f})")
    (d / "backwards.log").write_text("\n".join([*lines[:2], back, *lines[3:6]]) + "\n")
    (d / "junk.blf").write_bytes(b"\x00" * 200)
    (d / "trace.txt").write_text(lines[0] + "\n")
    (d / "tracedir.log").mkdir()
    for k in ("empty", "foreign", "garbage", "nan", "backwards"):
        out[f"trace_{k}"] = d / f"{k}.log"
    out["trace_missing"] = d / "missing.log"
    out["trace_dir"] = d / "tracedir.log"
    out["trace_blf"] = d / "junk.blf"
    out["trace_ext"] = d / "trace.txt"
    # MDF4 and rotated sets (issue 19)
    (d / "junk.mf4").write_bytes(b"MDF     4.10    " + b"\x00" * 300)
    good_mf4 = d / "good.mf4"
    trace_io.write_messages(good_mf4, synth_messages(load_codec(), 0.5))
    (d / "trunc.mf4").write_bytes(good_mf4.read_bytes()[:2000])
    out["trace_mf4"], out["trace_mf4_trunc"] = d / "junk.mf4", d / "trunc.mf4"
    for n in ("gap_000", "gap_002", "bad_000", "dpart_000"):
        (d / f"{n}.log").write_text(good.read_text())
    (d / "bad_001.log").write_text(lines[-1] + "\nthis is not candump\n")
    (d / "dpart_001.log").mkdir()
    out["trace_gap"], out["set_bad"], out["set_bad_part"] = d / "gap.log", d / "bad.log", d / "bad_001.log"
    out["set_dir"], out["set_dir_part"] = d / "dpart.log", d / "dpart_001.log"
    out["out"] = d / "out"
    return out


# --------------------------------------------------------------------------- running a row


_LOG_RECORD = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} (DEBUG|INFO|WARNING) ")


@dataclass
class Row:
    argv: list[str]
    code: int
    names: list[str] = field(default_factory=list)  # keys of f whose path must be in the line, or plain words
    env: dict[str, str] = field(default_factory=dict)


def run(f: dict[str, Path], row: Row, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    def sub(s: str) -> str:
        return str(f[s[1:]]) if s.startswith("@") else s.replace("{tmp}", str(tmp_path))

    env = {**os.environ, **{k: sub(v) for k, v in row.env.items()}}
    env.pop("CAN_INTERFACE", None)
    env.pop("CAN_CHANNEL", None)
    return subprocess.run([*ESS, *(sub(a) for a in row.argv)], capture_output=True, text=True, timeout=180, env=env, cwd=tmp_path)


def check(f: dict[str, Path], row: Row, tmp_path: Path) -> None:
    r = run(f, row, tmp_path)
    where = f"{row.argv} {row.env}\nstdout: {r.stdout[-1500:]}\nstderr: {r.stderr[-3000:]}"
    assert "Traceback" not in r.stderr + r.stdout, where
    assert r.returncode == row.code, where
    # log records (timestamped, e.g. the replayed supervisor's warnings before the bad line) are not the error
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not _LOG_RECORD.match(ln)]
    assert len(lines) == 1, where
    assert lines[0].startswith(f"ess {row.argv[0]}"), where
    for n in row.names:
        want = str(f[n[1:]]) if n.startswith("@") else n
        assert want in lines[0], f"{want!r} not named: {where}"


def check_all(f: dict[str, Path], rows: dict[str, Row], tmp_path: Path) -> None:
    """Every row, four subprocesses at a time (each in its own directory); all failures reported."""
    from concurrent.futures import ThreadPoolExecutor

    def one(item: tuple[str, Row]) -> str | None:
        name, row = item
        d = tmp_path / name
        d.mkdir()
        try:
            check(f, row, d)
        except AssertionError as exc:
            return f"[{name}] {exc}"
        return None

    with ThreadPoolExecutor(4) as pool:
        failures = [r for r in pool.map(one, rows.items()) if r]
    assert not failures, "\n\n".join(failures)


# --------------------------------------------------------------------------- DBC


#: Every subcommand that loads the DBC (through ESS_DBC); {tmp} is the test's directory.
DBC_COMMANDS: dict[str, list[str]] = {
    "config-check": ["config", "check"],
    "trace-decode": ["trace", "decode", "@good"],
    "trace-check": ["trace", "check", "@good"],
    "trace-busload": ["trace", "busload", "--dbc-nominal"],
    "trace-plot": ["trace", "plot", "@good", "-s", "EngineSpeedHr", "-o", "{tmp}/p.png"],
    "trace-replay": ["trace", "replay", "@good"],
    "supervisor": ["supervisor", "--max-wall-s", "1"],
    "plant": ["plant", "--duration-s", "0.1"],
    "start": ["start", "--duration-s", "0.2", "--out", "{tmp}/start"],
    "run": ["run", "demo-short", "--duration-s", "1", "--out", "{tmp}/run"],
    "experiment": ["experiment", "--case", "1", "--out", "{tmp}/exp"],
}
BAD_DBC = {
    "missing": ("@missing", "file not found"),
    "directory": ("@dir", "is a directory"),
    "empty": ("@dbc_empty", "not a usable DBC"),
    "garbage": ("@dbc_garbage", "not a usable DBC"),
    "binary": ("@dbc_binary", "not a usable DBC"),
    "truncated": ("@dbc_truncated", "lacks signal"),
    "no-PLANT_CRANK": ("@dbc_no_crank", "no message PLANT_CRANK"),
    "big-endian": ("@dbc_big_endian", "ET1.EngCoolantTemp"),
}


#: The commands that get every bad DBC; the others get MISSING_AND_INCOMPLETE (the file-level
#: errors share one loader, ess.messages.load_codec, whichever command calls it).
EVERY_DBC_KIND = ("config-check", "trace-decode", "supervisor", "start")
MISSING_AND_INCOMPLETE = ("missing", "directory", "no-PLANT_CRANK")


@pytest.mark.parametrize("cmd", list(DBC_COMMANDS))
def test_bad_dbc_through_ESS_DBC(f: dict[str, Path], tmp_path: Path, cmd: str) -> None:
    kinds = list(BAD_DBC) if cmd in EVERY_DBC_KIND else MISSING_AND_INCOMPLETE
    rows = {k: Row(DBC_COMMANDS[cmd], errors.EXIT_USAGE, [BAD_DBC[k][0], BAD_DBC[k][1]], {"ESS_DBC": BAD_DBC[k][0]}) for k in kinds}
    rows["empty-variable"] = Row(DBC_COMMANDS[cmd], errors.EXIT_USAGE, ["ESS_DBC is set but empty"], {"ESS_DBC": ""})
    check_all(f, rows, tmp_path)


@pytest.mark.parametrize("cmd", ["trace-decode", "trace-check", "trace-busload", "trace-plot", "trace-replay"])
def test_bad_dbc_through_the_dbc_option(f: dict[str, Path], tmp_path: Path, cmd: str) -> None:
    kinds = list(BAD_DBC) if cmd == "trace-check" else ["directory", "big-endian"]
    rows = {k: Row([*DBC_COMMANDS[cmd], "--dbc", BAD_DBC[k][0]], errors.EXIT_USAGE, [BAD_DBC[k][0], BAD_DBC[k][1]]) for k in kinds}
    check_all(f, rows, tmp_path)


# --------------------------------------------------------------------------- configuration


#: Every subcommand that loads config/ess.toml (through ESS_CONFIG_DIR).
ESS_CONFIG_COMMANDS = {k: DBC_COMMANDS[k] for k in ("config-check", "supervisor", "start", "run", "trace-replay")}
BAD_CONFIG = {
    "missing-file": ("cfg_missing_file", "ess.toml: file not found"),
    "file-is-dir": ("cfg_file_is_dir", "ess.toml: is a directory"),
    "not-utf8": ("cfg_not_utf8", "not UTF-8"),
    "binary": ("cfg_binary", "ess.toml"),
    "bad-toml": ("cfg_bad_toml", "not valid TOML"),
    "unknown-key": ("cfg_unknown_key", "unknown key [stop] bogus_key_s"),
    "out-of-range": ("cfg_out_of_range", "[stop] neutral_delay_s = -5.0 is out of range"),
    "wrong-type": ("cfg_wrong_type", "[stop] neutral_delay_s = 'five' must be a number"),
    "nan": ("cfg_nan", "[stop] neutral_delay_s = nan must be finite"),
}


@pytest.mark.parametrize("cmd", list(ESS_CONFIG_COMMANDS))
def test_bad_config_file(f: dict[str, Path], tmp_path: Path, cmd: str) -> None:
    kinds = list(BAD_CONFIG) if cmd in ("config-check", "supervisor") else ["missing-file", "not-utf8", "out-of-range"]
    rows = {k: Row(ESS_CONFIG_COMMANDS[cmd], errors.EXIT_USAGE, [BAD_CONFIG[k][1]], {"ESS_CONFIG_DIR": f"@{BAD_CONFIG[k][0]}"}) for k in kinds}
    rows["missing-dir"] = Row(ESS_CONFIG_COMMANDS[cmd], errors.EXIT_USAGE, ["@cfg_missing_dir"], {"ESS_CONFIG_DIR": "@cfg_missing_dir"})
    check_all(f, rows, tmp_path)


#: Every subcommand that loads config/process.toml (its tables named right).
PROCESS_COMMANDS = {k: DBC_COMMANDS[k] for k in ("config-check", "supervisor", "plant")}
BAD_PROCESS = {
    "mode-bogus": ("cfg_mode_bogus", "[plant] mode = 'bogus' must be one of lockstep, realtime"),
    "mode-int": ("cfg_mode_int", "[plant] mode = 5"),
    "unknown-key": ("cfg_process_key", "unknown key [plant] bogus"),
}


@pytest.mark.parametrize("cmd", list(PROCESS_COMMANDS))
def test_bad_process_settings(f: dict[str, Path], tmp_path: Path, cmd: str) -> None:
    # the supervisor reads [plant] mode only (its own table is [supervisor]); the others read all of [plant]
    kinds = ("mode-bogus", "mode-int") if cmd == "supervisor" else tuple(BAD_PROCESS)
    rows = {k: Row(PROCESS_COMMANDS[cmd], errors.EXIT_USAGE, ["process.toml", BAD_PROCESS[k][1]], {"ESS_CONFIG_DIR": f"@{BAD_PROCESS[k][0]}"}) for k in kinds}
    if cmd == "plant":
        rows["missing-dir"] = Row(PROCESS_COMMANDS[cmd], errors.EXIT_USAGE, ["@cfg_missing_dir"], {"ESS_CONFIG_DIR": "@cfg_missing_dir"})
    check_all(f, rows, tmp_path)


#: Config files given by option: (command, option).
CONFIG_OPTIONS = [
    ("supervisor", "--ess-config"),
    ("supervisor", "--controllers"),
    ("supervisor", "--node-config"),
    ("supervisor", "--process-config"),
    ("plant", "--plant-config"),
    ("plant", "--process-config"),
    ("start", "--plant-config"),
]


def test_bad_config_file_by_option(f: dict[str, Path], tmp_path: Path) -> None:
    rows = {}
    for cmd, opt in CONFIG_OPTIONS:
        for what in ("toml_binary", "toml_dir") if opt == "--ess-config" else ("toml_binary",):
            rows[f"{cmd}{opt}-{what}"] = Row([*DBC_COMMANDS[cmd], opt, f"@{what}"], errors.EXIT_USAGE, [f"@{what}"])
    rows["start--plant-config-missing"] = Row([*DBC_COMMANDS["start"], "--plant-config", "@missing"], errors.EXIT_USAGE, ["@missing", "file not found"])
    check_all(f, rows, tmp_path)


def test_config_check_checks_only_what_is_registered(f: dict[str, Path], tmp_path: Path) -> None:
    check(f, Row(["config", "check", "--only", "nosuch"], errors.EXIT_USAGE, ["unknown config stem(s) nosuch"]), tmp_path)


def test_bad_scenario(f: dict[str, Path], tmp_path: Path) -> None:
    check(f, Row(["run", "nosuch-scenario"], errors.EXIT_USAGE, ["unknown scenario 'nosuch-scenario'"]), tmp_path)
    check(f, Row(["run", "@toml_binary"], errors.EXIT_USAGE, ["@toml_binary"]), tmp_path)
    check(f, Row(["run", "@toml_dir"], errors.EXIT_USAGE, ["@toml_dir"]), tmp_path)


# --------------------------------------------------------------------------- traces


#: Every subcommand that reads a trace file; TRACE is replaced by the bad trace.
TRACE_COMMANDS: dict[str, list[str]] = {
    "trace-decode": ["trace", "decode", "TRACE"],
    "trace-check": ["trace", "check", "TRACE"],
    "trace-busload": ["trace", "busload", "TRACE"],
    "trace-plot": ["trace", "plot", "TRACE", "-s", "EngineSpeedHr", "-o", "{tmp}/p.png"],
    "trace-replay": ["trace", "replay", "TRACE"],
    "trace-record": ["trace", "record", "{tmp}/copy.log", "--from-file", "TRACE"],
    "trace-convert": ["trace", "convert", "TRACE", "{tmp}/conv.mf4"],
    "trace-export": ["trace", "export", "TRACE", "--mf4", "{tmp}/exp.mf4"],
}
BAD_TRACE = {
    "missing": ("trace_missing", "does not exist"),
    "directory": ("trace_dir", "is a directory"),
    "garbage-line": ("trace_garbage", ":2: not a candump -L line"),
    "nan-timestamp": ("trace_nan", ":2: timestamp nan is not a finite number"),
    "backward-timestamp": ("trace_backwards", ":3: timestamp"),
    "corrupt-blf": ("trace_blf", "junk.blf"),
    "unknown-format": ("trace_ext", "unknown trace format"),
    "corrupt-mf4": ("trace_mf4", "not a readable MDF4 file"),
    "truncated-mf4": ("trace_mf4_trunc", "not a readable MDF4 file"),
    "rotated-set-gap": ("trace_gap", "rotated set has no part gap_001.log"),
}


@pytest.mark.parametrize("cmd", list(TRACE_COMMANDS))
def test_bad_trace(f: dict[str, Path], tmp_path: Path, cmd: str) -> None:
    rows = {
        k: Row([f"@{key}" if a == "TRACE" else a for a in TRACE_COMMANDS[cmd]], errors.EXIT_INPUT, [f"@{key}", words])
        for k, (key, words) in BAD_TRACE.items()
    }
    check_all(f, rows, tmp_path)


@pytest.mark.parametrize("kind", ["empty", "foreign"])
def test_empty_trace_is_an_error_for_check(f: dict[str, Path], tmp_path: Path, kind: str) -> None:
    words = "empty trace" if kind == "empty" else "no frame of the DBC's message set"
    check(f, Row(["trace", "check", f"@trace_{kind}"], errors.EXIT_INPUT, [f"@trace_{kind}", words, "nothing to check"]), tmp_path)
    check(f, Row(["trace", "check", f"@trace_{kind}", "--json"], errors.EXIT_INPUT, [f"@trace_{kind}"]), tmp_path)


@pytest.mark.parametrize("cmd", list(TRACE_COMMANDS))
def test_bad_part_of_a_rotated_set(f: dict[str, Path], tmp_path: Path, cmd: str) -> None:
    """A rotated set (OUT.log = OUT_000.log, OUT_001.log ...) with a corrupt part or a part that is a directory."""
    rows = {
        "corrupt-part": Row([("@set_bad" if a == "TRACE" else a) for a in TRACE_COMMANDS[cmd]], errors.EXIT_INPUT, ["@set_bad_part", ":2: not a candump -L line"]),
        "directory-part": Row([("@set_dir" if a == "TRACE" else a) for a in TRACE_COMMANDS[cmd]], errors.EXIT_INPUT, ["@set_dir_part", "is a directory"]),
    }
    check_all(f, rows, tmp_path)


@pytest.mark.parametrize("cmd", ["trace-decode", "trace-busload", "trace-record", "trace-convert", "trace-export"])
def test_empty_trace_is_a_notice_elsewhere(f: dict[str, Path], tmp_path: Path, cmd: str) -> None:
    argv = [str(f["trace_empty"]) if a == "TRACE" else a.replace("{tmp}", str(tmp_path)) for a in TRACE_COMMANDS[cmd]]
    r = subprocess.run([*ESS, *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [f"ess trace {cmd.split('-')[1]}: notice: {f['trace_empty']} holds no frame"]


def test_busload_json_of_a_good_trace_holds_no_nan(f: dict[str, Path], tmp_path: Path) -> None:
    r = subprocess.run([*ESS, "trace", "busload", str(f["trace_empty"]), "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "NaN" not in r.stdout and "Infinity" not in r.stdout
    import json

    json.loads(r.stdout)


# --------------------------------------------------------------------------- bus, thresholds, pipe


@pytest.mark.parametrize(
    "argv",
    [
        ["supervisor", "--max-wall-s", "1", "-i", "socketcan", "-c", "nosuchcan0"],
        ["plant", "--duration-s", "0.1", "-i", "socketcan", "-c", "nosuchcan0"],
        ["trace", "record", "{tmp}/rec.log", "--duration-s", "0.1", "-i", "socketcan", "-c", "nosuchcan0"],
        ["trace", "record", "{tmp}/rec.log", "--duration-s", "0.1", "-i", "no_such_interface", "-c", "x"],
    ],
    ids=["supervisor", "plant", "trace-record", "trace-record-interface"],
)
def test_bus_that_cannot_be_opened(f: dict[str, Path], tmp_path: Path, argv: list[str]) -> None:
    check(f, Row(argv, errors.EXIT_BUS, ["cannot open CAN bus" if "socketcan" in argv else "no_such_interface"]), tmp_path)


def test_check_over_threshold_exits_5(f: dict[str, Path], tmp_path: Path) -> None:
    check(f, Row(["trace", "check", "@trace_foreign", "--max-faults", "0"], errors.EXIT_INPUT, ["@trace_foreign"]), tmp_path)
    bad = tmp_path / "one_unknown.log"
    bad.write_text(f["good"].read_text() + "(1800000000.000000) vcan0 18FF0099#00\n")
    r = subprocess.run([*ESS, "trace", "check", str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == errors.EXIT_CHECK_FAILED and "faults > --max-faults 0" in r.stderr and "Traceback" not in r.stderr


def test_a_failed_start_exits_5_with_the_reason_in_stderr_and_json(tmp_path: Path) -> None:
    """The README's cold start on the weak battery: the engine never reaches the idle band."""
    weak = tmp_path / "weak.toml"
    weak.write_text("[battery]\ncapacity_Ah = 45.0\ninternal_resistance_ohm = 0.0081\n")
    out = tmp_path / "start"
    r = subprocess.run(
        [*ESS, "start", "--method", "proposed", "--coolant-C", "-12", "--soc", "0.52", "--duration-s", "6", "--plant-config", str(weak), "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == errors.EXIT_CHECK_FAILED, r.stdout[-800:] + r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("ess start: proposed: the engine did not start")
    import json

    doc = json.loads((out / "start_proposed.json").read_text())  # valid JSON: no NaN
    assert doc["started"] is False and "did not start" in doc["failure"] and doc["time_to_band_s"] is None


@pytest.mark.parametrize("cmd", ["decode", "check"])
def test_closed_pipe_ends_quietly(f: dict[str, Path], cmd: str) -> None:
    big = f["good"]
    p = subprocess.Popen([*ESS, "trace", cmd, str(big), "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.readline()
    p.stdout.close()  # the reader goes away, as `| head -1` does
    err = p.stderr.read().decode()
    code = p.wait(timeout=120)
    assert err == "" and code in (0, errors.EXIT_PIPE_CLOSED), (code, err)


def test_usage_errors_are_one_line_with_exit_2(f: dict[str, Path], tmp_path: Path) -> None:
    check(f, Row(["start", "--soc", "nan", "--out", "{tmp}/s"], errors.EXIT_USAGE, ["--soc = nan outside"]), tmp_path)
    check(f, Row(["trace", "busload", "@good", "--bitrate-bps", "5"], errors.EXIT_USAGE, ["--bitrate-bps 5 outside"]), tmp_path)
    check(f, Row(["trace", "busload", "@good", "--bitrate", "5"], errors.EXIT_USAGE, ["--bitrate 5 outside"]), tmp_path)
    check(f, Row(["trace", "export", "@good", "--mf4", "{tmp}/x.csv"], errors.EXIT_USAGE, ["must end in .mf4"]), tmp_path)
    check(f, Row(["trace", "convert", "@good", "@good"], errors.EXIT_USAGE, ["@good", "would overwrite an input"]), tmp_path)
    check(f, Row(["trace", "check", "@good", "--max", "nosuch=1"], errors.EXIT_USAGE, ["--max expects KIND=N"]), tmp_path)
