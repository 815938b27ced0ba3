"""Simulated twins of every device, speaking the real protocols over pseudo-terminals."""
