"""`flywheel train`: recipes that train policies on store versions, always from a fresh start."""

# where a run keeps its checkpoints (`<policies>/.runs/<into>-<key>/`), named here so that reading commands
# (`flywheel status`) find them without importing torch
RUNS = ".runs"
LATEST = "latest"
RUN_FILE = "run.json"
