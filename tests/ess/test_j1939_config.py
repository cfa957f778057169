"""config/j1939.toml: loads, and a bad value is one line naming the key (through ``ess config check``)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ess import paths
from ess.cli_core import config_files
from ess.config import ConfigError
from ess.j1939.params import INPUT_MESSAGES, J1939Params, PROPRIETARY_SPN, STANDARD_SPNS, input_fault, load_j1939


def test_shipped_file_loads_with_distinct_names_and_the_dtc_table_the_issue_asks_for() -> None:
    p = load_j1939()
    assert p.plant.name.industry_group == p.supervisor.name.industry_group == 2  # construction
    assert p.plant.preferred_address == 0 and not p.plant.name.arbitrary_address_capable
    assert p.supervisor.name.arbitrary_address_capable and p.supervisor.address_range_first <= p.supervisor.address_range_last
    table = p.dtc_table("supervisor")
    for key in ("starter_lockout", "battery_low_at_crank", "identifier_conflict", "unexpected_engine_start"):
        assert key in table
    assert sum(k.startswith("start_failed_") for k in table) >= 3  # by reason
    for m in INPUT_MESSAGES:
        assert input_fault(m, "stale") in table and input_fault(m, "invalid") in table
        assert table[input_fault(m, "stale")].fmi == 9 and table[input_fault(m, "invalid")].fmi == 19
    assert list(p.dtc_table("plant")) == ["actuator_watchdog_trip"]
    for d in (*table.values(), *p.dtc_table("plant").values()):
        assert PROPRIETARY_SPN[0] <= d.spn <= PROPRIETARY_SPN[1] or d.spn in STANDARD_SPNS
    with pytest.raises(KeyError):
        input_fault("NOPE", "stale")


def _edited(tmp_path: Path, edit) -> Path:
    d = tmp_path / "config"
    shutil.copytree(paths.config_dir(), d)
    f = d / "j1939.toml"
    f.write_text(edit(f.read_text()))
    return d


def _check(tmp_path: Path, edit) -> str:
    """The one-line message ``ess config check --only j1939`` gives (its loader, in process)."""
    f = _edited(tmp_path, edit) / "j1939.toml"
    with pytest.raises(ConfigError) as exc:
        load_j1939(f)
    return str(exc.value)


def test_ess_config_check_names_the_key_in_one_line_and_exits_2(tmp_path: Path) -> None:
    d = _edited(tmp_path, _sub_in("supervisor.name", "identity_number", "2097152"))
    env = {**os.environ, "ESS_CONFIG_DIR": str(d)}
    r = subprocess.run([sys.executable, "-m", "ess.cli", "config", "check", "--only", "j1939"], capture_output=True, text=True, env=env)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"ess config check: {d / 'j1939.toml'}: [supervisor.name] identity_number = 2097152 is out of range [0, 2097151]"]
    assert "j1939" in config_files() and config_files()["j1939"] == {None: J1939Params}  # registered in ess.configs


def _sub_in(table: str, key: str, value: str):
    def edit(text: str) -> str:
        head, sep, tail = text.partition(f"[{table}]\n")
        assert sep, table
        new_tail, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", tail, count=1)
        assert n == 1
        return head + sep + new_tail
    return edit


@pytest.mark.parametrize(
    "table, key, value, needle",
    [
        ("supervisor.name", "identity_number", "2097152", "[supervisor.name] identity_number = 2097152 is out of range"),
        ("plant.name", "industry_group", "8", "[plant.name] industry_group = 8 is out of range [0, 7]"),
        ("supervisor", "preferred_address", "254", "[supervisor] preferred_address = 254 is out of range [0, 253]"),
        ("supervisor", "address_range_first", "250", "address_range_first = 250 is above address_range_last = 247"),
        ("timing", "bam_packet_spacing_ms", "20.0", "[timing] bam_packet_spacing_ms = 20.0 is out of range [50.0, 200.0]"),
        ("supervisor_dtc.starter_lockout", "lamp", '"blue"', "[supervisor_dtc.starter_lockout] lamp = 'blue' must be one of"),
        ("supervisor_dtc.starter_lockout", "spn", "4000", "[supervisor_dtc.starter_lockout] spn = 4000 is neither proprietary"),
        ("supervisor_dtc.start_failed_stall", "spn", "520192", "[supervisor_dtc.start_failed_stall] SPN 520192 FMI 31 is already [supervisor_dtc.starter_lockout]'s"),
        ("plant", "component_make", '"ES*S"', "component_make = 'ES*S' must be"),
        ("plant", "preferred_address", "39", "plant and supervisor both prefer address 39"),
    ],
)
def test_a_bad_value_is_one_line_naming_the_key(tmp_path: Path, table: str, key: str, value: str, needle: str) -> None:
    msg = _check(tmp_path, _sub_in(table, key, value))
    assert "\n" not in msg and needle in msg, msg


def test_an_unknown_key_and_the_same_name_twice_are_refused(tmp_path: Path) -> None:
    assert "unknown key [plant.name] colour" in _check(tmp_path, lambda t: t.replace("[plant.name]\n", "[plant.name]\ncolour = 1\n"))
    same = _sub_in("supervisor.name", "identity_number", "1")
    msg = _check(tmp_path / "b", lambda t: _sub_in("supervisor.name", "arbitrary_address_capable", "false")(_sub_in("supervisor.name", "function", "0")(same(t))))
    assert "the same NAME" in msg
