"""The J1939 part of the state file (issue 18): DTCs and the held address survive a supervisor
restart; a file without the part (written before it existed) still loads; a bad part is refused
alone (supervisor/persist.py, supervisor/process.py ``_open_state``)."""

from __future__ import annotations

import json

from ess.j1939.netlayer import build_layer
from ess.j1939.params import load_j1939
from ess.paths import dbc_path
from supervisor.node import SupervisorNode
from supervisor.persist import FILE_NAME, StateStore, identity
from supervisor.process import _open_state


def _layer(node):
    return build_layer("SUPERVISOR", ((m.frame_id, m.sender) for m in node.codec.by_name.values()), load_j1939())


def _first_run(tmp_path, faults_then_gone=("plant_elec_stale", "starter_lockout"), still=("starter_lockout",)):
    node = SupervisorNode.from_config(time_source="step")
    layer = _layer(node)
    layer.start(0.0)
    layer.poll(0.3)  # the claim stands: address 39
    assert layer.address == 39
    layer.set_faults(frozenset(faults_then_gone), 1.0)
    layer.set_faults(frozenset(still), 2.0)
    layer.set_faults(frozenset(faults_then_gone), 3.0)  # plant_elec_stale again: occurrence 2
    st = StateStore(tmp_path, identity(dbc_path()))
    assert st.save({**node.protection_state(), "j1939": layer.snapshot()})
    return layer


def test_dtcs_occurrence_counts_and_the_address_come_back(tmp_path):
    before = _first_run(tmp_path)
    node2 = SupervisorNode.from_config(time_source="step")
    layer2 = _layer(node2)
    store, address = _open_state(node2, str(tmp_path), layer2)
    assert store is not None and address == 39
    a, p = layer2.stack.store.active, before.stack.store.active
    assert {k: e.oc for k, e in a.items()} == {k: e.oc for k, e in p.items()} == {"plant_elec_stale": 2, "starter_lockout": 1}
    assert layer2.stack.store.dm1() == before.stack.store.dm1()
    # re-claimed at once on the restart (0..127: J1939-81 lets it send right after the claim)
    layer2.start(10.0, address, immediate=True)
    assert layer2.can_send and layer2.address == 39


def test_a_file_without_the_j1939_part_still_loads(tmp_path):
    node = SupervisorNode.from_config(time_source="step")
    st = StateStore(tmp_path, identity(dbc_path()))
    assert st.save(node.protection_state())  # the format before issue 18
    node2 = SupervisorNode.from_config(time_source="step")
    layer2 = _layer(node2)
    store, address = _open_state(node2, str(tmp_path), layer2)
    assert store is not None and address is None
    assert not layer2.stack.store.active and not layer2.stack.store.previous
    assert node2._restore is not None and node2._restore[0] is not None  # the protection state itself was restored


def test_a_bad_j1939_part_is_refused_alone(tmp_path, caplog):
    _first_run(tmp_path)
    path = tmp_path / FILE_NAME
    doc = json.loads(path.read_text())
    doc["supervisor"]["j1939"]["dtcs"]["active"]["no_such_fault"] = [1, 0.0]
    from supervisor.persist import _checksum

    doc["sha256"] = _checksum(doc)
    path.write_text(json.dumps(doc))
    node2 = SupervisorNode.from_config(time_source="step")
    layer2 = _layer(node2)
    with caplog.at_level("ERROR"):
        store, address = _open_state(node2, str(tmp_path), layer2)
    assert address is None and not layer2.stack.store.active
    assert any("J1939 part is refused" in r.getMessage() and "no_such_fault" in r.getMessage() for r in caplog.records)
    assert node2._restore is not None and node2._restore[0] is not None and not node2._restore[2]  # not a conservative start


def test_an_other_name_keeps_the_dtcs_but_not_the_address(tmp_path):
    _first_run(tmp_path)
    path = tmp_path / FILE_NAME
    doc = json.loads(path.read_text())
    doc["supervisor"]["j1939"]["name"] = "0x0000000000000001"
    from supervisor.persist import _checksum

    doc["sha256"] = _checksum(doc)
    path.write_text(json.dumps(doc))
    node2 = SupervisorNode.from_config(time_source="step")
    layer2 = _layer(node2)
    _, address = _open_state(node2, str(tmp_path), layer2)
    assert address is None and "starter_lockout" in layer2.stack.store.active
