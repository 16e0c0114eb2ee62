"""Terminal tables: a row per line, whatever text a task or a metadata value holds."""

from hypothesis import given
from hypothesis import strategies as st

from flywheel.cli.formatting import MAX_CELL, one_line, table


def shown(cell: str) -> str:
    text = one_line(cell)
    return text if len(text) <= MAX_CELL else text[: MAX_CELL - 3] + "..."


@given(st.lists(st.lists(st.text(max_size=300), min_size=2, max_size=2), max_size=5))
def test_every_row_is_one_line_and_its_cells_line_up(rows):
    lines = table(rows, ("EPISODE", "TASK")).split("\n")
    assert len(lines) == len(rows) + 1
    start = len(lines[0]) - len("TASK")
    assert all(line[:start].rstrip() == shown(row[0]).rstrip() for line, row in zip(lines[1:], rows))
    assert all(line[start:] == shown(row[1]).rstrip() for line, row in zip(lines[1:], rows))


def test_a_long_cell_is_cut_short_and_a_hash_is_not():
    note, digest = "x" * 100_000, "ab" * 32  # a 100 000-character note made every line that long
    line = table([[digest, note]], ("HASH", "NOTE")).split("\n")[1]
    assert line == f"{digest}  {'x' * (MAX_CELL - 3)}..."


def test_control_characters_are_escaped_as_python_writes_them():
    assert one_line('say "hi"\nnow\t\x1b') == 'say "hi"\\nnow\\t\\x1b'
    assert one_line("pick «rouge» cube 日本語") == "pick «rouge» cube 日本語"


def test_datasets_show_keeps_the_operation_on_one_line(algebra_store, version_like, cli):
    """An import's mapping (a TOML text) and a long list of files stay out of the human description."""
    import json

    store = algebra_store
    mapping = "fps = 30\n[features.\"observation.state\"]\nsources = []\n"
    files = [f"bags/run_{i:04d}.mcap" for i in range(500)]
    version_like(store, "D_imp", like=store.resolve("D_a"), operation="import",
                 params={"mapping": mapping, "files": files, "skipped": 0})
    code, out, _ = cli("--store", str(store.root), "datasets", "show", "D_imp")
    line = next(line for line in out.splitlines() if line.startswith("  operation"))
    assert code == 0 and "mapping=<3 lines>" in line and "skipped=0" in line
    assert len(line) < 3 * MAX_CELL and "run_0499" not in out and "sources = []" not in out
    shown = json.loads(cli("--store", str(store.root), "datasets", "show", "D_imp", "--json")[1])
    assert shown["operation"]["params"]["mapping"] == mapping and shown["operation"]["params"]["files"] == files
