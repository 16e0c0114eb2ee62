"""Flywheel: a data-flywheel tool for dexterous robot learning, centred on a versioned dataset store."""

__version__ = "0.1.0"
