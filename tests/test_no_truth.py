"""The companion cannot see truth: its inputs carry no payload field and it imports no physics (directly here;
transitively in tests/test_architecture.py)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import typing
from pathlib import Path

import companion
from companion.kalman import PayloadKalman
from companion.observer import ReducedOrderObserver
from companion.pipeline import CompanionPipeline
from flightcore.records import Telemetry

FORBIDDEN_MODULES = {
    "sitl.plant",
    "sitl.sim",
    "sitl.dryden",
    "sitl.sensors",
    "sitl.params",
    "mission.metrics",
}
def test_telemetry_has_no_payload_fields() -> None:
    names = {f.name for f in dataclasses.fields(Telemetry)}
    assert not {n for n in names if "zp" in n or "payload" in n or "tension" in n or "wind" in n}
    assert {"pos_m", "vel_m_s", "att_rad", "accel_m_s2", "thrust_n"} <= names


def test_estimators_and_pipeline_take_only_telemetry() -> None:
    for fn in (PayloadKalman.update, ReducedOrderObserver.update, CompanionPipeline.on_telemetry):
        hints = typing.get_type_hints(fn)
        args = [a for a in inspect.signature(fn).parameters if a != "self"]
        assert args == ["tel"] and hints["tel"] is Telemetry


def test_companion_package_imports_no_physics_or_truth() -> None:
    root = Path(companion.__file__).parent
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            mods: list[str] = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module]
            for mod in mods:
                assert mod not in FORBIDDEN_MODULES, f"{path.name} imports {mod}"
                assert mod.split(".")[0] not in {"sitl", "mission", "labtools"}, f"{path.name} imports {mod}"
