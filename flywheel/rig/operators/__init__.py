"""Operators drive the arm (or the free hand): a scripted stand-in for a human, the keyboard, a pose stream."""

from __future__ import annotations

from typing import Callable

from flywheel.errors import UsageError
from flywheel.rig.operators.base import Operator, OperatorInput, RigSnapshot, RigView

__all__ = ["Operator", "OperatorInput", "RigSnapshot", "RigView", "make_operator", "operator_kind", "OPERATORS"]


def _scripted(argument: str | None) -> Operator:
    from flywheel.rig.operators.scripted import ScriptedOperator

    return ScriptedOperator()


def _keyboard(argument: str | None) -> Operator:
    from flywheel.rig.operators.keyboard import KeyboardOperator

    return KeyboardOperator()


def _stream(argument: str | None) -> Operator:
    from flywheel.rig.operators.stream import stream_operator

    return stream_operator(argument)


OPERATORS: dict[str, Callable[[str | None], Operator]] = {"scripted": _scripted, "keyboard": _keyboard,
                                                          "stream": _stream}


def operator_kind(spec: str) -> str:
    """The registered kind `spec` names; an unknown one is an error listing the forms."""
    kind = spec.partition(":")[0]
    if kind not in OPERATORS:
        raise UsageError(f"unknown operator {spec!r}; use scripted, keyboard, stream:PORT or stream:replay=FILE")
    return kind


def make_operator(spec: str) -> Operator:
    """'scripted', 'keyboard', 'stream:PORT' (record with stream:PORT:record=FILE) or 'stream:replay=FILE'."""
    return OPERATORS[operator_kind(spec)](spec.partition(":")[2] or None)
