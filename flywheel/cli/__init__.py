"""The `flywheel` command line: thin argparse layers over library operations."""
