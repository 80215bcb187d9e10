"""``python -m ctjax`` runs the command line."""

from ctjax.cli import entry

entry()
