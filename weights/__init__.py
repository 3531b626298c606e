"""Bundled refiner weights (installed as package data ``phgs_cli.weights``)."""
