import threading

import pytest

from flywheel.atomic_files import replace_text, replaced


def test_a_write_that_fails_leaves_the_previous_file_and_no_partial_one(tmp_path):
    target = tmp_path / "report.json"
    replace_text(target, "before")
    with pytest.raises(RuntimeError):
        with replaced(target, "w") as handle:
            handle.write("half of it")
            raise RuntimeError("the writer died")
    assert target.read_text() == "before"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_writers_at_once_leave_one_whole_file(tmp_path):
    target = tmp_path / "nested" / "cache.json"  # its folder is made
    texts = [str(n) * 100_000 for n in range(8)]
    barrier = threading.Barrier(len(texts))

    def write(text):
        with replaced(target, "w", durable=True) as handle:
            handle.write(text[:50_000])
            barrier.wait()  # every writer is half-way before any finishes
            handle.write(text[50_000:])

    threads = [threading.Thread(target=write, args=(text,)) for text in texts]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert target.read_text() in texts
    assert [p.name for p in target.parent.iterdir()] == ["cache.json"]


def test_binary_writes_replace_whole(tmp_path):
    target = tmp_path / "frames.npy"
    with replaced(target) as handle:
        handle.write(b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
