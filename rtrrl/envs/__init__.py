"""Environments: CarRacing wrappers, the LineTracking simulator and small diagnostic tasks."""
