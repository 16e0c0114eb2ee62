"""MCAP files without a readable summary: cut off by a killed recorder, or written without one."""

import json

import numpy as np
import pytest

from flywheel.importers.info import recording_info
from flywheel.importers.mapping import load_mapping
from flywheel.importers.mcap_recover import CutRecordingError
from flywheel.importers.run import import_recordings
from flywheel.sample_recordings import sample_mapping, write_mcap


@pytest.fixture
def whole_and_cut(tmp_path):
    """A recorder's file (many 4 KiB chunks, time order) and the same file cut off at 60 % of its bytes."""
    whole = write_mcap(tmp_path / "whole.mcap", chunk_bytes=4096)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: int(whole.stat().st_size * 0.6)])
    (tmp_path / "map.toml").write_text(sample_mapping())
    return whole, cut, load_mapping(tmp_path / "map.toml")


def _frames(store, version):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("t/r", root=store.path(version), video_backend="pyav")
    keys = [k for k, f in dataset.meta.features.items() if f["dtype"] in ("float32", "video")]
    return [{k: dataset[i][k].numpy() for k in keys} for i in range(len(dataset))]


def test_a_cut_file_is_refused_naming_the_cut_and_recovered_up_to_it(store, whole_and_cut):
    whole, cut, mapping = whole_and_cut
    with pytest.raises(CutRecordingError, match=r"cut.mcap: MCAP file cut off at byte \d+ of \d+ .*\d+ complete "
                                                r"message\(s\) before the cut.*flywheel import --recover"):
        import_recordings(store, [str(cut)], mapping, into="D_cut")  # was: "unknown (opcode 137) record ..."
    assert store.catalog.latest("D_cut") is None
    report = import_recordings(store, [str(cut)], mapping, into="D_cut", recover=True)
    assert [path for path, _ in report.recovered] == [str(cut)] and "cut off at byte" in report.recovered[0][1]
    assert report.commit.version.lineage.params["recovered"] == dict(report.recovered)
    reference = import_recordings(store, [str(whole)], mapping, into="D_whole").commit.version
    assert import_recordings(store, [str(whole)], mapping, into="D_whole2", recover=True).recovered == []
    recovered, complete = _frames(store, report.commit.version), _frames(store, reference)
    assert 0 < len(recovered) < len(complete)
    for mine, theirs in zip(recovered, complete):  # what was before the cut, exactly as the whole file gives it
        for key in mine:
            np.testing.assert_array_equal(mine[key], theirs[key])


def test_bag_info_counts_the_messages_before_the_cut(whole_and_cut):
    whole, cut, _ = whole_and_cut
    full, partial = recording_info(whole), recording_info(cut)
    assert full.cut is None and partial.cut.startswith("cut off at byte")
    counts = {t.topic: t.count for t in partial.topics}
    assert 0 < sum(counts.values()) < sum(t.count for t in full.topics)
    assert all(0 < counts[t.topic] <= t.count for t in full.topics)
    assert f"{sum(counts.values())} complete message(s)" in partial.cut


def test_a_file_written_without_a_summary_is_read_whole(store, tmp_path):
    """MCAP allows leaving the summary and index out; such a file was refused as "truncated?"."""
    from mcap.writer import IndexType, Writer

    path = tmp_path / "plain.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream, index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                        use_statistics=False, use_summary_offsets=False)
        writer.start()
        schema = writer.register_schema(name="Arm", encoding="jsonschema", data=b"{}")
        channel = writer.register_channel(topic="/arm", message_encoding="json", schema_id=schema)
        for k in range(10):
            writer.add_message(channel, log_time=10**9 + k * 10**8, publish_time=0,
                               data=json.dumps({"q": [k * 0.1, 1.0]}).encode())
        writer.finish()
    (tmp_path / "arm.toml").write_text('fps = 10\ntask = "t"\n[features."observation.state"]\n'
                                       'sources = [{ topic = "/arm", field = "q" }]\nstamp = "log"\n')
    report = import_recordings(store, [str(path)], load_mapping(tmp_path / "arm.toml"), into="D_plain")
    assert report.commit.version.summary.frames == 10 and report.recovered == []
    assert recording_info(path).cut is None


def test_the_cli_lists_recovered_files(cli, workspace, whole_and_cut, tmp_path):
    _, cut, _ = whole_and_cut
    code, out, _ = cli("bag", "info", str(cut))
    assert code == 0 and "cut off at byte" in out and "flywheel import --recover" in out
    code, _, err = cli("import", str(cut), "--mapping", str(tmp_path / "map.toml"), "--into", "D_cut")
    assert code != 0 and len(err.strip().splitlines()) == 1 and "--recover" in err
    code, out, _ = cli("import", str(cut), "--mapping", str(tmp_path / "map.toml"), "--into", "D_cut", "--recover")
    assert code == 0 and f"recovered {cut}: cut off at byte" in out and "what came after is lost" in out

