"""The version of epitool (and of epimodel, released together): the one place it is written."""

__version__ = "0.1.0"
