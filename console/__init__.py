"""Composition root, operator console (Textual), command line and control socket."""
