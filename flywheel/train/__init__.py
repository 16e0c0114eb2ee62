"""`flywheel train`: recipes that train policies on store versions, always from a fresh start."""

from pathlib import Path

# where a run keeps its checkpoints (`<policies>/.runs/<into>-<key>/`), named here so that reading commands
# (`flywheel status`) find them without importing torch
RUNS = ".runs"
LATEST = "latest"
RUN_FILE = "run.json"


def run_lock(run: Path) -> Path:
    """The lock a training run holds while it trains: beside its folder, which a fresh start removes."""
    return run.with_name(f".{run.name}.lock")

# the recipes whose policies act for the hand alone (their actions hold no arm joints), named here so that the
# rig can refuse them as arm drivers without importing torch
HAND_ONLY = ("hand-vla", "pi0-hand")
