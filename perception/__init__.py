"""Torch perception stages that turn doorway crops into sampled worlds."""
