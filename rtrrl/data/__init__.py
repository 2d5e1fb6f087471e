"""Demonstration datasets: file formats, writers and validating loaders."""
