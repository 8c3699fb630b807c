"""Gymnasium environments shipped with sb3_rmbil (the paper's disturbance terrains)."""


def register_envs() -> None:
    """Register the ``sb3_rmbil/*`` environment IDs with Gymnasium (idempotent)."""
