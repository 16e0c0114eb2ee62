"""The advisory locks that keep two processes off one turn or training run, and tell status who is alive."""

import pytest

from flywheel.errors import ConflictError
from flywheel.locks import held_exclusively, is_held


@pytest.mark.parametrize("remove", [False, True])
def test_a_held_lock_refuses_a_second_holder_and_is_seen_as_held(tmp_path, remove):
    lock = tmp_path / "deep" / "run.lock"
    assert not is_held(lock)  # no file: nobody at work
    with held_exclusively(lock, busy="busy: wait for it", remove=remove):
        assert is_held(lock)
        with pytest.raises(ConflictError, match="^busy: wait for it$"):
            with held_exclusively(lock, busy="busy: wait for it"):
                pass
        assert is_held(lock)  # the refused attempt did not release the holder's lock
    assert not is_held(lock) and lock.exists() is not remove
    with held_exclusively(lock, busy="busy", remove=remove):  # free again once the holder is done
        assert is_held(lock)
