"""Terminal tables: a row per line, whatever text a task or a metadata value holds."""

from hypothesis import given
from hypothesis import strategies as st

from flywheel.cli.formatting import one_line, table


@given(st.lists(st.lists(st.text(), min_size=2, max_size=2), max_size=5))
def test_every_row_is_one_line_and_its_cells_line_up(rows):
    lines = table(rows, ("EPISODE", "TASK")).split("\n")
    assert len(lines) == len(rows) + 1
    start = len(lines[0]) - len("TASK")
    assert all(line[:start].rstrip() == one_line(row[0]).rstrip() for line, row in zip(lines[1:], rows))
    assert all(line[start:] == one_line(row[1]).rstrip() for line, row in zip(lines[1:], rows))


def test_control_characters_are_escaped_as_python_writes_them():
    assert one_line('say "hi"\nnow\t\x1b') == 'say "hi"\\nnow\\t\\x1b'
    assert one_line("pick «rouge» cube 日本語") == "pick «rouge» cube 日本語"
