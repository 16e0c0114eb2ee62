"""Operators drive the arm (or the free hand): a scripted stand-in for a human, the keyboard, a pose stream."""

from __future__ import annotations

from typing import Callable

from flywheel.errors import UsageError
from flywheel.rig.operators.base import Operator, OperatorInput, RigSnapshot, RigView

__all__ = ["Operator", "OperatorInput", "RigSnapshot", "RigView", "make_operator", "operator_kind", "OPERATORS"]


def _scripted(argument: str | None) -> Operator:
    from flywheel.rig.operators.scripted import ScriptedOperator

    return ScriptedOperator(noise=argument is None)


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
    kind, _, argument = spec.partition(":")
    if kind == "scripted" and argument not in ("", "steady"):
        raise UsageError(f"unknown scripted operator {spec!r}; use scripted, or scripted:steady for one without "
                         "reaction latency and tremor")
    if kind not in OPERATORS:
        raise UsageError(f"unknown operator {spec!r}; use scripted, scripted:steady, keyboard, stream:PORT or "
                         "stream:replay=FILE")
    if kind == "stream":  # refused here, before the workers start, not as a socket's error inside one
        from flywheel.rig.operators.stream import parse_stream_spec

        parse_stream_spec(argument or None)
    return kind


def make_operator(spec: str) -> Operator:
    """'scripted' ('scripted:steady': no reaction latency, no tremor), 'keyboard', 'stream:PORT' (record with
    stream:PORT:record=FILE) or 'stream:replay=FILE'."""
    return OPERATORS[operator_kind(spec)](spec.partition(":")[2] or None)
