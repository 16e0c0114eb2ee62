"""Whether LeRobot's π0 can be built here: it needs the patched transformers of `lerobot[pi]` (not on PyPI).

Training a π0 recipe, running a π0 policy in the rig and turning the loop from one all need it; each says so
in one line, before it starts, where it is missing.
"""

from __future__ import annotations

from flywheel.errors import UsageError

INSTALL = "`pip install 'lerobot[pi]==0.4.4'`"


def pi0_available() -> bool:
    try:
        from transformers.models.siglip import check  # present only in lerobot[pi]'s patched transformers
    except ImportError:
        return False
    return bool(check.check_whether_transformers_replace_is_installed_correctly())


def training_unavailable(recipe: str) -> UsageError | None:
    """The one-line answer for training π0 recipe `recipe` where π0 cannot be built; None where it can."""
    if pi0_available():
        return None
    return UsageError(f"recipe {recipe!r} needs LeRobot's π0, which needs the patched transformers of {INSTALL} "
                      "and π0 weights (e.g. lerobot/pi0_base) on a GPU machine; neither is available here — use "
                      "'uni' or 'uni-ahfe' on CPU")


def running_unavailable(label: str, recipe: str) -> UsageError | None:
    """The one-line answer for running the trained π0 policy `label` where π0 cannot be built; None where it can."""
    if pi0_available():
        return None
    return UsageError(f"policy {label} is a π0 policy ({recipe!r} recipe): running it needs LeRobot's π0, which "
                      f"needs the patched transformers of {INSTALL}, missing here; run it on a machine that has "
                      "them (with --device cuda), or use a 'uni' or 'uni-ahfe' policy here")
