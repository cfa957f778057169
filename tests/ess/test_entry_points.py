"""The ``ess`` front end assembles what the packages register (entry points), nothing by name."""

from __future__ import annotations

from importlib.metadata import EntryPoint

import pytest

import ess.cli
import ess.cli_core


def test_commands_listed_in_entry_name_order() -> None:
    parser = ess.cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert list(sub.choices) == [
        "config", "plant", "run", "start", "supervisor", "trace", "monitor", "experiment", "identify", "soak", "bench", "demo", "fleet", "faults",
    ]


def test_a_broken_registered_module_is_an_error_not_a_skip(monkeypatch: pytest.MonkeyPatch) -> None:
    broken = [
        EntryPoint("10-config", "ess.cli_core:register", ess.cli.COMMANDS_GROUP),
        EntryPoint("20-gone", "no_such_package.cli:register", ess.cli.COMMANDS_GROUP),
    ]
    monkeypatch.setattr(ess.cli, "entry_points", lambda group: broken if group == ess.cli.COMMANDS_GROUP else [])
    with pytest.raises(RuntimeError, match="20-gone = 'no_such_package.cli:register' cannot be loaded"):
        ess.cli.build_parser()
    monkeypatch.setattr(ess.cli, "entry_points", lambda group: [EntryPoint("10-x", "ess.cli_core:no_register", group)])
    with pytest.raises(RuntimeError, match="cannot be loaded"):
        ess.cli.build_parser()


def test_no_registered_commands_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ess.cli, "entry_points", lambda group: [])
    with pytest.raises(RuntimeError, match="install the project"):
        ess.cli.build_parser()


def test_every_config_file_has_a_registered_class() -> None:
    from ess import paths

    known = ess.cli_core.config_files()
    shipped = {p.stem for p in paths.config_dir().glob("*.toml")}
    # true_machine.toml is an overlay on plant.toml, checked through the ess.checks group
    assert {"bus", "plant", "controllers", "ess", "node", "metrics", "process"} <= set(known) <= shipped
    assert set(known["process"]) == {"plant", "supervisor", "operator"}  # one class per table
    assert shipped - set(known) <= set(ess.cli_core.registered_checks())


def test_a_broken_config_registration_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ess.cli_core, "entry_points", lambda group: [EntryPoint("bus", "ess.receive:NoSuchClass", group)])
    with pytest.raises(RuntimeError, match="bus = 'ess.receive:NoSuchClass' cannot be loaded"):
        ess.cli_core.registered_configs()
