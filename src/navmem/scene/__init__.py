"""Procedural houses: rooms, doorways, furniture made of box primitives, JSON round trips."""

from navmem.scene.house import Box, Door, House, Room, SceneObject

__all__ = ["Box", "Door", "House", "Room", "SceneObject"]
