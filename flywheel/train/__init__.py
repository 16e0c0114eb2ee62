"""`flywheel train`: recipes that train policies on store versions, always from a fresh start."""
