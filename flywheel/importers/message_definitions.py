"""Message definitions a recording does not carry: ROS 2 bags before Iron (Humble's sqlite3 bags) store none,
so a custom type (a tactile sensor's message) is readable only from the `.msg` files the user gives."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from flywheel.errors import UsageError

MessageDefinitions = Mapping[str, str]  # "pkg/msg/Name" -> the .msg text


def load_message_definitions(paths: Sequence[Path]) -> dict[str, str]:
    """The `.msg` files at `paths` (files, or folders searched for PKG/msg/NAME.msg), by type name."""
    found: dict[str, str] = {}
    for given in map(Path, paths):
        if not given.exists():
            raise UsageError(f"--msg {given}: no such file or folder")
        files = [given] if given.is_file() else sorted(given.rglob("*.msg"))
        if not files:
            raise UsageError(f"--msg {given}: no .msg file in it; give a package folder (PKG/msg/NAME.msg) or the "
                             "files themselves")
        for file in files:
            found[_type_name(file)] = _text(file)
    if found:  # refused here, before any recording is read, rather than at the first bag
        from rosbags.typesys import Stores

        typestore_with(Stores.ROS2_HUMBLE, found)
    return found


def _type_name(file: Path) -> str:
    if file.suffix != ".msg" or file.parent.name != "msg" or not file.parent.parent.name:
        raise UsageError(f"--msg {file}: a message definition is read from PKG/msg/NAME.msg (its package's msg "
                         "folder names its type)")
    return f"{file.parent.parent.name}/msg/{file.stem}"


def _text(file: Path) -> str:
    try:
        return file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise UsageError(f"--msg {file}: unreadable ({error})") from None


def typestore_with(distro, definitions: MessageDefinitions):
    """rosbags' typestore of `distro` with `definitions` registered. A definition that does not parse, one
    that defines a type of the distribution otherwise, or one that uses a type neither defines is refused
    (rosbags would fail on the first message instead)."""
    from rosbags.typesys import TypesysError, get_types_from_msg, get_typestore

    store = get_typestore(distro)
    types: dict = {}
    for name, text in definitions.items():
        try:
            types.update(get_types_from_msg(text, name))
        except TypesysError as error:
            raise UsageError(f"--msg: {name}: not a valid message definition ({str(error).splitlines()[0]})") from None
    try:
        store.register(types)
    except TypesysError as error:  # a type already present with another definition
        raise UsageError(f"--msg: {str(error).splitlines()[0]}; leave out the .msg files of standard packages") from None
    for name, (_, fields) in types.items():
        for field, description in fields:
            missing = [used for used in _used_types(description) if used not in store.fielddefs]
            if missing:
                raise UsageError(f"--msg: {name} field {field!r} is of type {missing[0]}, which no .msg file given "
                                 "defines; give its package's msg folder too")
    return store


def _used_types(description) -> list[str]:
    """The message types a field's rosbags description refers to (through arrays and sequences)."""
    from rosbags.interfaces import Nodetype

    kind, detail = description
    if kind == Nodetype.NAME:
        return [detail]
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _used_types(detail[0])
    return []
