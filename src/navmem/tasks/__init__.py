"""Tasks: the Episode record (single- and multi-step), its files, and the navigation metrics."""

from navmem.tasks.episode import Episode, Goal, load_episodes, save_episodes

__all__ = ["Episode", "Goal", "load_episodes", "save_episodes"]
