"""Screens pushed over the dashboard: confirmation dialogs and the inspection history."""
