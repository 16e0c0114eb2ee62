import hashlib
import io
import pytest

from hypothesis import given
from hypothesis import strategies as st

from flywheel.store.manifest import BESIDE_CHUNK, FileEntry, hash_file_beside, hash_stream, manifest_text, version_id, walk_files

paths = st.from_regex(r"[a-z]{1,8}(/[a-z0-9_.\-]{1,8}){0,3}", fullmatch=True)
entries = st.lists(
    st.builds(FileEntry, paths, st.from_regex(r"[0-9a-f]{64}", fullmatch=True), st.integers(0, 2**40)),
    unique_by=lambda e: e.path, min_size=1, max_size=20,
)


@given(entries=entries, data=st.data())
def test_version_id_does_not_depend_on_order(entries, data):
    shuffled = data.draw(st.permutations(entries))
    assert version_id(shuffled) == version_id(entries)


@given(entries=entries, data=st.data())
def test_any_change_to_one_file_changes_the_id(entries, data):
    index = data.draw(st.integers(0, len(entries) - 1))
    entry = entries[index]
    changed = data.draw(st.sampled_from([
        entry._replace(size=entry.size + 1),
        entry._replace(sha256=("0" if entry.sha256[0] != "0" else "1") + entry.sha256[1:]),
        entry._replace(path=entry.path + "x"),
    ]))
    altered = [*entries[:index], changed, *entries[index + 1:]]
    if len({e.path for e in altered}) == len(altered):
        assert version_id(altered) != version_id(entries)


@given(entries=entries)
def test_dropping_a_file_changes_the_id(entries):
    if len(entries) > 1:
        assert version_id(entries[1:]) != version_id(entries)


@given(entries=entries)
def test_manifest_text_has_one_line_per_file(entries):
    assert manifest_text(entries).count("\n") == len(entries)


@given(body=st.binary(max_size=3 * 2**20))
def test_hash_stream_hashes_and_copies_exactly(body):
    sink = io.BytesIO()
    sha256, size = hash_stream(io.BytesIO(body), sink=sink)
    assert sha256 == hashlib.sha256(body).hexdigest()
    assert size == len(body)
    assert sink.getvalue() == body


def test_walk_files_is_sorted_and_refuses_links(tmp_path):
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "z.txt").write_text("z")
    (tmp_path / "a.txt").write_text("a")
    assert list(walk_files(tmp_path)) == ["a.txt", "b/z.txt"]
    (tmp_path / "link").symlink_to(tmp_path / "a.txt")
    try:
        list(walk_files(tmp_path))
    except OSError as error:
        assert "link" in str(error)
    else:
        raise AssertionError("a symlink was accepted")


def test_walk_files_follows_file_links_when_asked_and_never_passes_over_a_folder_link(tmp_path):
    (tmp_path / "blob").write_text("a")
    (tmp_path / "root" / "data").mkdir(parents=True)
    (tmp_path / "root" / "data" / "a.txt").symlink_to(tmp_path / "blob")
    (tmp_path / "root" / ".git" / "lfs").mkdir(parents=True)
    (tmp_path / "root" / ".git" / "lfs" / "x").write_text("x")
    assert list(walk_files(tmp_path / "root", follow_links=True, skip=(".git",))) == ["data/a.txt"]
    (tmp_path / "root" / "data" / "more").symlink_to(tmp_path / "root" / ".git")
    for follow in (False, True):
        with pytest.raises(OSError, match="data/more: a link to a folder"):
            list(walk_files(tmp_path / "root", follow_links=follow))


@pytest.mark.parametrize("size", [0, 1, 4097, BESIDE_CHUNK, BESIDE_CHUNK + 13])
def test_hash_file_beside_is_the_files_sha256(size, tmp_path):
    body = bytes(range(256)) * (size // 256) + bytes(size % 256)
    path = tmp_path / "recording.bin"
    path.write_bytes(body)
    assert hash_file_beside(path) == (hashlib.sha256(body).hexdigest(), size)
