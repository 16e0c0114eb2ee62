"""Dataset algebra: episode metadata, queries, and operations that derive new versions (merge, filter, ...)."""
